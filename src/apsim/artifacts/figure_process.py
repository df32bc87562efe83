"""Figures drawn by a helper process while the caller simulates and writes its CSVs.

Importing matplotlib takes longer than 100 evaluation episodes take to simulate, and both
run on one core unless something runs them side by side (a thread does not help: both hold
the GIL). :class:`FigureProcess` forks a child as soon as it is created; the child imports
:mod:`apsim.artifacts.plots` at once, then waits for the figures to draw. The parent queues
``plot_*`` calls with :meth:`FigureProcess.submit`, hands them over with
:meth:`FigureProcess.send` (the child draws while the parent goes on) and waits for them with
:meth:`FigureProcess.finish`, which raises if any of them failed. Each PNG is written
atomically by the plot function itself, so a child that dies leaves no partial file.

The figures are exactly those the plot functions draw in the calling process (same
matplotlib, same arguments, so the same bytes). Where ``os.fork`` does not exist, or with
``APSIM_FIGURE_PROCESS=0`` in the environment, the calls run in the calling process at
:meth:`finish`. Fork before the caller starts threads of its own (e.g. before importing
torch): the child only runs matplotlib.
"""

from __future__ import annotations

import os
import pickle
import threading
import traceback
from typing import Any

ENV_SWITCH = "APSIM_FIGURE_PROCESS"
"""Set to ``0`` to draw figures in the calling process."""


class FigureProcess:
    """A forked child that draws ``apsim.artifacts.plots`` figures (see the module doc)."""

    def __init__(self, *, fork: bool = True) -> None:
        self._calls: list[tuple[str, tuple, dict]] = []
        self._pid: int | None = None
        self._sender: threading.Thread | None = None
        if not fork or not hasattr(os, "fork") or os.environ.get(ENV_SWITCH, "1") == "0":
            return
        calls_read, calls_write = os.pipe()
        result_read, result_write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            os.close(calls_write)
            os.close(result_read)
            _child(calls_read, result_write)
        os.close(calls_read)
        os.close(result_write)
        self._pid, self._calls_fd, self._result_fd = pid, calls_write, result_read

    @classmethod
    def inline(cls) -> FigureProcess:
        """One that draws in the calling process, at :meth:`finish`."""
        return cls(fork=False)

    def submit(self, name: str, *args: Any, **kwargs: Any) -> None:
        """Queue ``apsim.artifacts.plots.<name>(*args, **kwargs)``."""
        if self._sender is not None:
            raise RuntimeError("figures were already sent")
        self._calls.append((name, args, kwargs))

    def send(self) -> None:
        """Hand the queued figures to the child, which draws them while this process goes
        on (a thread writes them, so a child still importing matplotlib holds nothing up)."""
        if self._pid is not None and self._sender is None:
            self._sender = threading.Thread(target=_send, args=(self._calls_fd, self._calls), daemon=True)
            self._sender.start()

    def finish(self) -> None:
        """Draw every queued figure and wait for them; RuntimeError if one failed."""
        if self._pid is None:
            from apsim.artifacts import plots

            calls, self._calls = self._calls, []
            for name, args, kwargs in calls:
                getattr(plots, name)(*args, **kwargs)
            return
        self.send()
        pid, self._pid = self._pid, None
        with os.fdopen(self._result_fd, "rb") as result:
            failure = result.read().decode("utf-8", "replace")
        self._sender.join()  # type: ignore[union-attr]
        _, status = os.waitpid(pid, 0)
        if failure or os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"drawing the figures failed: {failure.strip() or f'exit status {status}'}")

    def close(self) -> None:
        """End the child without drawing (e.g. after an error in the caller)."""
        if self._pid is not None:
            pid, self._pid = self._pid, None
            if self._sender is None:
                os.close(self._calls_fd)  # the child reads no calls and exits
            os.close(self._result_fd)
            os.waitpid(pid, 0)

    def __enter__(self) -> FigureProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_early: FigureProcess | None = None


def start_early() -> None:
    """Fork the figure process now, for :func:`take`: at the start of a command that draws,
    before its own imports, so that matplotlib's import overlaps them as well."""
    global _early
    if _early is None:
        _early = FigureProcess()


def take() -> FigureProcess:
    """The process :func:`start_early` forked (once), else a new one."""
    global _early
    process, _early = _early, None
    return process if process is not None else FigureProcess()


def discard_early() -> None:
    """End a process :func:`start_early` forked that no command took (e.g. bad options)."""
    global _early
    if _early is not None:
        _early.close()
        _early = None


def _send(fd: int, calls: list) -> None:
    with os.fdopen(fd, "wb") as pipe:
        try:
            pickle.dump(calls, pipe, protocol=pickle.HIGHEST_PROTOCOL)
        except BrokenPipeError:  # the child died; finish() reports it
            pass


def _child(calls_fd: int, result_fd: int) -> None:
    """Import the plots, draw what the parent sends, report failures, exit.

    Each figure after the first is drawn by a process of its own, forked once matplotlib is
    imported, so that the figures are drawn side by side (the parent is only waiting).
    Failures go to ``result_fd`` (short writes to a pipe are atomic); the parent reads it to
    its end, which comes when this process and every one it forked have exited."""
    code = 0
    try:
        from apsim.artifacts import plots

        with os.fdopen(calls_fd, "rb") as pipe:
            data = pipe.read()
        calls = pickle.loads(data) if data else []
        helpers = []
        for call in calls[1:]:
            pid = os.fork()
            if pid == 0:  # a helper: draws one figure, never returns
                drawn = False
                try:
                    drawn = _draw(plots, call, result_fd)
                finally:
                    os._exit(0 if drawn else 1)
            helpers.append(pid)
        if calls and not _draw(plots, calls[0], result_fd):
            code = 1
        for pid in helpers:
            _, status = os.waitpid(pid, 0)
            if os.waitstatus_to_exitcode(status) != 0:
                code = 1
    except BaseException as err:  # noqa: BLE001 - every failure goes to the parent
        code = 1
        _report(result_fd, err)
    finally:
        os._exit(code)


def _draw(plots: Any, call: tuple[str, tuple, dict], result_fd: int) -> bool:
    """Run one call; False (and the failure reported) if it raised."""
    name, args, kwargs = call
    try:
        getattr(plots, name)(*args, **kwargs)
    except Exception as err:  # noqa: BLE001
        _report(result_fd, err)
        return False
    return True


def _report(result_fd: int, err: BaseException) -> None:
    message = "".join(traceback.format_exception_only(type(err), err)).strip() + "\n"
    os.write(result_fd, message.encode("utf-8", "replace")[:4000])  # one atomic write
