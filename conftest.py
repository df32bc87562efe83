"""Session-wide test rules, for tests/ and every example plugin's tests.

Tests of an optional extra (``ray``, ``sb3``) skip with ``pytest.importorskip`` when the
extra is not installed, so the README's test command passes on a core install. CI installs
every extra and sets ``APSIM_REQUIRE_EXTRAS=1``: then any such skip fails the run, so a
broken extra cannot hide behind a skip.
"""

from __future__ import annotations

import os

import pytest

REQUIRE_EXTRAS_ENV = "APSIM_REQUIRE_EXTRAS"
_MISSING_IMPORT = "could not import"  # the start of pytest.importorskip's skip reason

_missing: list[str] = []


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def _note(report) -> None:
    if report.skipped and os.environ.get(REQUIRE_EXTRAS_ENV, "") not in ("", "0"):
        reason = _skip_reason(report)
        if _MISSING_IMPORT in reason:
            _missing.append(f"{report.nodeid}: {reason.removeprefix('Skipped: ')}")


def pytest_collectreport(report) -> None:
    _note(report)


def pytest_runtest_logreport(report) -> None:
    _note(report)


def pytest_sessionfinish(session, exitstatus) -> None:
    if _missing:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter) -> None:
    if _missing:
        terminalreporter.section(f"{REQUIRE_EXTRAS_ENV} is set, but an extra is missing")
        for line in _missing:
            terminalreporter.write_line(line)
