"""The figure process of ``apsim evaluate``: a forked child draws the same PNG bytes as the
calling process would, reports a failure to the caller, and leaves nothing behind when it
is closed without drawing."""

from __future__ import annotations

import os

import numpy as np
import pytest

from apsim.artifacts import plots
from apsim.artifacts.figure_process import ENV_SWITCH, FigureProcess

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the figure process needs os.fork")

MINUTES = np.arange(240)
BG = 120 + 40 * np.sin(MINUTES / 40.0)[None, :] + np.arange(3)[:, None]


def test_the_child_draws_the_bytes_the_caller_would(tmp_path):
    figures = FigureProcess()
    assert figures._pid is not None and figures._pid != os.getpid()
    figures.submit("plot_mean_bg", tmp_path / "child.png", MINUTES, BG, title="mean")
    figures.submit("plot_test_episode", tmp_path / "episode.png", MINUTES, BG[0], np.full(240, 13.3),
                   np.where(MINUTES == 60, 40.0, 0.0), title="episode")
    figures.send()
    figures.finish()
    plots.plot_mean_bg(tmp_path / "here.png", MINUTES, BG, title="mean")
    assert (tmp_path / "child.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    assert (tmp_path / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("failing", [0, 1], ids=["drawn-by-the-child", "drawn-by-its-helper"])
def test_a_failing_figure_is_reported_once_and_the_others_are_drawn(tmp_path, failing):
    figures = FigureProcess()
    calls = [("plot_mean_bg", tmp_path / "good.png", MINUTES, BG), ("plot_mean_bg", tmp_path / "bad.png", MINUTES[:10], BG)]
    if failing == 0:
        calls.reverse()
    for name, *args in calls:
        figures.submit(name, *args, title="mean")
    with pytest.raises(RuntimeError) as info:
        figures.finish()
    assert str(info.value) == "drawing the figures failed: ValueError: minutes has length 10, expected 240 (one per minute)"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.png"]


def test_closing_without_drawing_ends_the_child(tmp_path):
    with FigureProcess() as figures:
        pid = figures._pid
        figures.submit("plot_mean_bg", tmp_path / "never.png", MINUTES, BG, title="never")
    assert figures._pid is None
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already reaped
    assert list(tmp_path.iterdir()) == []


def test_switched_off_it_draws_in_this_process(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_SWITCH, "0")
    figures = FigureProcess()
    assert figures._pid is None
    figures.submit("plot_mean_bg", tmp_path / "inline.png", MINUTES, BG, title="mean")
    assert not (tmp_path / "inline.png").exists()  # drawn at finish
    figures.finish()
    assert (tmp_path / "inline.png").is_file()
