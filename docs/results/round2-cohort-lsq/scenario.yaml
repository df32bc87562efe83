# Round 2's cohort30-split scenario, frozen: the scenario every training run of experiment 4
# recorded (train/*/config.json), written out in full with its cohort inline (round 2's
# least-squares carb ratios, format 1, on round 2's fixed day). It keeps the name
# `cohort30-split`, so that those records match it and `apsim experiment experiment.yaml`
# reuses the trained models instead of retraining. scenarios/cohort30-split.yaml now holds
# the safe-bolus cohort on the realistic day (docs/cohort.md); this file does not change.
name: cohort30-split
duration_min: 2160
model:
  variant: hovorka2004
patient:
  weight_kg: 70.0
  params: {}
meals:
  daily:
  - time: 08:00
    carbs_g: 40.0
  - time: '12:00'
    carbs_g: 80.0
  - time: '18:00'
    carbs_g: 60.0
  - time: '22:00'
    carbs_g: 30.0
  carbs_noise_g: 20.0
  time_shifts_min:
  - -30
  - 0
  - 30
  duration_min: 1
  repeat_daily: true
bolus:
  carb_ratio_g_per_U: 30.0
  carb_error: 0.3
  skip_prob: 0.0
  skip_mode: per_bolus
sensor:
  kind: ideal
  metrics_on: plasma
pump:
  max_basal_mU_min: 100.0
control:
  step_min: 30
  bg_history_min: 30
  action_history: 4
  actions:
  - 0.0
  - 1.0
  - 3.0
  observe:
    extras:
    - iob
    - time_of_day
    iob_duration_min: 300.0
reward:
  kind: gaussian-safe
  target_mgdl: 108.0
  sigma_mgdl: 30.0
  range_mgdl:
  - 70.0
  - 180.0
  penalty: null
  terminate: extreme
  extreme_mgdl:
  - 40.0
  - 400.0
