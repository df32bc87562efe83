"""What the machine can give a run: cores and memory, checked before work starts.

A request that cannot fit (``--threads 100000``, ``--episodes 1000000000``, a billion-slot
replay buffer) is refused with one line that states the estimate, instead of crashing the
process or exhausting the machine's memory halfway through.
"""

from __future__ import annotations

import os

from apsim.errors import InputError


def cpu_count() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def available_memory() -> int:
    """Bytes of memory available to new allocations (MemAvailable; physical memory as fallback)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 62  # unknown: do not refuse


def check_threads(threads: int, option: str = "--threads") -> int:
    """``threads`` if the machine has that many cores, else an InputError."""
    cores = cpu_count()
    if not 1 <= threads <= cores:
        raise InputError(f"{option} {threads}: this machine has {cores} core(s); use 1 to {cores}")
    return threads


def check_memory(estimate_bytes: float, what: str) -> None:
    """An InputError if ``what`` would need more memory than is available."""
    available = available_memory()
    if estimate_bytes > available:
        raise InputError(f"{what} needs about {_human(estimate_bytes)} of memory; "
                         f"{_human(available)} is available")


def _human(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1024 or unit == "PB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} PB"
