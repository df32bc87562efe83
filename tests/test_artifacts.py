"""Tests of apsim.artifacts: atomic writes and checkpoints (SPEC §7).

An interrupted write must leave the previous file (or none) and no temporary file behind;
checkpoints round-trip numpy state as tensors and load with ``weights_only=True`` only.
"""

from __future__ import annotations

import json
import os
import pickle
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from apsim.artifacts.checkpoint import load_checkpoint, save_checkpoint, to_safe_tree
from apsim.artifacts.io import atomic_write, read_csv, write_columns_csv, write_csv, write_json, write_text
from apsim.errors import InputError


def current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


class Boom(Exception):
    pass


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_replaces_the_file(tmp_path):
    target = tmp_path / "sub" / "dir" / "out.bin"  # parents are created
    atomic_write(target, lambda f: f.write(b"first"))
    atomic_write(target, lambda f: f.write(b"second"))
    assert target.read_bytes() == b"second"
    assert names(target.parent) == ["out.bin"]


@pytest.mark.parametrize("error", [Boom, KeyboardInterrupt])
def test_a_failing_write_keeps_the_old_content_and_no_temp_file(tmp_path, error):
    target = tmp_path / "data.csv"
    write_text(target, "old content\n")

    def half_then_fail(handle):
        handle.write(b"new, half-written")
        handle.flush()
        raise error("interrupted")

    with pytest.raises(error):
        atomic_write(target, half_then_fail)
    assert target.read_text() == "old content\n"
    assert names(tmp_path) == ["data.csv"]


def test_a_failing_first_write_leaves_nothing(tmp_path):
    def fail(handle):
        handle.write(b"x")
        raise Boom

    with pytest.raises(Boom):
        atomic_write(tmp_path / "new.txt", fail)
    assert names(tmp_path) == []


def test_write_csv_failing_mid_rows_keeps_the_old_file(tmp_path):
    target = tmp_path / "curve.csv"
    write_csv(target, ["a", "b"], [[1, 2.5]])

    def rows():
        yield [3, 4.0]
        raise Boom

    with pytest.raises(Boom):
        write_csv(target, ["a", "b"], rows())
    assert target.read_text() == "a,b\n1,2.5\n"
    assert names(tmp_path) == ["curve.csv"]


def test_write_json_failing_keeps_the_old_file(tmp_path):
    target = tmp_path / "config.json"
    write_json(target, {"seed": 1})
    with pytest.raises(TypeError):
        write_json(target, {"seed": 2, "bad": object()})
    assert json.loads(target.read_text()) == {"seed": 1}
    assert names(tmp_path) == ["config.json"]


def test_written_files_get_normal_permissions(tmp_path):
    expected = 0o666 & ~current_umask()
    if expected == 0o600:
        pytest.skip("the umask itself makes new files private; nothing to tell apart from mkstemp's 0600")
    paths = [
        write_text(tmp_path / "a.txt", "x"),
        write_json(tmp_path / "b.json", {"x": 1}),
        write_csv(tmp_path / "c.csv", ["x"], [[1]]),
        write_columns_csv(tmp_path / "d.csv", {"x": np.arange(3)}, {"x": "%d"}),
        save_checkpoint(tmp_path / "e.pt", {"w": np.zeros(2)}),
    ]
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert stat.S_IMODE(plain.stat().st_mode) == expected
    for path in paths:
        assert stat.S_IMODE(path.stat().st_mode) == expected, path.name


def test_write_json_handles_numpy_and_paths(tmp_path):
    target = write_json(tmp_path / "x.json", {"a": np.float64(1.5), "b": np.arange(3), "c": Path("runs") / "x"})
    assert json.loads(target.read_text()) == {"a": 1.5, "b": [0, 1, 2], "c": "runs/x"}


def test_csv_round_trip(tmp_path):
    target = write_csv(tmp_path / "t.csv", ["episode", "return", "name"], [[0, -1.25, "a"], [1, np.float32(2.0), "b,c"]])
    header, rows = read_csv(target)
    assert header == ["episode", "return", "name"]
    assert rows == [["0", "-1.25", "a"], ["1", "2", "b,c"]]


