"""Runs: training a policy into a run directory, evaluating one, and reading them back.

- :mod:`~apsim.runs.rundir`: the run directory type, its record (``config.json``) and files;
- :mod:`~apsim.runs.train`: one training run (or a group of seeds), with checkpoints and resume;
- :mod:`~apsim.runs.eval_curve`: the greedy evaluation curve written during training;
- :mod:`~apsim.runs.evaluation`: one evaluation, simulated in a batch and written to disk;
- :mod:`~apsim.runs.trained`: rebuilding a trained policy from its run directory.

Nothing is imported here so that ``import apsim.runs`` stays cheap.
"""
