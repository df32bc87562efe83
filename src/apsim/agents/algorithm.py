"""The DQN family as apsim algorithms: the policy adapter and the preset registration.

The agent picks an action index; the adapter turns it into a multiple of each patient's b*
(SPEC §4). The network sees normalised inputs: CGM as (g − 108)/50 and basal rates as
multiples of the training patient's b*, so that inputs are O(1) whatever the units; the
normalisation is stored with the weights.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.dqn import DQNAgent, agent_generators, network_state, q_values
from apsim.agents.loop import train
from apsim.agents.networks import QNetwork
from apsim.agents.presets import PRESETS
from apsim.artifacts.checkpoint import load_checkpoint, save_checkpoint
from apsim.episode.seeding import training_agent_seed, training_env_seed
from apsim.errors import InputError
from apsim.policy import Patients, TrainingSession
from apsim.resources import check_memory
from apsim.scenario.models import Scenario
from apsim.sim import PatientParameters, optimal_basal

#: Input normalisation of the glucose readings [mg/dL]: (g − shift)/scale.
BG_SHIFT_MGDL, BG_SCALE_MGDL = 108.0, 50.0


def observation_normalisation(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(shift, scale) of the observation for the scenario's patient."""
    c = scenario.control
    params = PatientParameters.from_weights(scenario.patient.weight_kg, scenario.patient.params)
    b_star = float(optimal_basal(params)[0])
    shift = np.concatenate([np.full(c.bg_history_min, BG_SHIFT_MGDL), np.zeros(c.action_history)])
    scale = np.concatenate([np.full(c.bg_history_min, BG_SCALE_MGDL), np.full(c.action_history, b_star)])
    return shift.astype(np.float32), scale.astype(np.float32)


class DQNPolicy:
    """A DQN-family agent behind the :class:`apsim.policy.TrainablePolicy` contract.

    The policy holds only its Q-network, which is all that acting, saving and loading
    need; :meth:`learn` builds the learner (replay buffer, target network, optimiser) for
    the session's budget and keeps its online network afterwards. Before learning, the
    network is the one a learner with this seed starts from.
    """

    def __init__(self, config: DQNFamilyConfig, scenario: Scenario, seed: int = 0):
        self.config = config
        self.scenario = scenario
        self.seed = seed
        self.multipliers = np.asarray(scenario.control.actions, dtype=np.float64)
        c = scenario.control
        self.obs_dim = c.bg_history_min + c.action_history
        self.obs_shift, self.obs_scale = observation_normalisation(scenario)
        check_memory(4 * config.parameter_count(self.obs_dim, len(self.multipliers)),
                     f"a network of hidden_size {config.hidden_size} and {config.hidden_layers} layers")
        _, generator = agent_generators(training_agent_seed(seed))
        self.network = QNetwork(
            self.obs_dim,
            len(self.multipliers),
            config,
            generator=generator,
            obs_shift=self.obs_shift,
            obs_scale=self.obs_scale,
        )
        self._b_star = np.zeros(0)

    def reset(self, patients: Patients) -> None:
        c = patients.scenario.control
        if c.bg_history_min + c.action_history != self.obs_dim:
            raise InputError(
                f"the agent was trained on observations of {self.obs_dim} values but the scenario gives "
                f"{c.bg_history_min + c.action_history} (bg_history_min {c.bg_history_min} + action_history "
                f"{c.action_history}); evaluate it on a scenario with its training observation"
            )
        if len(patients.scenario.control.actions) != len(self.multipliers):
            raise InputError(
                f"the agent was trained with {len(self.multipliers)} actions but the scenario has "
                f"{len(patients.scenario.control.actions)}"
            )
        self._b_star = np.asarray(patients.b_star, dtype=np.float64)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Greedy actions (noisy layers at their mean weights) as basal rates [mU/min]."""
        index = q_values(self.network, observations).argmax(axis=1)
        return self.multipliers[index] * self._b_star

    def learner(self, total_steps: int) -> DQNAgent:
        """A fresh learner for a budget of ``total_steps`` env steps (β is annealed over it)."""
        check_memory(self.config.learner_memory(self.obs_dim, len(self.multipliers)),
                     f"a learner with buffer_size {self.config.buffer_size}")
        return DQNAgent(
            obs_dim=self.obs_dim,
            n_actions=len(self.multipliers),
            config=self.config,
            seed=training_agent_seed(self.seed),
            total_steps=total_steps,
            obs_shift=self.obs_shift,
            obs_scale=self.obs_scale,
        )

    def learn(self, session: TrainingSession) -> None:
        agent = self.learner(session.total_steps)
        self.network = agent.online
        env = session.make_env(num_envs=1)
        train(
            agent,
            env,
            session.total_steps,
            seed=training_env_seed(session.seed),
            on_episode=lambda row: session.record_episode(
                int(row["episode"]), int(row["step"]), float(row["return"]), int(row["length"])
            ),
            checkpoint_every=session.checkpoint_every,
            on_checkpoint=session.save_checkpoint,
            resume_state=session.resume_state,
            progress=session.progress,
        )

    def save(self, path: Path) -> None:
        save_checkpoint(Path(path), network_state(self.network))

    def load(self, path: Path) -> None:
        state = load_checkpoint(Path(path))
        try:
            self.network.load_state_dict(state)
        except Exception as err:
            detail = " ".join(str(err).split())[:200]
            raise InputError(f"{path}: not a valid checkpoint for this agent ({type(err).__name__}: {detail})") from None


def _factory(config: DQNFamilyConfig, scenario: Scenario, seed: int = 0) -> DQNPolicy:
    return DQNPolicy(config, scenario, seed)


def register_presets(register) -> None:
    """Register the eight presets of SPEC §4 (``dqn`` … ``rainbow``)."""
    for spec in PRESETS.values():
        register(spec.name, _factory, spec.config_cls, spec.summary, kind="learning")
