"""The deep Q-learning family: one learner with independent switches, eight presets.

Modules, one job each:

- ``config``: the validated hyperparameters of the family (pydantic, unknown keys rejected);
- ``presets``: the eight named presets of SPEC §4 (``dqn`` ... ``rainbow``) and ``PRESETS``;
- ``networks``: the MLP / dueling Q-networks with scalar or categorical heads;
- ``noisy``: factorised Gaussian ``NoisyLinear`` (Fortunato et al. 2018);
- ``distributional``: the C51 support and its loop-free projection (Bellemare et al. 2017);
- ``replay``: transitions and the uniform ring buffer (Mnih et al. 2015);
- ``sumtree``: sum-tree and min-tree for proportional sampling;
- ``prioritized``: proportional prioritized replay (Schaul et al. 2016);
- ``nstep``: the per-env n-step return accumulator (Sutton 1988; Hessel et al. 2018);
- ``dqn``: ``DQNAgent``, one learner read as the papers' pseudocode: acting, the update step and
  resumable state (the reference the stacked learner is tested against);
- ``loop``: the interaction loop of one ``DQNAgent`` over a gymnasium vector env (the reference);
- ``stacked``: K Q-networks held as stacked, padded tensors and run with batched products;
- ``group``: ``GroupLearner`` (K independent members, one per seed, updated together) and its
  lockstep interaction loop: what ``apsim train`` runs, for one seed or several;
- ``algorithm``: the DQN family behind apsim's policy contract (action index → rate) and its presets' registration;
- ``baselines``: the built-in baseline controllers.

Nothing is imported here so that ``import apsim.agents`` stays cheap (torch is heavy).
"""