guard: null
patients:
  cohort: cohort30.yaml
  train:
  - p00
  - p01
  - p02
  - p03
  - p04
  - p05
  - p06
  - p07
  - p08
  - p09
  - p10
  - p11
  - p12
  - p13
  - p14
  - p15
  - p16
  - p17
  - p18
  - p19
  test:
  - p20
  - p21
  - p22
  - p23
  - p24
  - p25
  - p26
  - p27
  - p28
  - p29
  variant: hovorka2004
  members:
  - name: p00
    weight_kg: 92.1469
    params:
      A_G: 0.8
      k12: 0.0501177
      k_a1: 0.00492397
      k_a2: 0.0586573
      k_a3: 0.0346952
      k_e: 0.121334
      tau_D: 46.5074
      tau_S: 49.3377
      S_IT: 0.00196367
      S_ID: 0.000737038
      S_IE: 0.014137
      EGP0: 1.30951
      F01: 1.09103
      V_G: 15.7444
      V_I: 11.5122
    b_star_mU_min: 8.881497936681107
    carb_ratio_g_per_U: 9.568402970112231
  - name: p01
    weight_kg: 78.8598
    params:
      A_G: 0.8
      k12: 0.0726414
      k_a1: 0.00587213
      k_a2: 0.0478539
      k_a3: 0.0283638
      k_e: 0.147988
      tau_D: 35.4585
      tau_S: 43.7072
      S_IT: 0.00151018
      S_ID: 0.000675467
      S_IE: 0.0279346
      EGP0: 0.914588
      F01: 0.611492
      V_G: 12.2843
      V_I: 8.98445
    b_star_mU_min: 11.835304165864208
    carb_ratio_g_per_U: 8.139797733914895
  - name: p02
    weight_kg: 86.9136
    params:
      A_G: 0.8
      k12: 0.0732916
      k_a1: 0.0016354
      k_a2: 0.0803633
      k_a3: 0.0305109
      k_e: 0.163707
      tau_D: 29.9477
      tau_S: 40.3918
      S_IT: 0.000856575
      S_ID: 0.000395126
      S_IE: 0.0199374
      EGP0: 1.28489
      F01: 1.12065
      V_G: 15.3163
      V_I: 10.72
    b_star_mU_min: 10.284402514147658
    carb_ratio_g_per_U: 3.4425748536164784
  - name: p03
    weight_kg: 63.2217
    params:
      A_G: 0.8
      k12: 0.0784879
      k_a1: 0.00959464
      k_a2: 0.071977
      k_a3: 0.0293106
      k_e: 0.179975
      tau_D: 36.9603
      tau_S: 53.3961
      S_IT: 0.00235494
      S_ID: 0.000613219
      S_IE: 0.0241336
      EGP0: 1.09266
      F01: 0.746175
      V_G: 9.10422
      V_I: 7.31848
    b_star_mU_min: 12.862459351088559
    carb_ratio_g_per_U: 8.240164231168018
  - name: p04
    weight_kg: 77.6486
    params:
      A_G: 0.8
      k12: 0.0235677
      k_a1: 0.00452628
      k_a2: 0.0416299
      k_a3: 0.0615533
      k_e: 0.125781
      tau_D: 26.4009
      tau_S: 43.9676
      S_IT: 0.00260746
      S_ID: 0.000480196
      S_IE: 0.0210973
      EGP0: 0.997649
      F01: 0.913427
      V_G: 12.5568
      V_I: 9.68343
    b_star_mU_min: 3.2814271931799373
    carb_ratio_g_per_U: 10.566893130197617
  - name: p05
    weight_kg: 58.1147
    params:
      A_G: 0.8
      k12: 0.0507488
      k_a1: 0.00603066
      k_a2: 0.0492685
      k_a3: 0.0397592
      k_e: 0.126883
      tau_D: 55.0082
      tau_S: 63.0114
      S_IT: 0.0025955
      S_ID: 0.000467346
      S_IE: 0.0178389
      EGP0: 0.763629
      F01: 0.571841
      V_G: 8.83273
      V_I: 7.16563
    b_star_mU_min: 7.482472647106742
    carb_ratio_g_per_U: 10.25568167088844
  - name: p06
    weight_kg: 50.7686
    params:
      A_G: 0.8
      k12: 0.0253274
      k_a1: 0.007471
      k_a2: 0.148664
      k_a3: 0.0277423
      k_e: 0.100981
      tau_D: 44.1509
      tau_S: 42.3106
      S_IT: 0.0026844
      S_ID: 0.000599546
      S_IE: 0.0193558
      EGP0: 0.878177
      F01: 0.561352
      V_G: 7.88997
      V_I: 6.77371
    b_star_mU_min: 5.710580013520403
    carb_ratio_g_per_U: 22.805573704388372
  - name: p07
    weight_kg: 60.2689
    params:
      A_G: 0.8
      k12: 0.0442016
      k_a1: 0.00390936
      k_a2: 0.0222231
      k_a3: 0.0293447
      k_e: 0.134899
      tau_D: 42.3763
      tau_S: 50.6687
      S_IT: 0.00230692
      S_ID: 0.000290531
      S_IE: 0.0250054
      EGP0: 1.01013
      F01: 0.564877
      V_G: 9.76274
      V_I: 7.60666
    b_star_mU_min: 12.858263037572542
    carb_ratio_g_per_U: 10.188748808890137
  - name: p08
    weight_kg: 85.8415
    params:
      A_G: 0.8
      k12: 0.03965
      k_a1: 0.00355238
      k_a2: 0.0300181
      k_a3: 0.0349565
      k_e: 0.111071
      tau_D: 42.1544
      tau_S: 49.8636
      S_IT: 0.00186257
      S_ID: 0.000519179
      S_IE: 0.0188362
      EGP0: 1.61478
      F01: 1.05411
      V_G: 13.2193
      V_I: 10.3563
    b_star_mU_min: 13.032821087219904
    carb_ratio_g_per_U: 12.463289174823892
  - name: p09
    weight_kg: 69.9942
    params:
      A_G: 0.8
      k12: 0.0502806
      k_a1: 0.00323413
      k_a2: 0.0431652
      k_a3: 0.026786
      k_e: 0.139063
      tau_D: 36.4566
      tau_S: 48.4041
      S_IT: 0.00315461
      S_ID: 0.000562648
      S_IE: 0.0109174
      EGP0: 1.20669
      F01: 0.740969
      V_G: 10.5032
      V_I: 8.61296
    b_star_mU_min: 14.89795104869273
    carb_ratio_g_per_U: 10.30212705902988
  - name: p10
    weight_kg: 89.155
    params:
      A_G: 0.8
      k12: 0.0291288
      k_a1: 0.00369383
      k_a2: 0.0476572
      k_a3: 0.0326939
      k_e: 0.135606
      tau_D: 30.1664
      tau_S: 51.288
      S_IT: 0.00150131
      S_ID: 0.00023395
      S_IE: 0.0293568
      EGP0: 1.66572
      F01: 1.11279
      V_G: 14.0197
      V_I: 11.3453
    b_star_mU_min: 14.694736784145487
    carb_ratio_g_per_U: 9.025020475324583
  - name: p11
    weight_kg: 85.4416
    params:
      A_G: 0.8
      k12: 0.11908
      k_a1: 0.0016231
      k_a2: 0.0617748
      k_a3: 0.0420329
      k_e: 0.136996
      tau_D: 41.2522
      tau_S: 51.7037
      S_IT: 0.00112316
      S_ID: 0.000469507
      S_IE: 0.0311218
      EGP0: 1.40972
      F01: 1.01574
      V_G: 13.606
      V_I: 9.76234
    b_star_mU_min: 11.255111270435735
    carb_ratio_g_per_U: 6.690772597962522
  - name: p12
    weight_kg: 53.1757
    params:
      A_G: 0.8
      k12: 0.0411192
      k_a1: 0.00337424
      k_a2: 0.0436365
      k_a3: 0.0251757
      k_e: 0.120966
      tau_D: 48.9859
      tau_S: 54.6606
      S_IT: 0.00178645
      S_ID: 0.000340256
      S_IE: 0.0198811
      EGP0: 1.23654
      F01: 0.59955
      V_G: 8.35607
      V_I: 6.37891
    b_star_mU_min: 13.649544431306627
    carb_ratio_g_per_U: 12.311075376659423
  - name: p13
    weight_kg: 66.1208
    params:
      A_G: 0.8
      k12: 0.04319
      k_a1: 0.00273135
      k_a2: 0.0368384
      k_a3: 0.0313737
      k_e: 0.141479
      tau_D: 44.042
      tau_S: 64.1357
      S_IT: 0.00202301
      S_ID: 0.000569647
      S_IE: 0.0144258
      EGP0: 0.939905
      F01: 0.861078
      V_G: 11.1948
      V_I: 8.19164
    b_star_mU_min: 4.521815852851155
    carb_ratio_g_per_U: 5.389841775683035
  - name: p14
    weight_kg: 65.3466
    params:
      A_G: 0.8
      k12: 0.0430244
      k_a1: 0.00458464
      k_a2: 0.0846318
      k_a3: 0.036784
      k_e: 0.118048
      tau_D: 47.5208
      tau_S: 52.7637
      S_IT: 0.00273369
      S_ID: 0.000488991
      S_IE: 0.0146329
      EGP0: 1.32601
      F01: 0.694707
      V_G: 9.88085
      V_I: 7.94063
    b_star_mU_min: 13.859183833098983
    carb_ratio_g_per_U: 15.284984466828774
  - name: p15
    weight_kg: 92.5641
    params:
      A_G: 0.8
      k12: 0.0484379
      k_a1: 0.00594583
      k_a2: 0.0314171
      k_a3: 0.0568497
      k_e: 0.133772
      tau_D: 41.721
      tau_S: 73.0199
      S_IT: 0.00141137
      S_ID: 0.000873273
      S_IE: 0.0148549
      EGP0: 1.45264
      F01: 1.13791
      V_G: 13.5179
      V_I: 10.6011
    b_star_mU_min: 12.114445928157124
    carb_ratio_g_per_U: 6.716590386100373
  - name: p16
    weight_kg: 85.3865
    params:
      A_G: 0.8
      k12: 0.0776561
      k_a1: 0.0033685
      k_a2: 0.0502532
      k_a3: 0.0409988
      k_e: 0.0863908
      tau_D: 41.8435
      tau_S: 59.1833
      S_IT: 0.00406046
      S_ID: 0.000419926
      S_IE: 0.0117072
      EGP0: 2.22551
      F01: 0.865626
      V_G: 13.7383
      V_I: 10.7365
    b_star_mU_min: 20.45051342136988
    carb_ratio_g_per_U: 20.175837366875655
  - name: p17
    weight_kg: 46.9663
    params:
      A_G: 0.8
      k12: 0.0521025
      k_a1: 0.0024589
      k_a2: 0.0504766
      k_a3: 0.0174514
      k_e: 0.169062
      tau_D: 48.3513
      tau_S: 85.1154
      S_IT: 0.00116542
      S_ID: 0.00028193
      S_IE: 0.0157251
      EGP0: 0.781235
      F01: 0.570503
      V_G: 7.56374
      V_I: 5.25052
    b_star_mU_min: 11.813228406071447
    carb_ratio_g_per_U: 2.5820731661601526
  - name: p18
    weight_kg: 50.9933
    params:
      A_G: 0.8
      k12: 0.0346164
      k_a1: 0.00397613
      k_a2: 0.0406456
      k_a3: 0.00682248
      k_e: 0.118862
      tau_D: 47.0908
      tau_S: 72.0558
      S_IT: 0.00172332
      S_ID: 0.000429758
      S_IE: 0.00989087
      EGP0: 0.832855
      F01: 0.568277
      V_G: 7.73147
      V_I: 5.80394
    b_star_mU_min: 9.280230776470383
    carb_ratio_g_per_U: 7.336371657388817
  - name: p19
    weight_kg: 58.5204
    params:
      A_G: 0.8
      k12: 0.0456843
      k_a1: 0.00585267
      k_a2: 0.0549092
      k_a3: 0.0260647
      k_e: 0.138601
      tau_D: 44.9974
      tau_S: 42.8333
      S_IT: 0.00108821
      S_ID: 0.000457479
      S_IE: 0.0192695
      EGP0: 1.07272
      F01: 0.628927
      V_G: 9.28142
      V_I: 6.85141
    b_star_mU_min: 14.647397571587371
    carb_ratio_g_per_U: 9.50889938134314
  - name: p20
    weight_kg: 69.0593
    params:
      A_G: 0.8
      k12: 0.0740002
      k_a1: 0.00746855
      k_a2: 0.0961322
      k_a3: 0.0304125
      k_e: 0.126256
      tau_D: 41.0521
      tau_S: 55.6808
      S_IT: 0.00258041
      S_ID: 0.000343084
      S_IE: 0.0214898
      EGP0: 1.06334
      F01: 0.765025
      V_G: 11.1253
      V_I: 7.6044
    b_star_mU_min: 9.436568005105771
    carb_ratio_g_per_U: 10.721452060807556
  - name: p21
    weight_kg: 72.2151
    params:
      A_G: 0.8
      k12: 0.0562024
      k_a1: 0.00286535
      k_a2: 0.0435563
      k_a3: 0.0263503
      k_e: 0.15233
      tau_D: 37.466
      tau_S: 68.3738
      S_IT: 0.00100065
      S_ID: 0.000416753
      S_IE: 0.0267477
      EGP0: 1.76033
      F01: 0.743563
      V_G: 11.3333
      V_I: 8.72485
    b_star_mU_min: 24.459395084244644
    carb_ratio_g_per_U: 7.661493026547437
  - name: p22
    weight_kg: 71.452
    params:
      A_G: 0.8
      k12: 0.0502682
      k_a1: 0.00587088
      k_a2: 0.0264642
      k_a3: 0.0200487
      k_e: 0.104668
      tau_D: 55.5893
      tau_S: 66.4169
      S_IT: 0.00200369
      S_ID: 0.000615413
      S_IE: 0.0130634
      EGP0: 1.57616
      F01: 0.725521
      V_G: 12.2436
      V_I: 8.20494
    b_star_mU_min: 15.48330754673888
    carb_ratio_g_per_U: 17.009944268105667
  - name: p23
    weight_kg: 74.1126
    params:
      A_G: 0.8
      k12: 0.0507357
      k_a1: 0.00483513
      k_a2: 0.0218408
      k_a3: 0.0342902
      k_e: 0.154903
      tau_D: 35.8022
      tau_S: 41.6352
      S_IT: 0.0022282
      S_ID: 0.000435419
      S_IE: 0.019149
      EGP0: 0.962883
      F01: 0.783935
      V_G: 11.9321
      V_I: 8.95561
    b_star_mU_min: 9.19010148552871
    carb_ratio_g_per_U: 7.653984662866363
  - name: p24
    weight_kg: 92.7335
    params:
      A_G: 0.8
      k12: 0.0640077
      k_a1: 0.0035377
      k_a2: 0.0586046
      k_a3: 0.0277035
      k_e: 0.11456
      tau_D: 42.6983
      tau_S: 85.8898
      S_IT: 0.00393405
      S_ID: 0.000454421
      S_IE: 0.012972
      EGP0: 1.44621
      F01: 1.09355
      V_G: 15.7257
      V_I: 10.9454
    b_star_mU_min: 10.945096109762986
    carb_ratio_g_per_U: 9.256789807733634
  - name: p25
    weight_kg: 49.2534
    params:
      A_G: 0.8
      k12: 0.0506107
      k_a1: 0.00307697
      k_a2: 0.0513626
      k_a3: 0.0393639
      k_e: 0.152643
      tau_D: 42.7381
      tau_S: 54.9096
      S_IT: 0.0011932
      S_ID: 0.000642796
      S_IE: 0.0178022
      EGP0: 0.828425
      F01: 0.460706
      V_G: 7.50782
      V_I: 6.1525
    b_star_mU_min: 14.623710804286524
    carb_ratio_g_per_U: 6.107779543956703
  - name: p26
    weight_kg: 65.261
    params:
      A_G: 0.8
      k12: 0.0529039
      k_a1: 0.00254034
      k_a2: 0.0460463
      k_a3: 0.0277515
      k_e: 0.144742
      tau_D: 30.9892
      tau_S: 59.3131
      S_IT: 0.00372673
      S_ID: 0.000357443
      S_IE: 0.0153719
      EGP0: 1.10693
      F01: 0.767816
      V_G: 10.8784
      V_I: 8.20213
    b_star_mU_min: 12.252600045414901
    carb_ratio_g_per_U: 8.088234676704314
  - name: p27
    weight_kg: 87.5271
    params:
      A_G: 0.8
      k12: 0.0347887
      k_a1: 0.00347318
      k_a2: 0.0345814
      k_a3: 0.014344
      k_e: 0.148297
      tau_D: 39.3926
      tau_S: 58.5748
      S_IT: 0.00173328
      S_ID: 0.000274462
      S_IE: 0.0136204
      EGP0: 1.46849
      F01: 0.922193
      V_G: 13.8381
      V_I: 10.5195
    b_star_mU_min: 23.973354398031
    carb_ratio_g_per_U: 6.521057170366314
  - name: p28
    weight_kg: 78.5173
    params:
      A_G: 0.8
      k12: 0.048309
      k_a1: 0.00184994
      k_a2: 0.118401
      k_a3: 0.0295703
      k_e: 0.132232
      tau_D: 42.3366
      tau_S: 58.8965
      S_IT: 0.000904123
      S_ID: 0.000685466
      S_IE: 0.0249051
      EGP0: 0.955146
      F01: 0.90304
      V_G: 12.6758
      V_I: 8.82714
    b_star_mU_min: 2.365736870050317
    carb_ratio_g_per_U: 4.665476789201206
  - name: p29
    weight_kg: 79.0826
    params:
      A_G: 0.8
      k12: 0.0377671
      k_a1: 0.00289047
      k_a2: 0.0335453
      k_a3: 0.0103536
      k_e: 0.168766
      tau_D: 40.5161
      tau_S: 58.9636
      S_IT: 0.00105469
      S_ID: 0.000392666
      S_IE: 0.0155683
      EGP0: 1.01721
      F01: 0.916981
      V_G: 11.386
      V_I: 9.44595
    b_star_mU_min: 8.198092755917436
    carb_ratio_g_per_U: 2.8641137276891997
