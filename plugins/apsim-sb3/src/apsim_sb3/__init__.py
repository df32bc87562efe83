"""apsim-sb3: Stable-Baselines3's DQN and PPO as apsim learning algorithms (an apsim plugin).

The plugin module :mod:`apsim_sb3.plugin` registers ``sb3-dqn`` and ``sb3-ppo`` (kind
``learning``); :mod:`apsim_sb3.config` holds their settings. Neither imports
Stable-Baselines3 or torch: :mod:`apsim_sb3.policies`, which does, is imported when an
algorithm is first built (``apsim train`` or ``apsim evaluate --run``), so listing
algorithms or evaluating a baseline never pays for it.
"""

from apsim_sb3.config import SB3DQNConfig, SB3PPOConfig

__version__ = "0.1.0"

__all__ = ["SB3DQNConfig", "SB3PPOConfig", "__version__"]
