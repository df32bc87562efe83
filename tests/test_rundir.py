"""Tests of apsim.runs.rundir: the run directory type (SPEC §7).

One type owns a run directory: its file names, its versioned record, its status, the
learning curve, the checkpoint, the resume check and the lock.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import stat
from pathlib import Path

import pytest

from apsim.errors import InputError
from apsim.runs.rundir import (
    RECORD_VERSION,
    EvaluationRecord,
    RunDir,
    TrainingRecord,
    package_versions,
    parse_record,
)
from apsim.scenario import default_scenario


def training_record(**changes) -> TrainingRecord:
    values = dict(algo="dqn", algo_package="apsim", algo_config={"lr": 0.001}, seed=0, steps=2000,
                  checkpoint_every=1000, scenario=default_scenario().model_dump(mode="json"),
                  versions={"apsim": "0"})
    values.update(changes)
    return TrainingRecord(**values)


def evaluation_record(**changes) -> EvaluationRecord:
    values = dict(algo="basal", algo_config={}, episodes=3, seed=1000, skip_prob=0.0,
                  scenario=default_scenario().model_dump(mode="json"), versions={"apsim": "0"})
    values.update(changes)
    return EvaluationRecord(**values)


def finished_training(path: Path, record: TrainingRecord | None = None) -> RunDir:
    run = RunDir(path).prepare()
    record = record or training_record()
    for name in (RunDir.MODEL, RunDir.CURVE_FIGURE):
        (run / name).write_bytes(b"x")
    run.write_curve([[0, 72, 1.5, 72]])
    run.write_record(record.model_copy(update={"status": "complete", "episodes": 1}))
    return run


# --------------------------------------------------------------------------- the directory


def test_prepare_creates_missing_and_accepts_empty(tmp_path):
    assert RunDir(tmp_path / "a" / "b").prepare().path.is_dir()
    (tmp_path / "empty").mkdir()
    assert RunDir(tmp_path / "empty").prepare().path == tmp_path / "empty"


def test_prepare_refuses_non_empty_and_names_the_way_out(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "old.csv").write_text("keep")
    with pytest.raises(InputError) as err:
        RunDir(tmp_path / "run").prepare(hint="pass --resume")
    assert err.value.exit_code == 2
    assert "not empty; pass --resume" in str(err.value)
    RunDir(tmp_path / "run").prepare(overwrite=True)
    RunDir(tmp_path / "run").prepare(resume=True)
    assert (tmp_path / "run" / "old.csv").read_text() == "keep"  # nothing is deleted


def test_prepare_refuses_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a directory"):
        RunDir(tmp_path / "file").prepare(overwrite=True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_prepare_refuses_a_read_only_directory_before_any_work(tmp_path):
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(stat.S_IRUSR | stat.S_IXUSR)
    with pytest.raises(InputError, match="not writable"):
        RunDir(tmp_path / "ro").prepare()


def test_prepare_removes_its_own_stale_temporaries_only(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / ".checkpoint.pt.abc123.tmp").write_bytes(b"half")
    (run / "notes.tmp").write_text("the user's")
    RunDir(run).prepare(resume=True)
    assert sorted(p.name for p in run.iterdir()) == ["notes.tmp"]


def test_clear_deletes_known_files_only(tmp_path):
    run = finished_training(tmp_path / "run")
    (run / "mine.txt").write_text("keep")
    run.clear()
    assert sorted(p.name for p in run.path.iterdir()) == ["mine.txt"]


def _hold_lock(path: str, ready, release) -> None:
    with RunDir(path).lock():
        ready.set()
        release.wait(10)


def test_lock_stops_a_second_writer(tmp_path):
    context = multiprocessing.get_context("spawn")
    ready, release = context.Event(), context.Event()
    holder = context.Process(target=_hold_lock, args=(str(tmp_path / "run"), ready, release))
    holder.start()
    try:
        assert ready.wait(30)
        with pytest.raises(InputError, match="another apsim process is writing"), RunDir(tmp_path / "run").lock():
            pass
    finally:
        release.set()
        holder.join(30)
    with RunDir(tmp_path / "run").lock():  # free again once the holder is gone
        pass


def test_package_versions_include_core_packages_and_plugins():
    versions = package_versions({"apsim-pid": "9.9"})
    assert {"python", "apsim", "numpy", "torch", "gymnasium"} <= set(versions)
    assert versions["torch"] != "not installed"
    assert versions["apsim-pid"] == "9.9"


# --------------------------------------------------------------------------- the record


def test_record_round_trips_and_is_versioned(tmp_path):
    run = RunDir(tmp_path).prepare()
    record = training_record()
    run.write_record(record)
    data = json.loads((run / RunDir.CONFIG).read_text())
    assert data["record_version"] == RECORD_VERSION and "train_seconds" not in data
    assert run.read_record() == record


def test_a_round1_record_is_migrated(tmp_path):
    """apsim 0.1 wrote no version and kept the training time in the record."""
    data = training_record().model_dump(mode="json")
    del data["record_version"]
    data.update(status="complete", train_seconds=12.5, episodes=1)
    record = parse_record(data, "config.json")
    assert isinstance(record, TrainingRecord) and record.status == "complete" and record.episodes == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"seed": "abc"}, "seed"),
        ({"steps": 0}, "steps"),
        ({"record_version": 99}, "record version 99"),
        ({"command": "nonsense"}, "not an apsim run record"),
        ({"extra_key": 1}, "extra_key"),
    ],
)
def test_a_bad_record_is_an_input_error_naming_the_field(tmp_path, change, message):
    data = training_record().model_dump(mode="json")
    data.update(change)
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(InputError) as err:
        RunDir(tmp_path).read_record()
    assert err.value.exit_code == 2
    assert message in " ".join(err.value.problems)
    assert all("\n" not in line for line in err.value.problems)


@pytest.mark.parametrize("content", [b"", b"{", b"\xff\xfe", b"[1, 2]", b"1" * 5000])
def test_an_unreadable_record_is_an_input_error(tmp_path, content):
    (tmp_path / "config.json").write_bytes(content)
    with pytest.raises(InputError):
        RunDir(tmp_path).read_record()


def test_record_that_is_not_a_regular_file_is_refused_at_once(tmp_path):
    os.mkfifo(tmp_path / "config.json")
    with pytest.raises(InputError, match="not a regular file"):
        RunDir(tmp_path).read_record()


def test_timing_is_kept_out_of_the_record(tmp_path):
    run = RunDir(tmp_path).prepare()
    run.write_record(training_record())
    before = (run / RunDir.CONFIG).read_bytes()
    run.write_timing(train_seconds=1.23456)
    assert json.loads((run / RunDir.TIMING).read_text()) == {"train_seconds": 1.235}
    assert (run / RunDir.CONFIG).read_bytes() == before


# --------------------------------------------------------------------------- status


def test_status_of_a_training(tmp_path):
    run = RunDir(tmp_path / "run")
    assert run.status() == "missing"
    run.prepare()
    run.write_record(training_record())
    assert run.status() == "running"
    run = finished_training(tmp_path / "done")
    assert run.status() == "complete"
    assert run.status(training_record()) == "complete"
    assert run.status(training_record(steps=6000)) == "stale"
    assert run.differences(training_record(steps=6000, seed=1)) == ["seed", "steps"]
    (run / RunDir.MODEL).unlink()
    assert run.status() == "stale"  # marked complete, weights gone


def test_status_of_an_evaluation(tmp_path):
    run = RunDir(tmp_path).prepare()
    run.write_record(evaluation_record())
    assert run.status() == "stale"  # files missing
    for name in RunDir.EVALUATION_FILES[1:]:
        (run / name).write_text("x")
    assert run.status(evaluation_record()) == "complete"
    assert run.status(evaluation_record(episodes=5)) == "stale"
    assert run.status(training_record()) == "stale"  # another kind of run


def test_resume_check(tmp_path):
    with pytest.raises(InputError, match="not an apsim training run"):
        RunDir(tmp_path / "nothing").check_resumable(training_record())
    run = RunDir(tmp_path / "run").prepare()
    run.write_record(training_record())
    assert run.check_resumable(training_record()) == training_record()
    with pytest.raises(InputError, match="'steps' differs"):
        run.check_resumable(training_record(steps=6000))
    with pytest.raises(InputError, match="already complete"):
        finished_training(tmp_path / "done").check_resumable(training_record())


# --------------------------------------------------------------------------- curve and checkpoint


def test_curve_round_trip_and_bad_curves(tmp_path):
    run = RunDir(tmp_path).prepare()
    run.write_curve([[0, 72, 1.5, 72], [1, 100, -3.0, 28]])
    assert (run / RunDir.CURVE).read_text().splitlines()[0] == "episode,step,return,length"
    assert run.read_curve() == {"episode": [0, 1], "step": [72, 100], "return": [1.5, -3.0], "length": [72, 28]}
    (run / RunDir.CURVE).write_text("episode,step,return,length\n0,72,abc,72\n")
    with pytest.raises(InputError, match="not numeric"):
        run.read_curve()


def test_checkpoint_holds_the_curve_once(tmp_path):
    run = RunDir(tmp_path).prepare()
    assert run.load_checkpoint() is None
    run.save_checkpoint({"weights": [1, 2]}, [[0, 72, 1.5, 72]], sequence=1)
    state, curve, sequence = run.load_checkpoint()
    assert state == {"weights": [1, 2]} and curve == [[0, 72, 1.5, 72]] and sequence == 1
    run.remove_checkpoint()
    assert run.load_checkpoint() is None
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_group_resumes_from_its_last_complete_checkpoint(tmp_path):
    """Members write checkpoint 2, then the marker; a member interrupted before the marker
    falls back to checkpoint 1, which every member holds."""
    members = [RunDir(tmp_path / f"seed{k}").prepare() for k in range(3)]
    for k, run in enumerate(members):
        run.save_checkpoint({"k": k, "at": 1}, [], sequence=1)
    for run in members:
        run.mark_group_checkpoint(1, [0, 1, 2])
    members[0].save_checkpoint({"k": 0, "at": 2}, [], sequence=2)  # interrupted here
    assert [run.load_checkpoint()[0]["at"] for run in members] == [1, 1, 1]
    for run in members[1:]:
        run.save_checkpoint({"at": 2}, [], sequence=2)
    for run in members:
        run.mark_group_checkpoint(2, [0, 1, 2])
    assert [run.load_checkpoint()[2] for run in members] == [2, 2, 2]


def test_a_group_marker_naming_a_lost_checkpoint_is_an_input_error(tmp_path):
    run = RunDir(tmp_path).prepare()
    run.save_checkpoint({}, [], sequence=3)
    run.mark_group_checkpoint(5, [0])
    with pytest.raises(InputError, match="no checkpoint matches"):
        run.load_checkpoint()


def test_a_forged_checkpoint_is_an_input_error(tmp_path):
    import torch

    run = RunDir(tmp_path).prepare()
    torch.save({"format": 1, "policy": {"loop": None}, "curve": "nonsense"}, run / RunDir.CHECKPOINT)
    with pytest.raises(InputError, match="not an apsim training checkpoint"):
        run.load_checkpoint()