def test_write_columns_csv(tmp_path):
    target = write_columns_csv(
        tmp_path / "bg.csv", {"minute": np.arange(3), "bg": np.array([100.0, 101.5, 99.25])}, {"minute": "%d", "bg": "%.2f"}
    )
    assert target.read_text() == "minute,bg\n0,100.00\n1,101.50\n2,99.25\n"


# --------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trips_numpy_state_as_tensors(tmp_path):
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(3, 4)).astype(np.float32)
    state = {
        "format": 1,
        "weights": weights,
        "strided": np.arange(12.0).reshape(3, 4)[:, ::2],  # not contiguous
        "nested": {"counts": np.array([1, 2, 3], dtype=np.int64), "scalar": np.float64(0.5), "step": np.int64(7)},
        "curve": [[0, 10, -1.5, 10], [1, 25, -2.0, 15]],
        "pair": (1, "two"),
        "rng": rng.bit_generator.state["state"]["state"],
    }
    path = save_checkpoint(tmp_path / "ck.pt", state)
    loaded = load_checkpoint(path)

    assert isinstance(loaded["weights"], torch.Tensor)
    assert loaded["weights"].dtype == torch.float32
    assert np.array_equal(np.asarray(loaded["weights"]), weights)
    assert np.array_equal(np.asarray(loaded["strided"]), np.arange(12.0).reshape(3, 4)[:, ::2])
    assert loaded["nested"]["counts"].dtype == torch.int64
    assert loaded["nested"]["scalar"] == 0.5 and type(loaded["nested"]["scalar"]) is float
    assert loaded["nested"]["step"] == 7 and type(loaded["nested"]["step"]) is int
    assert loaded["curve"] == state["curve"]
    assert loaded["pair"] == (1, "two")
    assert loaded["rng"] == state["rng"]
    assert names(tmp_path) == ["ck.pt"]


def test_saved_tensors_do_not_share_memory_with_the_arrays(tmp_path):
    array = np.zeros(3)
    tree = to_safe_tree({"a": array})
    array[0] = 5.0
    assert float(tree["a"][0]) == 0.0


def test_checkpoints_load_with_weights_only(tmp_path):
    path = save_checkpoint(tmp_path / "ck.pt", {"w": np.ones(2), "n": 3})
    state = torch.load(path, weights_only=True)
    assert torch.equal(state["w"], torch.ones(2, dtype=torch.float64)) and state["n"] == 3


@pytest.mark.parametrize(
    "content",
    [b"", b"not a checkpoint at all", bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8))],
    ids=["empty", "text", "random"],
)
def test_load_checkpoint_refuses_corrupt_files(tmp_path, content):
    path = tmp_path / "ck.pt"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        load_checkpoint(path)
    assert err.value.exit_code == 2
    [line] = err.value.problems
    assert "ck.pt" in line and "\n" not in line


def test_load_checkpoint_refuses_a_truncated_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "ck.pt", {"w": np.ones(1000)})
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(InputError, match="corrupt"):
        load_checkpoint(path)


def test_load_checkpoint_refuses_missing_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")


def test_load_checkpoint_refuses_non_dictionaries(tmp_path):
    torch.save([torch.ones(2)], tmp_path / "list.pt")
    with pytest.raises(InputError, match="expected a dictionary"):
        load_checkpoint(tmp_path / "list.pt")


class RunsCode:
    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("how", ["torch.save", "pickle"])
def test_load_checkpoint_never_executes_pickled_code(tmp_path, how):
    marker = tmp_path / "executed"
    path = tmp_path / "evil.pt"
    if how == "torch.save":
        torch.save({"w": RunsCode(str(marker))}, path)
    else:
        path.write_bytes(pickle.dumps({"w": RunsCode(str(marker))}, protocol=2))
    with pytest.raises(InputError, match="unsafe"):
        load_checkpoint(path)
    assert not marker.exists()
