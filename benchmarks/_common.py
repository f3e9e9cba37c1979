"""What every benchmark script shares: the CPU it ran on and interleaved timing.

The scripts run as ``python benchmarks/X.py``, so this folder is on ``sys.path``
and they import it as ``_common``.
"""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo), recorded beside every measurement."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def interleaved(contenders: dict[str, Callable[[], Any]], repeat: int) -> tuple[dict, dict, dict]:
    """Median wall and CPU seconds per contender over `repeat` interleaved rounds, and each one's last result.

    Interleaving spreads a load change on the shared machine over every contender alike.
    """
    wall: dict[str, list[float]] = {name: [] for name in contenders}
    cpu: dict[str, list[float]] = {name: [] for name in contenders}
    results = {}
    for _ in range(repeat):
        for name, fn in contenders.items():
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            results[name] = fn()
            cpu[name].append(time.process_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
    return ({n: statistics.median(v) for n, v in wall.items()}, {n: statistics.median(v) for n, v in cpu.items()},
            results)
