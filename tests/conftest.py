"""Fixtures for every test under tests/."""

from __future__ import annotations

import pytest

from apsim.plugins import AUTOLOAD_ENV


@pytest.fixture(autouse=True)
def isolated(monkeypatch, tmp_path):
    """Built-in plugins only, no debug tracebacks, and a scratch working directory."""
    monkeypatch.setenv(AUTOLOAD_ENV, "1")
    monkeypatch.delenv("APSIM_DEBUG", raising=False)
    monkeypatch.chdir(tmp_path)
