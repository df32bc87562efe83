"""Compatibility only: the import paths of apsim 0.1's ``apsim.training`` package.

apsim 0.1 kept the DQN interaction loop, seeding, evaluation and run orchestration together in
``apsim.training``. They now live in their own layers (docs/architecture.md). This module maps
every old path onto the module that holds the code today, so that plugins written against
0.1 keep working::

    apsim.training.seeding        -> apsim.episode.seeding
    apsim.training.loop           -> apsim.agents.loop
    apsim.training.evaluation     -> apsim.runs.evaluation
    apsim.training.evaluate_run   -> apsim.runs.evaluation
    apsim.training.run            -> apsim.runs.train
    apsim.training.policies       -> apsim.runs.trained

Nothing inside apsim imports this module; new code should import the new paths. Other moved
names are re-exported where plugin authors met them: ``apsim.plugins`` still offers
``AlgorithmRegistry`` and ``AlgorithmSpec`` (now in :mod:`apsim.policy.registry`).
"""

from __future__ import annotations

import importlib
import sys

OLD_PATHS = {
    "apsim.training.seeding": "apsim.episode.seeding",
    "apsim.training.loop": "apsim.agents.loop",
    "apsim.training.evaluation": "apsim.runs.evaluation",
    "apsim.training.evaluate_run": "apsim.runs.evaluation",
    "apsim.training.run": "apsim.runs.train",
    "apsim.training.policies": "apsim.runs.trained",
}
"""Old module path -> the module that holds its code now."""


for _old, _new in OLD_PATHS.items():
    if _old.startswith(f"{__name__}."):
        # Importing the parent package runs this first, and the import system then finds the
        # child in sys.modules, so ``import apsim.training.seeding`` yields the new module.
        sys.modules.setdefault(_old, importlib.import_module(_new))
        setattr(sys.modules[__name__], _old.rsplit(".", 1)[1], sys.modules[_old])
