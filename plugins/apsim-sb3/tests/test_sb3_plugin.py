"""Tests of the apsim-sb3 plugin: sb3-dqn and sb3-ppo as apsim sees them.

The plugin is injected with ``make_plugin_manager(plugins=[apsim_sb3.plugin],
autoload=False)``, so the tests exercise this module whatever is installed, through the real
command line (``build_app(pm)`` with typer's runner): ``apsim algos``, ``apsim train``
(interrupted and ``--resume``d, compared with an uninterrupted run), ``apsim evaluate --run``.
"""

from __future__ import annotations

import inspect
import json
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from pydantic import ValidationError  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

import apsim_sb3.plugin  # noqa: E402
from apsim_sb3 import policies  # noqa: E402
from apsim.agents.presets import DQNConfig  # noqa: E402
from apsim.cli import build_app  # noqa: E402
from apsim.errors import InputError  # noqa: E402
from apsim.plugins import collect_algorithms, make_plugin_manager, plugin_versions  # noqa: E402
from apsim.envs import T1DVectorEnv  # noqa: E402
from apsim.policy import Patients, TrainablePolicy, TrainingSession  # noqa: E402
from apsim.runs.train import train_run  # noqa: E402
from apsim.scenario import load_scenario  # noqa: E402
from apsim.sim import PatientParameters, optimal_basal  # noqa: E402
from apsim_sb3 import SB3DQNConfig, SB3PPOConfig  # noqa: E402

PM = make_plugin_manager(plugins=[apsim_sb3.plugin], autoload=False)
REGISTRY = collect_algorithms(PM)
SCENARIO = load_scenario(None)
#: One small run per algorithm: algo: (--set overrides, interrupt after this many steps, the
#: step of the last checkpoint before it).
#: PPO's rollouts are shortened to 144 steps so that 600 steps make four updates; its
#: checkpoints fall on rollout boundaries (288, 432 for --checkpoint-every 200).
RUNS = {
    "sb3-dqn": ([], 250, 200),
    "sb3-ppo": (["n_steps=144", "batch_size=48"], 450, 432),
}
STEPS, CHECKPOINT_EVERY, EVAL_EVERY, SEED = 600, 200, 300, 5


def runner() -> CliRunner:
    if "mix_stderr" in inspect.signature(CliRunner.__init__).parameters:  # click < 8.2
        return CliRunner(mix_stderr=False)
    return CliRunner()


