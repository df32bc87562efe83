"""What a plugin's checkpoint state may hold, and what ``resume_state`` gives back.

A fake trainable policy saves a state through ``TrainingSession.save_checkpoint`` inside a
real ``train_run``, is interrupted, and reads ``session.resume_state`` on ``resume=True``:
the path that ``apsim train`` and ``apsim train --resume`` take. docs/plugins.md
("Checkpoints and resuming") and the ``save_checkpoint`` lines of
:class:`apsim.policy.TrainingSession` state what these tests check; the guide's own
``best-multiple`` example is run from the guide's text, interrupted and resumed.
"""

from __future__ import annotations

import csv
import math
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import BaseModel, ConfigDict

from apsim.envs import T1DVectorEnv
from apsim.errors import InputError
from apsim.plugins import collect_algorithms, hookimpl, make_plugin_manager
from apsim.runs.train import train_run
from apsim.scenario import default_scenario


class Interrupted(Exception):
    """Stands for Ctrl-C after the first checkpoint."""


class StateConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StatePolicy:
    """Saves ``STATE[0]`` (and records curve rows around it), then stops; on resume, keeps the
    ``resume_state`` it was given in ``RESUMED``."""

    STATE: list = []
    RESUMED: list = []

    def __init__(self, config, scenario, seed: int = 0):
        pass

    def reset(self, patients) -> None:
        pass

    def act(self, observations):
        return np.zeros(len(observations))

    def learn(self, session) -> None:
        if session.resume_state is None:
            session.record_episode(0, 10, 1.0, 10)
            session.save_checkpoint(StatePolicy.STATE[0])
            session.record_episode(1, 20, 2.0, 10)  # after the checkpoint: lost on resume
            raise Interrupted
        StatePolicy.RESUMED.append(session.resume_state)
        session.record_episode(1, 20, 3.0, 10)

    def save(self, path: Path) -> None:
        torch.save({"w": torch.zeros(1)}, path)

    def load(self, path: Path) -> None:
        pass


class Plugin:
    __name__ = "state-plugin"

    @hookimpl
    def register_algorithms(self, register):
        register("state-saver", StatePolicy, StateConfig, "saves a state and stops", kind="learning")


SPEC = collect_algorithms(make_plugin_manager(plugins=[Plugin()], autoload=False)).get("state-saver")


def session_env() -> T1DVectorEnv:
    """The environment ``TrainingSession.make_env(1)`` builds for the default scenario."""
    return T1DVectorEnv(num_envs=1, scenario=default_scenario(), mode="train")


def round_trip(state: dict, out: Path) -> dict:
    """``state`` saved by a training run, then the ``resume_state`` of ``--resume``."""
    StatePolicy.STATE[:] = [state]
    StatePolicy.RESUMED.clear()
    kwargs = dict(steps=100, seed=0, out=out, checkpoint_every=10, eval_every=None)
    with pytest.raises(Interrupted):
        train_run(SPEC, SPEC.make_config(), default_scenario(), **kwargs)
    train_run(SPEC, SPEC.make_config(), default_scenario(), resume=True, **kwargs)
    [resumed] = StatePolicy.RESUMED
    return resumed


def test_what_each_allowed_type_comes_back_as(tmp_path):
    generator = np.random.default_rng(7)
    state = {
        "tensor": torch.arange(3, dtype=torch.float32),
        "array_f64": np.arange(6.0).reshape(2, 3),
        "array_f32": np.arange(3, dtype=np.float32),
        "array_i64": np.arange(3),
        "array_bool": np.array([True, False]),
        "array_0d": np.array(2.5),
        "np_float32": np.float32(0.1),
        "np_float64": np.float64(0.25),
        "np_int64": np.int64(7),
        "np_bool": np.bool_(True),
        "int": 3,
        "big_int": 2**100,
        "float": 1.5,
        "nan": math.nan,
        "bool": False,
        "str": "text",
        "none": None,
        "list": [1, 2.5, "a"],
        "tuple": (1, 2),
        "int_keys": {1: "one", 2: "two"},
        "ordered": OrderedDict(b=1, a=2),
        "nested": {"a": [np.arange(2), (np.int64(1), np.float32(0.5))]},
        "rng": generator.bit_generator.state,
    }
    back = round_trip(state, tmp_path / "run")

    assert list(back) == list(state)
    assert type(back["tensor"]) is torch.Tensor and torch.equal(back["tensor"], state["tensor"])
    # numpy arrays come back as tensors of the same dtype and shape ...
    for key, dtype in (("array_f64", torch.float64), ("array_f32", torch.float32), ("array_i64", torch.int64),
                       ("array_bool", torch.bool)):
        assert type(back[key]) is torch.Tensor and back[key].dtype == dtype, key
        assert np.array_equal(back[key].numpy(), state[key]) and back[key].shape == state[key].shape, key
    # ... except a 0-d array, which comes back with shape (1,)
    assert back["array_0d"].shape == (1,) and float(back["array_0d"]) == 2.5
    # numpy scalars come back as Python numbers (a float32 widened to float)
    assert type(back["np_float32"]) is float and back["np_float32"] == float(np.float32(0.1)) != 0.1
    assert type(back["np_float64"]) is float and back["np_float64"] == 0.25
    assert type(back["np_int64"]) is int and back["np_int64"] == 7
    assert type(back["np_bool"]) is bool and back["np_bool"] is True
    # Python values come back as they were; tuples stay tuples
    for key in ("int", "big_int", "float", "bool", "str", "list", "tuple", "int_keys"):
        assert type(back[key]) is type(state[key]) and back[key] == state[key], key
    assert back["none"] is None and math.isnan(back["nan"])
    # any dict comes back as a plain dict, in its order
    assert type(back["ordered"]) is dict and list(back["ordered"].items()) == [("b", 1), ("a", 2)]
    [array, pair] = back["nested"]["a"]
    assert type(array) is torch.Tensor and array.tolist() == [0, 1]
    assert pair == (1, 0.5) and type(pair) is tuple and type(pair[0]) is int
    # a numpy generator's state round-trips (its 128-bit integers included) and restores it
    assert back["rng"] == state["rng"]
    restored = np.random.default_rng()
    restored.bit_generator.state = back["rng"]
    assert restored.random() == generator.random()


