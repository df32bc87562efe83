"""Tests of apsim.artifacts: atomic writes and checkpoints (SPEC §7).

An interrupted write must leave the previous file (or none) and no temporary file behind;
checkpoints round-trip numpy state as tensors and load with ``weights_only=True`` only.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import stat
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apsim.artifacts import io as artifacts_io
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


# --------------------------------------------------------------------------- write_columns_csv bytes
#
# The fast writer must give exactly the bytes of formatting every cell with ``fmt % v`` (``str(v)``
# for text) and joining with "," and "\n". The reference below does just that, cell by cell.

FIXED_FORMATS = [f"%.{d}f" for d in range(7)]


def reference_csv(columns, formats) -> bytes:
    names = list(columns)
    lines = [",".join(names)]
    for i in range(len(columns[names[0]])):
        cells = []
        for name in names:
            value = columns[name][i]
            cells.append(str(value) if formats[name] == "%s" else formats[name] % float(value))
        lines.append(",".join(cells))
    return ("\n".join(lines) + "\n").encode("utf-8")


def written(tmp_path, columns, formats) -> bytes:
    return write_columns_csv(tmp_path / "columns.csv", columns, formats).read_bytes()


def assert_as_printf(tmp_path, columns, formats):
    assert written(tmp_path, columns, formats) == reference_csv(columns, formats)


def one_column_per_format(values, formats):
    columns = {f"c{k}": np.asarray(values, dtype=np.float64) for k in range(len(formats))}
    return columns, {f"c{k}": fmt for k, fmt in enumerate(formats)}


def test_columns_csv_random_floats_of_many_magnitudes(tmp_path):
    rng = np.random.default_rng(1)
    n = 40_000  # several chunks of rows
    values = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-6, 6, n)
    assert_as_printf(tmp_path, *one_column_per_format(values, [*FIXED_FORMATS, "%d"]))


def test_columns_csv_half_way_decimals_round_like_printf(tmp_path):
    halves = [0.5, 1.5, 2.5, 3.5, 0.125, 0.375, 0.625, 2.675, 1.005, 1.00005, 0.00005, 1.2345, 1.2355,
              0.0000005, 1.0000005, 123.4565, 1234.56785, 0.45, 0.55, 99.995, 9.5, 10.5, 1e-7]
    values = np.array(halves)
    values = np.concatenate([values, np.nextafter(values, np.inf), np.nextafter(values, -np.inf)])
    values = np.concatenate([values, -values])
    assert "%.2f" % 0.125 == "0.12" and "%.0f" % 2.5 == "2"  # printf rounds exact ties to even
    assert_as_printf(tmp_path, *one_column_per_format(values, FIXED_FORMATS))


def test_columns_csv_signed_zeros_and_values_rounding_to_zero(tmp_path):
    values = [-0.00001, -0.0, 0.0, -1e-300, 5e-324, -5e-324, 0.00004, -0.00005, -0.4, -0.5, 0.5, 1e-9]
    out = written(tmp_path, *one_column_per_format(values, ["%.4f", "%.0f", "%d"])).decode()
    assert out.splitlines()[1:3] == ["-0.0000,-0,0", "-0.0000,-0,0"]
    assert_as_printf(tmp_path, *one_column_per_format(values, ["%.4f", "%.0f", "%d", "%.6f"]))


def test_columns_csv_nan_and_infinities(tmp_path):
    values = [np.nan, np.inf, -np.inf, 1.25, -np.nan, 0.0]
    out = written(tmp_path, *one_column_per_format(values, ["%.4f", "%.0f"])).decode()
    assert out.splitlines()[1:4] == ["nan,nan", "inf,inf", "-inf,-inf"]
    assert_as_printf(tmp_path, *one_column_per_format(values, ["%.4f", "%.0f", "%.2f"]))


@pytest.mark.parametrize(("value", "error"), [(np.nan, ValueError), (np.inf, OverflowError), (-np.inf, OverflowError)])
def test_columns_csv_percent_d_of_nan_or_infinity_raises_like_printf(tmp_path, value, error):
    with pytest.raises(error):
        write_columns_csv(tmp_path / "x.csv", {"x": np.array([1.0, value, 2.0])}, {"x": "%d"})
    assert not (tmp_path / "x.csv").exists()


def test_columns_csv_large_values(tmp_path):
    values = [1e15, 2.0**53, -(2.0**53), 1e300, -1e300, 2.0**40, 2.0**40 - 1, 2.0**50, 2.0**50 - 1, 2.0**62,
              1.7976931348623157e308, 123456789012.345678, 99999999.99995, 9999.99995, 1e7, 1e8 + 0.5]
    assert_as_printf(tmp_path, *one_column_per_format(values, [*FIXED_FORMATS, "%d"]))


def test_columns_csv_integers(tmp_path):
    ints = np.arange(-20_000, 20_000)
    columns = {"int": ints, "float": ints.astype(np.float64), "tenths": ints / 10.0,
               "big": ints * 123_456_789_013, "zero": np.zeros(ints.size, dtype=np.int64)}
    formats = {"int": "%d", "float": "%d", "tenths": "%d", "big": "%d", "zero": "%d"}
    assert_as_printf(tmp_path, columns, formats)
    assert "%d" % -0.5 == "0" and "%d" % -3.7 == "-3"


def test_columns_csv_few_and_all_distinct_values(tmp_path):
    rng = np.random.default_rng(2)
    n = 20_000
    bolus = np.zeros(n)
    bolus[rng.choice(n, 40, replace=False)] = 5000.0
    columns = {"basal": np.full(n, 13.3), "bolus": bolus, "two": np.tile([0.25, -7.125], n // 2),
               "distinct": rng.uniform(-500, 500, n), "steps": np.repeat(np.arange(20) * 0.1, n // 20)}
    formats = {"basal": "%.4f", "bolus": "%.2f", "two": "%.2f", "distinct": "%.3f", "steps": "%.1f"}
    assert_as_printf(tmp_path, columns, formats)


def test_columns_csv_text_columns(tmp_path):
    n = 5_000
    columns = {
        "runs": np.repeat(np.asarray(["adult#001", "child#002", "adult#001"], dtype=object), [2_000, 2_000, 1_000]),
        "alternating": np.asarray(["a", "Zoë", "患者 7", ""] * (n // 4)),  # a numpy str array
        "minute": np.arange(n),
        "single": np.asarray(["only"] * n, dtype=object),
    }
    formats = {"runs": "%s", "alternating": "%s", "minute": "%d", "single": "%s"}
    assert_as_printf(tmp_path, columns, formats)
    rows = written(tmp_path, columns, formats).decode().splitlines()
    assert rows[1] == "adult#001,a,0,only" and rows[2] == "adult#001,Zoë,1,only" and rows[4] == "adult#001,,3,only"


def test_columns_csv_text_that_is_not_plain_strings_is_written_as_str(tmp_path):
    columns = {"mixed": np.asarray(["a", 1, 2.5, None, np.str_("b")], dtype=object), "x": np.arange(5)}
    assert written(tmp_path, columns, {"mixed": "%s", "x": "%d"}) == b"mixed,x\na,0\n1,1\n2.5,2\nNone,3\nb,4\n"


@pytest.mark.parametrize("bad", ["a,b", 'say "hi"', "line\nbreak", "carriage\rreturn"])
def test_columns_csv_refuses_text_needing_quotes(tmp_path, bad):
    names = np.asarray(["fine"] * 10 + [bad] + ["fine"] * 10, dtype=object)
    with pytest.raises(ValueError, match="holds a comma, quote or line break"):
        write_columns_csv(tmp_path / "x.csv", {"m": np.arange(21), "patient": names}, {"m": "%d", "patient": "%s"})
    assert not (tmp_path / "x.csv").exists()


def test_columns_csv_refuses_columns_of_different_lengths(tmp_path):
    with pytest.raises(ValueError, match="different lengths"):
        write_columns_csv(tmp_path / "x.csv", {"a": np.arange(3), "b": np.zeros(4)}, {"a": "%d", "b": "%.2f"})


def test_columns_csv_with_no_rows_is_the_header(tmp_path):
    columns = {"episode": np.zeros(0), "bg": np.zeros(0), "patient": np.asarray([], dtype=object)}
    assert written(tmp_path, columns, {"episode": "%d", "bg": "%.4f", "patient": "%s"}) == b"episode,bg,patient\n"


def test_columns_csv_other_formats(tmp_path):
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.normal(0, 100, 3_000), [0.0, -0.0, 0.125, 2.5]])
    assert_as_printf(tmp_path, *one_column_per_format(values, ["%g", "%.8f", "%5.1f", "%e", "%i", "%.3e", "%+.2f"]))
    values = np.concatenate([values, [np.nan, np.inf, -np.inf]])
    assert_as_printf(tmp_path, *one_column_per_format(values, ["%g", "%.8f", "%5.1f", "%e"]))


def test_columns_csv_rows_written_by_python_land_in_place(tmp_path):
    rng = np.random.default_rng(4)
    n = 50_000
    bg = np.round(rng.uniform(40, 400, n), 3)  # 3 decimals: printed with 2, many are exact ties or near
    bg[rng.choice(n, 200, replace=False)] = rng.choice([0.125, -0.375, 2.5, np.nan, np.inf, 1e17], 200)
    columns = {"episode": np.repeat(np.arange(n // 100), 100), "bg": bg, "cgm": bg * 1.0001,
               "patient": np.repeat(np.asarray(["p1", "patient-two"], dtype=object), n // 2)}
    assert_as_printf(tmp_path, columns, {"episode": "%d", "bg": "%.2f", "cgm": "%.0f", "patient": "%s"})


def bg_like_columns(episodes: int, rng):
    n = episodes * 2160
    bolus, carbs = np.zeros(n), np.zeros(n)
    bolus[rng.choice(n, 3 * episodes, replace=False)] = 5000.0
    carbs[rng.choice(n, 3 * episodes, replace=False)] = rng.choice([20.0, 45.5, 60.0, 12.25], 3 * episodes)
    columns = {"episode": np.repeat(np.arange(episodes), 2160), "minute": np.tile(np.arange(2160), episodes),
               "bg_mgdl": rng.uniform(40, 400, n), "basal_mU_min": np.full(n, 13.3), "bolus_mU": bolus,
               "carbs_g": carbs, "cgm_mgdl": rng.uniform(40, 400, n), "guarded": np.zeros(n),
               "patient": np.repeat(np.asarray(["adult#001"], dtype=object), n)}
    formats = {"episode": "%d", "minute": "%d", "bg_mgdl": "%.4f", "basal_mU_min": "%.4f", "bolus_mU": "%.2f",
               "carbs_g": "%.3f", "cgm_mgdl": "%.4f", "guarded": "%d", "patient": "%s"}
    return columns, formats


def test_columns_csv_bg_workload_takes_the_fast_path(tmp_path, monkeypatch):
    columns, formats = bg_like_columns(10, np.random.default_rng(5))
    expected = reference_csv(columns, formats)

    def no_plain_path(*args):
        raise AssertionError("the bg.csv columns took the cell-by-cell path")

    monkeypatch.setattr(artifacts_io, "plain_csv_text", no_plain_path)
    assert written(tmp_path, columns, formats) == expected


def test_columns_csv_matches_numpy_savetxt(tmp_path):
    columns, formats = bg_like_columns(2, np.random.default_rng(6))
    del columns["patient"], formats["patient"]
    buffer = io.BytesIO()
    np.savetxt(buffer, np.column_stack(list(columns.values())), fmt=list(formats.values()), delimiter=",",
               header=",".join(columns), comments="")
    assert written(tmp_path, columns, formats) == buffer.getvalue()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True), min_size=1, max_size=30),
    fmt=st.sampled_from([*FIXED_FORMATS, "%d"]),
    scale=st.sampled_from([1.0, 1e-4, 1e4, 1e12]),
)
def test_columns_csv_any_floats_as_printf(tmp_path, values, fmt, scale):
    with np.errstate(over="ignore"):
        x = np.asarray(values) * scale
    columns = {"x": x, "name": np.asarray(["n"] * len(values), dtype=object)}
    formats = {"x": fmt, "name": "%s"}
    try:
        expected = reference_csv(columns, formats)
    except (ValueError, OverflowError) as error:  # "%d" of NaN or infinity
        with pytest.raises(type(error)):
            written(tmp_path, columns, formats)
    else:
        assert written(tmp_path, columns, formats) == expected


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
