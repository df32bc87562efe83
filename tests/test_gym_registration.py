"""``apsim/T1D-v0`` from gymnasium, each case in a fresh interpreter (README, "Using apsim from
gymnasium").

gymnasium 1.x has no plugin discovery: the id exists once :mod:`apsim` is imported, or when
the id names the module (``"apsim:apsim/T1D-v0"``), which gymnasium imports itself. Without
either, gymnasium's own ``NamespaceNotFound`` is raised, a message apsim cannot change.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap


def fresh(code: str) -> subprocess.CompletedProcess:
    """``code`` run by a new interpreter of this venv (nothing imported beforehand)."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120)


def last_json(result: subprocess.CompletedProcess) -> dict:
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_the_module_form_works_without_importing_apsim():
    result = fresh("""
        import json, sys
        import gymnasium as gym
        assert "apsim" not in sys.modules
        env = gym.make("apsim:apsim/T1D-v0")
        obs, info = env.reset(seed=0)
        vec = gym.make_vec("apsim:apsim/T1D-v0", num_envs=3)
        vobs, vinfo = vec.reset(seed=0)
        print(json.dumps({"env": type(env.unwrapped).__name__, "obs": list(obs.shape), "b_star": info["b_star"],
                          "vec": type(vec).__name__, "vobs": list(vobs.shape), "vb_star": len(vinfo["b_star"])}))
    """)
    got = last_json(result)
    assert got["env"] == "T1DEnv" and got["vec"] == "T1DVectorEnv"
    assert got["vobs"] == [3, got["obs"][0]] and got["vb_star"] == 3 and got["b_star"] > 0


def test_the_plain_id_works_after_import_apsim():
    """The plain id exists once apsim is imported; ``import apsim`` itself loads none of the
    simulator, pydantic or torch (they load when an env is made), and its ``hookimpl`` is
    the plugin package's."""
    result = fresh("""
        import json, sys
        import gymnasium as gym
        import apsim
        cheap = [m for m in ("numba", "scipy", "pydantic", "torch", "apsim.envs", "apsim.plugins") if m in sys.modules]
        env = gym.make("apsim/T1D-v0", mode="eval", action_mode="rate")
        vec = gym.make_vec("apsim/T1D-v0", num_envs=2, mode="eval")
        print(json.dumps({"env": type(env.unwrapped).__name__, "vec": type(vec).__name__,
                          "vector_entry_point": gym.spec("apsim/T1D-v0").vector_entry_point,
                          "action": type(env.action_space).__name__, "loaded_by_import_apsim": cheap,
                          "hookimpl": apsim.hookimpl is __import__("apsim.plugins").plugins.hookimpl}))
    """)
    got = last_json(result)
    assert got == {"env": "T1DEnv", "vec": "T1DVectorEnv", "vector_entry_point": "apsim.envs.vector:T1DVectorEnv",
                   "action": "Box", "loaded_by_import_apsim": [], "hookimpl": True}


def test_the_plain_id_without_import_is_gymnasium_s_namespace_error():
    result = fresh("""
        import gymnasium as gym
        try:
            gym.make("apsim/T1D-v0")
        except gym.error.NamespaceNotFound as err:
            print("NamespaceNotFound:", err)
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("NamespaceNotFound: Namespace apsim not found")