def apsim(*args) -> tuple[int, str, str]:
    result = runner().invoke(build_app(PM), [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def train_args(algo: str, out: Path) -> list[str]:
    sets = [arg for assignment in RUNS[algo][0] for arg in ("--set", assignment)]
    return ["train", "--algo", algo, "--steps", STEPS, "--checkpoint-every", CHECKPOINT_EVERY,
            "--eval-every", EVAL_EVERY, "--seed", SEED, "--out", out, *sets]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Each algorithm trained without interruption through ``apsim train``."""
    root = tmp_path_factory.mktemp("sb3")
    out = {}
    for algo in RUNS:
        code, stdout, stderr = apsim(*train_args(algo, root / algo))
        assert code == 0, stderr
        assert stdout.strip() == (root / algo).as_posix()
        out[algo] = root / algo
    return out


def model_weights(path: Path) -> dict[str, torch.Tensor]:
    state = torch.load(path, weights_only=True)
    assert state["format"] == 1
    return state["policy"]


# --------------------------------------------------------------------------- registration


def test_the_plugin_registers_two_learning_algorithms_that_require_sb3():
    assert PM.warnings == []
    for name, config in (("sb3-dqn", SB3DQNConfig), ("sb3-ppo", SB3PPOConfig)):
        spec = REGISTRY.get(name)
        assert spec.kind == "learning" and spec.config is config and spec.requires == ("stable-baselines3",)
        assert spec.summary and "\n" not in spec.summary
    assert plugin_versions(PM, REGISTRY)["stable-baselines3"] == version("stable-baselines3")


def test_apsim_algos_lists_both_beside_dqn():
    code, stdout, stderr = apsim("algos", "--json")
    assert code == 0, stderr
    kinds = {row["name"]: row["kind"] for row in json.loads(stdout)}
    assert kinds["sb3-dqn"] == kinds["sb3-ppo"] == kinds["dqn"] == "learning"


def test_importing_the_plugin_and_listing_algorithms_does_not_import_sb3():
    code = (
        "import sys, apsim_sb3.plugin, apsim.integrations\n"
        "from apsim.cli import build_app\n"
        "from apsim.plugins import collect_algorithms, make_plugin_manager\n"
        "from typer.testing import CliRunner\n"
        "pm = make_plugin_manager(plugins=[apsim_sb3.plugin], autoload=False)\n"
        "assert 'sb3-dqn' in collect_algorithms(pm)\n"
        "assert CliRunner().invoke(build_app(pm), ['algos']).exit_code == 0\n"
        "heavy = sorted(m for m in ('stable_baselines3', 'torch') if m in sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_configs_have_defaults_descriptions_and_forbid_unknown_keys():
    for config in (SB3DQNConfig, SB3PPOConfig):
        config()
        for name, field in config.model_fields.items():
            assert not field.is_required() and field.description, name
        with pytest.raises(ValidationError):
            config(learning_rate=1e-3)
    dqn, ours = DQNConfig(), SB3DQNConfig()
    for name in ("hidden_size", "hidden_layers", "lr", "gamma", "batch_size", "buffer_size", "target_update_interval",
                 "grad_clip_norm", "eps_start", "eps_final", "eps_decay"):
        assert getattr(ours, name) == getattr(dqn, name), name
    assert ours.learning_starts == dqn.effective_learning_starts


# --------------------------------------------------------------------------- train, evaluate, resume


@pytest.mark.parametrize("algo", list(RUNS))
def test_a_training_run_records_sb3s_version_and_a_weights_only_model(runs, algo):
    run = runs[algo]
    record = json.loads((run / "config.json").read_text())
    assert record["status"] == "complete" and record["algo"] == algo
    assert record["versions"]["stable-baselines3"] == version("stable-baselines3")
    weights = model_weights(run / "model.pt")
    assert weights and all(isinstance(t, torch.Tensor) for t in weights.values())
    rows = (run / "learning_curve.csv").read_text().splitlines()
    assert rows[0] == "episode,step,return,length" and len(rows) > 5
    assert int(rows[-1].split(",")[1]) <= STEPS
    assert len((run / "eval_curve.csv").read_text().splitlines()) == 1 + 2 * 5  # steps 300 and 600
    assert not (run / "checkpoint.pt").exists()


@pytest.mark.parametrize("algo", list(RUNS))
def test_apsim_evaluate_runs_the_trained_policy(runs, algo, tmp_path):
    code, stdout, stderr = apsim("evaluate", "--run", runs[algo], "--episodes", 3, "--out", tmp_path / "eval", "--json")
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary and (tmp_path / "eval" / "summary.csv").is_file()


@pytest.mark.parametrize("algo", list(RUNS))
def test_a_resumed_run_equals_the_uninterrupted_one(runs, algo, tmp_path, monkeypatch):
    spec = REGISTRY.get(algo)
    config = spec.make_config(dict(a.split("=") for a in RUNS[algo][0]))
    _, stop, checkpointed = RUNS[algo]

    def interrupt(steps, episodes, recent_return):
        if steps >= stop:
            raise KeyboardInterrupt

    b = tmp_path / "B"
    with pytest.raises(KeyboardInterrupt):
        train_run(spec, config, SCENARIO, steps=STEPS, seed=SEED, out=b, checkpoint_every=CHECKPOINT_EVERY,
                  eval_every=EVAL_EVERY, plugin_versions=plugin_versions(PM, REGISTRY), progress=interrupt)
    assert (b / "checkpoint.pt").is_file() and not (b / "model.pt").exists()
    saved = torch.load(b / "checkpoint.pt", weights_only=True)["policy"]
    assert saved["algo"] == algo and saved["counters"]["num_timesteps"] == checkpointed

    restored = []
    restore = policies._SB3Policy._restore

    def spy(self, model, env, callback, state):
        restore(self, model, env, callback, state)
        restored.append(model.num_timesteps)

    monkeypatch.setattr(policies._SB3Policy, "_restore", spy)
    code, _, stderr = apsim(*train_args(algo, b), "--resume")
    assert code == 0, stderr
    assert restored == [checkpointed]  # it continued from the checkpoint, not from scratch

    a = runs[algo]
    assert (b / "learning_curve.csv").read_bytes() == (a / "learning_curve.csv").read_bytes()
    assert (b / "eval_curve.csv").read_bytes() == (a / "eval_curve.csv").read_bytes()
    wa, wb = model_weights(a / "model.pt"), model_weights(b / "model.pt")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_a_corrupt_or_foreign_model_gives_exit_2_and_one_line(runs, tmp_path):
    for name, content in (("corrupt", b"not a torch file"), ("foreign", (runs["sb3-ppo"] / "model.pt").read_bytes())):
        run = tmp_path / name
        shutil.copytree(runs["sb3-dqn"], run)
        (run / "model.pt").write_bytes(content)
        code, stdout, stderr = apsim("evaluate", "--run", run, "--episodes", 1)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert code == 2 and stdout == "" and "Traceback" not in stderr, stderr
        assert len(lines) == 1 and lines[0].startswith("error: ") and "model.pt" in lines[0], stderr
    assert "not an sb3-dqn checkpoint" in lines[0]


# --------------------------------------------------------------------------- the policy


def test_load_refuses_a_missing_file_or_another_algorithms_model(runs, tmp_path):
    dqn = REGISTRY.get("sb3-dqn")
    policy = dqn.factory(dqn.make_config(), SCENARIO, 0)
    assert isinstance(policy, TrainablePolicy)
    with pytest.raises(InputError, match="not found"):
        policy.load(tmp_path / "missing.pt")
    torch.save({"weight": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not an sb3-dqn checkpoint"):
        policy.load(tmp_path / "other.pt")


def test_resuming_from_another_algorithms_state_is_an_input_error():
    ppo = REGISTRY.get("sb3-ppo")
    policy = ppo.factory(ppo.make_config(), SCENARIO, 0)
    session = TrainingSession(
        scenario=SCENARIO, total_steps=100, seed=0,
        make_env=lambda num_envs=1, action_mode="discrete": T1DVectorEnv(num_envs, SCENARIO, action_mode=action_mode),
        record_episode=lambda *row: None, save_checkpoint=lambda state: None, checkpoint_every=None,
        resume_state={"format": 1, "algo": "sb3-dqn"},
    )
    with pytest.raises(InputError, match="not a state sb3-ppo saved"):
        policy.learn(session)


@pytest.mark.parametrize("algo", list(RUNS))
def test_act_turns_the_greedy_action_into_a_multiple_of_each_patients_b_star(runs, algo):
    spec = REGISTRY.get(algo)
    policy = spec.factory(spec.make_config(dict(a.split("=") for a in RUNS[algo][0])), SCENARIO, SEED)
    policy.load(runs[algo] / "model.pt")
    params = PatientParameters.from_weights(np.array([55.0, 70.0, 90.0]))
    patients = Patients(b_star=optimal_basal(params), params=params, scenario=SCENARIO)
    policy.reset(patients)
    obs = np.random.default_rng(0).uniform(60, 250, (3, policy.obs_dim)).astype(np.float32)
    index, _ = policy.policy.predict(obs, deterministic=True)
    multipliers = np.asarray(SCENARIO.control.actions)
    np.testing.assert_allclose(policy.act(obs), multipliers[index] * patients.b_star)