@pytest.mark.parametrize("value", [Path("model.pt"), np.dtype("float32"), np.random.default_rng(0)],
                         ids=["Path", "numpy-dtype", "numpy-Generator"])
def test_another_object_is_saved_but_refused_on_resume(tmp_path, value):
    with pytest.raises(InputError, match="corrupt or unsafe checkpoint"):
        round_trip({"value": value}, tmp_path / "run")


def test_an_object_array_is_refused_when_saved(tmp_path):
    StatePolicy.STATE[:] = [{"value": np.array([1, "a"], dtype=object)}]
    with pytest.raises(TypeError):
        train_run(SPEC, SPEC.make_config(), default_scenario(), steps=100, seed=0, out=tmp_path / "run",
                  checkpoint_every=10, eval_every=None)


def test_resume_cuts_the_learning_curve_back_to_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    round_trip({"step": 10}, out)
    with open(out / "learning_curve.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    # row 1 of the interrupted attempt (return 2.0, recorded after the checkpoint) is gone;
    # the resumed attempt's row 1 (return 3.0) follows the checkpoint's row 0
    assert [(row["episode"], row["return"]) for row in rows] == [("0", "1"), ("1", "3")]


def test_a_vector_env_state_resumes_mid_episode(tmp_path):
    """``env.get_state()`` in the state, ``env.set_state(...)`` on resume: the episode in
    progress goes on exactly as it would have."""
    env = session_env()
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([1]))
    back = round_trip({"env": env.get_state()}, tmp_path / "run")
    expected = [env.step(np.array([k % 3]))[0] for k in range(80)]  # through the episode's end (72 steps)
    resumed = session_env()
    resumed.set_state(back["env"])
    got = [resumed.step(np.array([k % 3]))[0] for k in range(80)]
    assert all(np.array_equal(a, b) for a, b in zip(expected, got, strict=True))



def guide_plugin(tmp_path: Path):
    """The guide's ``apsim_scaled.py`` with ``best-multiple`` appended, as a module."""
    import importlib.util
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    first = next(b for b in blocks if b.startswith('"""apsim-scaled'))
    second = next(b for b in blocks if "class BestMultiple(ScaledBasal)" in b)
    line = next(b for b in blocks if b.lstrip().startswith('register("best-multiple"'))
    anchor = "kind=\"baseline\")\n"
    source = first.replace(anchor, anchor + line, 1) + "\n" + second
    path = tmp_path / "apsim_scaled.py"
    path.write_text(source, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("apsim_scaled_guide", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_guide_s_best_multiple_resumes_exactly_and_runs_without_checkpoints(tmp_path):
    pm = make_plugin_manager(plugins=[guide_plugin(tmp_path)], autoload=False)
    assert pm.warnings == []
    spec = collect_algorithms(pm).get("best-multiple")
    config, scenario = spec.make_config(), default_scenario()
    common = dict(steps=600, seed=1, eval_every=None)

    def interrupt(steps, episodes, recent_return):
        if steps >= 400:
            raise Interrupted

    train_run(spec, config, scenario, out=tmp_path / "whole", checkpoint_every=200, **common)
    with pytest.raises(Interrupted):
        train_run(spec, config, scenario, out=tmp_path / "resumed", checkpoint_every=200, progress=interrupt, **common)
    outcome = train_run(spec, config, scenario, out=tmp_path / "resumed", checkpoint_every=200, resume=True, **common)
    assert outcome.resumed_from > 0
    train_run(spec, config, scenario, out=tmp_path / "none", checkpoint_every=None, **common)
    curves = [(tmp_path / name / "learning_curve.csv").read_bytes() for name in ("whole", "resumed", "none")]
    assert curves[0] == curves[1] == curves[2]
