"""Tests of apsim.metrics: every definition of SPEC section 6 against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from apsim import metrics
from apsim.metrics import (
    CONSENSUS_COLUMNS,
    EPISODE_COLUMNS,
    EVENT_COLUMNS,
    SUMMARY_COLUMNS,
    episode_metrics,
    first_n_metrics,
    mean_trace_metrics,
    risk_index,
    summary,
    time_in_range,
)


def _zeros_like(bg: np.ndarray) -> np.ndarray:
    return np.zeros_like(np.asarray(bg, dtype=float))


def _episodes(bg, basal=None, bolus=None) -> dict[str, np.ndarray]:
    bg = np.asarray(bg, dtype=float)
    basal = _zeros_like(bg) if basal is None else basal
    bolus = _zeros_like(bg) if bolus is None else bolus
    return episode_metrics(bg, basal, bolus)


def _summary(bg, basal=None, bolus=None) -> dict:
    bg = np.asarray(bg, dtype=float)
    basal = _zeros_like(bg) if basal is None else basal
    bolus = _zeros_like(bg) if bolus is None else bolus
    return summary(bg, basal, bolus)


# --------------------------------------------------------------------------- ranges


def test_range_bounds_are_inclusive_and_outside_is_strict():
    # 4 readings: 69.999 below, 70 in, 180 in, 180.001 above.
    # TIR = 2/4 = 50 %, TBR70 = 1/4 = 25 %, TAR180 = 1/4 = 25 %.
    m = _episodes([[69.999, 70.0, 180.0, 180.001]])
    assert m["tir"][0] == pytest.approx(50.0)
    assert m["tbr70"][0] == pytest.approx(25.0)
    assert m["tar180"][0] == pytest.approx(25.0)


def test_exact_bounds_alone_are_fully_in_range():
    # Only 70 and 180: both inclusive -> TIR 100 %, nothing below or above.
    m = _episodes([[70.0, 180.0, 70.0, 180.0]])
    assert m["tir"][0] == 100.0
    assert m["tbr70"][0] == 0.0
    assert m["tar180"][0] == 0.0


def test_time_in_range_helper_works_along_last_axis():
    # Row 0: 70, 100 in; 60 out -> 2/3 = 66.67 %. Row 1: 180 in; 181, 200 out -> 1/3.
    bg = np.array([[70.0, 100.0, 60.0], [180.0, 181.0, 200.0]])
    np.testing.assert_allclose(time_in_range(bg, 70, 180), [200 / 3, 100 / 3])
    # 1-D input gives a scalar (0-d) result: 2 of 3 readings in 70..180.
    assert float(time_in_range(np.array([70.0, 180.0, 181.0]), 70, 180)) == pytest.approx(
        200 / 3
    )


def test_tight_range_is_70_to_140_inclusive():
    # 70 in, 140 in, 140.001 out, 69.9 out -> TITR = 2/4 = 50 %, while TIR = 3/4 = 75 %.
    m = _episodes([[70.0, 140.0, 140.001, 69.9]])
    assert m["titr"][0] == pytest.approx(50.0)
    assert m["tir"][0] == pytest.approx(75.0)


def test_tbr54_is_strictly_below_54():
    # 53.999 counts; 54 does not -> TBR54 = 1/4 = 25 %. Below 70: 53.999, 54, 60 -> 75 %.
    m = _episodes([[53.999, 54.0, 60.0, 100.0]])
    assert m["tbr54"][0] == pytest.approx(25.0)
    assert m["tbr70"][0] == pytest.approx(75.0)


def test_tar250_is_strictly_above_250():
    # 250 does not count, 250.001 does -> TAR250 = 1/4 = 25 %. Above 180: three -> 75 %.
    m = _episodes([[250.0, 250.001, 181.0, 100.0]])
    assert m["tar250"][0] == pytest.approx(25.0)
    assert m["tar180"][0] == pytest.approx(75.0)


@settings(max_examples=50, deadline=None)
@given(
    arrays(
        float,
        st.tuples(st.integers(1, 4), st.integers(1, 30)),
        elements=st.floats(20.0, 600.0),
    )
)
def test_tir_tar_tbr_partition_every_episode(bg):
    # Every reading is exactly one of below (< 70), in (70..180) or above (> 180).
    m = _episodes(bg)
    np.testing.assert_allclose(m["tir"] + m["tar180"] + m["tbr70"], 100.0)
    assert np.all(m["tbr54"] <= m["tbr70"])
    assert np.all(m["tar250"] <= m["tar180"])
    assert np.all(m["titr"] <= m["tir"])


# --------------------------------------------------------------------------- risk


def test_risk_is_near_zero_at_112_5():
    # ln(112.5) = 4.72295; ^1.084 = 5.38081; f = 1.509 * (5.38081 - 5.381) = -2.9e-4;
    # r = 10 f^2 = 8.3e-7 -> LBGI + HBGI < 1e-5.
    lbgi, hbgi = risk_index(np.full((1, 1440), 112.5))
    assert lbgi[0] + hbgi[0] < 1e-5


def test_lbgi_hbgi_hand_values():
    # g = 50:  ln 50 = 3.91202, ^1.084 = 4.38695, f = 1.509 * (4.38695 - 5.381) = -1.50001,
    #          r = 10 * 2.25004 = 22.5004 (a low reading: counts in LBGI only).
    # g = 300: ln 300 = 5.70378, ^1.084 = 6.60208, f = 1.509 * (6.60208 - 5.381) = 1.84261,
    #          r = 10 * 3.39520 = 33.9520 (a high reading: counts in HBGI only).
    # Trace [50, 300, 112.5, 112.5]: LBGI = (22.5004 + ~0) / 4 = 5.6251, HBGI = 33.952 / 4.
    lbgi, hbgi = risk_index(np.array([[50.0, 300.0, 112.5, 112.5]]))
    assert lbgi[0] == pytest.approx(22.5004 / 4, rel=1e-4)
    assert hbgi[0] == pytest.approx(33.9520 / 4, rel=1e-4)


def test_risk_index_splits_low_and_high_per_episode():
    # Episode 0 all at 50 -> LBGI = 22.5004, HBGI = 0. Episode 1 all at 300 -> the reverse.
    m = _episodes([[50.0, 50.0], [300.0, 300.0]])
    np.testing.assert_allclose(m["lbgi"], [22.5004, 0.0], rtol=1e-4)
    np.testing.assert_allclose(m["hbgi"], [0.0, 33.9520], rtol=1e-4)


# --------------------------------------------------------------------------- moments


def test_mean_sd_cv_gmi_within_episode():
    # [100, 200]: mean 150; SD ddof 0 = 50 (ddof 1 would be 70.71);
    # CV = 100 * 50 / 150 = 33.333 %; GMI = 3.31 + 0.02392 * 150 = 3.31 + 3.588 = 6.898 %.
    m = _episodes([[100.0, 200.0]])
    assert m["mean_bg"][0] == pytest.approx(150.0)
    assert m["sd_bg"][0] == pytest.approx(50.0)
    assert m["cv"][0] == pytest.approx(100.0 / 3.0)
    assert m["gmi"][0] == pytest.approx(6.898)


def test_gmi_formula_at_154():
    # Bergenstal 2018 anchor: mean 154 mg/dL -> 3.31 + 0.02392 * 154 = 3.31 + 3.68368 = 6.99368.
    m = _episodes([[154.0] * 10])
    assert m["gmi"][0] == pytest.approx(6.99368)
    assert m["cv"][0] == 0.0


def test_sd_across_episodes_uses_ddof_1():
    # Episode TIRs: [100, 0]; mean 50; ddof 1: sqrt((50^2 + 50^2) / 1) = 70.7107 (ddof 0: 50).
    # Episode means [100, 200] -> mean_bg_mean 150, mean_bg_sd = 70.7107 likewise.
    s = _summary([[100.0, 100.0], [200.0, 200.0]])
    assert s["tir_mean"] == pytest.approx(50.0)
    assert s["tir_sd"] == pytest.approx(50.0 * np.sqrt(2.0))
    assert s["mean_bg_mean"] == pytest.approx(150.0)
    assert s["mean_bg_sd"] == pytest.approx(50.0 * np.sqrt(2.0))
    # Within each episode the SD is 0; its mean and SD across episodes are 0 too.
    assert s["sd_bg_mean"] == 0.0
    assert s["sd_bg_sd"] == 0.0


def test_single_episode_sd_across_is_zero():
    # One episode [100, 200]: nothing to spread across, so every *_sd is 0.0,
    # while the within-episode sd_bg_mean is still 50.
    s = _summary([[100.0, 200.0]])
    assert all(s[f"{name}_sd"] == 0.0 for name in CONSENSUS_COLUMNS)
    assert s["sd_bg_mean"] == pytest.approx(50.0)


# --------------------------------------------------------------------------- insulin


def test_tdi_for_one_day_constant_basal_and_one_bolus():
    # 6 mU/min * 1440 min = 8640 mU = 8.64 U, plus a 3000 mU = 3 U bolus -> 11.64 U/day.
    n = 1440
    basal = np.full((1, n), 6.0)
    bolus = np.zeros((1, n))
    bolus[0, 420] = 3000.0
    m = _episodes(np.full((1, n), 120.0), basal, bolus)
    assert m["tdi_U_day"][0] == pytest.approx(11.64)
    assert m["basal_mean"][0] == pytest.approx(6.0)
    assert m["sigma_a"][0] == 0.0


def test_tdi_scales_a_36_hour_episode_to_a_day():
    # 6 mU/min * 2160 min = 12960 mU, plus 3000 mU = 15960 mU = 15.96 U over 1.5 days
    # -> 15.96 / 1.5 = 10.64 U/day.
    n = 2160
    basal = np.full((1, n), 6.0)
    bolus = np.zeros((1, n))
    bolus[0, 0] = 3000.0
    m = _episodes(np.full((1, n), 120.0), basal, bolus)
    assert m["tdi_U_day"][0] == pytest.approx(10.64)


def test_basal_mean_and_sigma_a_within_episode_ddof_0():
    # Basal alternating 4, 8 mU/min: mean 6; SD ddof 0 = 2 (ddof 1 over 4 samples: 2.309).
    # TDI: 24 mU over 4 min -> 24 / 1000 U * 1440 / 4 = 8.64 U/day.
    basal = np.array([[4.0, 8.0, 4.0, 8.0]])
    m = _episodes(np.full((1, 4), 120.0), basal)
    assert m["basal_mean"][0] == pytest.approx(6.0)
    assert m["sigma_a"][0] == pytest.approx(2.0)
    assert m["tdi_U_day"][0] == pytest.approx(8.64)


# --------------------------------------------------------------------------- mean trace


def test_mean_trace_differs_from_per_episode_means():
    # Episode 0: [60, 100]; episode 1: [200, 100]. Each is half out of range (TIR 50 %),
    # but the mean trace [130, 100] is fully in range (TIR 100 %).
    bg = np.array([[60.0, 100.0], [200.0, 100.0]])
    mt = mean_trace_metrics(bg)
    assert mt["tir_mean_trace"] == 100.0
    assert mt["tar_mean_trace"] == 0.0
    assert mt["tbr_mean_trace"] == 0.0
    m = _episodes(bg)
    np.testing.assert_allclose(m["tir"], [50.0, 50.0])
    assert first_n_metrics(bg)["tir_14"] == pytest.approx(50.0)
    # Episode 0 is 50 % below, episode 1 50 % above -> tbr_14 = 25, tar_14 = 25.
    assert first_n_metrics(bg)["tbr_14"] == pytest.approx(25.0)
    assert first_n_metrics(bg)["tar_14"] == pytest.approx(25.0)


def test_mu_and_sigma_average_episode_moments_with_ddof_0():
    # Episode means 80 and 150 -> mu = 115.
    # Episode SDs (ddof 0): [60, 100] -> 20, [200, 100] -> 50 -> sigma = 35
    # (ddof 1 would give (28.28 + 70.71) / 2 = 49.5; the SD of the mean trace would be 15).
    mt = mean_trace_metrics(np.array([[60.0, 100.0], [200.0, 100.0]]))
    assert mt["mu"] == pytest.approx(115.0)
    assert mt["sigma"] == pytest.approx(35.0)


def test_mean_trace_below_and_above():
    # Mean trace of [[50, 300, 100], [60, 200, 100]] = [55, 250, 100]:
    # 1/3 below, 1/3 above, 1/3 in range.
    mt = mean_trace_metrics(np.array([[50.0, 300.0, 100.0], [60.0, 200.0, 100.0]]))
    assert mt["tbr_mean_trace"] == pytest.approx(100 / 3)
    assert mt["tar_mean_trace"] == pytest.approx(100 / 3)
    assert mt["tir_mean_trace"] == pytest.approx(100 / 3)


# --------------------------------------------------------------------------- first 14


def test_first_14_uses_only_the_first_14_episodes():
    # 14 episodes at 100 (TIR 100) then 6 at 200 (TAR 100): the first 14 are all in range.
    # Over all 20 the mean TIR would be 14 / 20 * 100 = 70 %.
    bg = np.vstack([np.full((14, 5), 100.0), np.full((6, 5), 200.0)])
    f = first_n_metrics(bg)
    assert f == {"tir_14": 100.0, "tar_14": 0.0, "tbr_14": 0.0}
    s = _summary(bg)
    assert s["tir_14"] == 100.0
    assert s["tir_mean"] == pytest.approx(70.0)


def test_first_14_uses_all_episodes_when_fewer():
    # 3 episodes with TIR 100, 0, 0 (the last one below range): mean TIR 33.33,
    # TAR (0 + 100 + 0) / 3 = 33.33, TBR (0 + 0 + 100) / 3 = 33.33.
    bg = np.array([[100.0, 100.0], [200.0, 200.0], [60.0, 60.0]])
    f = first_n_metrics(bg)
    assert f["tir_14"] == pytest.approx(100 / 3)
    assert f["tar_14"] == pytest.approx(100 / 3)
    assert f["tbr_14"] == pytest.approx(100 / 3)


def test_first_n_honours_n():
    # With n = 1 only episode 0 (TIR 100) counts; with n = 2, (100 + 0) / 2 = 50.
    bg = np.array([[100.0, 100.0], [200.0, 200.0]])
    assert first_n_metrics(bg, n=1)["tir_14"] == 100.0
    assert first_n_metrics(bg, n=2)["tir_14"] == pytest.approx(50.0)


# --------------------------------------------------------------------------- summary


def test_severe_hypo_episodes_counts_episodes_with_any_reading_below_54():
    # Episode 0: one reading 53.9 -> counts. Episode 1: minimum exactly 54 -> does not.
    # Episode 2: in range -> no. Episode 3: three readings below 54 -> counts once.
    bg = np.array(
        [
            [120.0, 53.9, 120.0, 120.0],
            [54.0, 54.0, 120.0, 120.0],
            [120.0, 120.0, 120.0, 120.0],
            [40.0, 45.0, 50.0, 120.0],
        ]
    )
    s = _summary(bg)
    assert s["severe_hypo_episodes"] == 2
    assert isinstance(s["severe_hypo_episodes"], int)


def test_summary_keys_follow_summary_columns():
    s = _summary(np.full((3, 10), 120.0))
    assert tuple(s) == SUMMARY_COLUMNS
    assert SUMMARY_COLUMNS[:8] == (
        "tir_mean_trace",
        "tar_mean_trace",
        "tbr_mean_trace",
        "mu",
        "sigma",
        "tir_14",
        "tar_14",
        "tbr_14",
    )
    assert SUMMARY_COLUMNS[8:12] == ("tir_mean", "tir_sd", "titr_mean", "titr_sd")
    # SPEC section 6: after the consensus means and SDs come the three counts, in this order.
    assert SUMMARY_COLUMNS[-5:] == (
        "tdi_U_day_mean",
        "tdi_U_day_sd",
        "severe_hypo_episodes",
        "hypo70_events",
        "hypo54_events",
    )
    # 5 mean-trace + 3 first-14 + 2 * 15 consensus + 3 counts = 41 columns.
    assert len(SUMMARY_COLUMNS) == 41
    # Event counts are summed, not summarised by mean and SD.
    assert not any(k.startswith("hypo") and k.endswith(("_mean", "_sd")) for k in SUMMARY_COLUMNS)
    counts = {"severe_hypo_episodes", "hypo70_events", "hypo54_events"}
    assert all(type(s[k]) is int for k in counts)
    assert all(isinstance(v, float) for k, v in s.items() if k not in counts)


def test_episode_columns_match_spec_and_episode_metrics():
    assert CONSENSUS_COLUMNS == (
        "tir",
        "titr",
        "tbr70",
        "tbr54",
        "tar180",
        "tar250",
        "mean_bg",
        "sd_bg",
        "cv",
        "gmi",
        "lbgi",
        "hbgi",
        "basal_mean",
        "sigma_a",
        "tdi_U_day",
    )
    assert EVENT_COLUMNS == ("hypo70_events", "hypo54_events")
    assert EPISODE_COLUMNS == CONSENSUS_COLUMNS + EVENT_COLUMNS
    m = _episodes(np.full((3, 10), 120.0))
    assert tuple(m) == EPISODE_COLUMNS
    assert all(v.shape == (3,) for v in m.values())
    assert all(m[name].dtype == np.int64 for name in EVENT_COLUMNS)


def test_summary_hand_values_two_episodes():
    # Episode 0: bg [60, 100], basal 1 mU/min, no bolus.
    # Episode 1: bg [200, 100], basal 3 mU/min, 1000 mU bolus in minute 0.
    # mean_bg: 80, 150 -> mean 115, SD (ddof 1) = 70 / sqrt(2) = 49.4975.
    # gmi: 3.31 + 0.02392 * 80 = 5.2236 and 3.31 + 0.02392 * 150 = 6.898 -> mean 6.0608.
    # tdi: ep0 2 mU over 2 min -> 0.002 U * 720 = 1.44 U/day;
    #      ep1 (6 + 1000) mU = 1.006 U * 720 = 724.32 U/day -> mean (1.44 + 724.32) / 2 = 362.88.
    # basal_mean: 1 and 3 -> mean 2, SD (ddof 1) = sqrt(2) = 1.41421.
    bg = np.array([[60.0, 100.0], [200.0, 100.0]])
    basal = np.array([[1.0, 1.0], [3.0, 3.0]])
    bolus = np.array([[0.0, 0.0], [1000.0, 0.0]])
    s = summary(bg, basal, bolus)
    assert s["tir_mean_trace"] == 100.0
    assert s["mean_bg_mean"] == pytest.approx(115.0)
    assert s["mean_bg_sd"] == pytest.approx(70.0 / np.sqrt(2.0))
    assert s["gmi_mean"] == pytest.approx(6.0608)
    assert s["tdi_U_day_mean"] == pytest.approx(362.88)
    assert s["basal_mean_mean"] == pytest.approx(2.0)
    assert s["basal_mean_sd"] == pytest.approx(np.sqrt(2.0))
    assert s["tbr54_mean"] == 0.0
    assert s["severe_hypo_episodes"] == 0


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("bg", "basal", "bolus", "message"),
    [
        (np.full(10, 120.0), np.zeros(10), np.zeros(10), "2-D"),
        (np.full((1, 2, 3), 120.0), np.zeros((1, 2, 3)), np.zeros((1, 2, 3)), "2-D"),
        (np.full((2, 10), 120.0), np.zeros((2, 9)), np.zeros((2, 10)), "basal"),
        (np.full((2, 10), 120.0), np.zeros((2, 10)), np.zeros((1, 10)), "bolus"),
        (np.array([[120.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)), "> 0"),
        (np.array([[120.0, -5.0]]), np.zeros((1, 2)), np.zeros((1, 2)), "> 0"),
        (np.array([[120.0, np.nan]]), np.zeros((1, 2)), np.zeros((1, 2)), "finite"),
        (np.array([[120.0, 120.0]]), np.array([[1.0, -1.0]]), np.zeros((1, 2)), "basal"),
        (np.array([[120.0, 120.0]]), np.zeros((1, 2)), np.array([[np.inf, 0]]), "bolus"),
        (np.zeros((0, 10)), np.zeros((0, 10)), np.zeros((0, 10)), "at least one"),
    ],
)
def test_invalid_input_raises_value_error(bg, basal, bolus, message):
    with pytest.raises(ValueError, match=message):
        episode_metrics(bg, basal, bolus)
    with pytest.raises(ValueError):
        summary(bg, basal, bolus)


def test_mean_trace_and_first_n_validate_glucose():
    with pytest.raises(ValueError, match="2-D"):
        mean_trace_metrics(np.full(5, 120.0))
    with pytest.raises(ValueError, match="> 0"):
        first_n_metrics(np.array([[120.0, 0.0]]))
    with pytest.raises(ValueError, match="n must be"):
        first_n_metrics(np.full((2, 5), 120.0), n=0)
    with pytest.raises(ValueError, match="> 0"):
        risk_index(np.array([120.0, -1.0]))


def test_public_api_is_exported():
    for name in ("episode_metrics", "mean_trace_metrics", "first_n_metrics", "summary",
                 "time_in_range", "risk_index", "hypo_events", "EPISODE_COLUMNS",
                 "SUMMARY_COLUMNS", "CONSENSUS_COLUMNS", "EVENT_COLUMNS"):
        assert name in metrics.__all__
        assert hasattr(metrics, name)
