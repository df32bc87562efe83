"""Where every random stream comes from (SPEC §5).

- Evaluation episode k of an evaluation with seed s draws from
  ``numpy.random.SeedSequence([s, k])``; the same for every algorithm, so comparisons are
  paired episode by episode, and one episode can be replayed alone from (s, k).
- Training streams are spawned from ``SeedSequence([seed, TRAINING_TAG, purpose])``, a
  different tag, so they never collide with evaluation streams.
"""

from __future__ import annotations

import numpy as np

#: Tag that separates training streams from evaluation streams ("TRAN" in ASCII).
TRAINING_TAG = 0x5452414E
_ENV, _AGENT = 0, 1


def evaluation_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator of evaluation episode ``episode`` under evaluation seed ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, episode])))


def evaluation_rngs(seed: int, episodes: int, first: int = 0) -> list[np.random.Generator]:
    """Generators of episodes ``first`` .. ``first + episodes - 1``."""
    return [evaluation_rng(seed, k) for k in range(first, first + episodes)]


def _training_int(seed: int, purpose: int) -> int:
    return int(np.random.SeedSequence([seed, TRAINING_TAG, purpose]).generate_state(1, np.uint32)[0])


def training_env_seed(seed: int) -> int:
    """The integer that seeds the training environments' ``reset(seed=...)``."""
    return _training_int(seed, _ENV)


def training_agent_seed(seed: int) -> int:
    """The integer that seeds the agent (network initialisation, exploration, replay sampling)."""
    return _training_int(seed, _AGENT)
