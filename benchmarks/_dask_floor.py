"""The floor of one task per input on a Dask cluster: quatanim's own submission, with jobs that do nothing.

    python benchmarks/_dask_floor.py ADDRESS noop|spin SECONDS INPUT... --output-dir DIR

runs :func:`quatanim.batch.run_dask` (the code path of ``quatanim resample --scheduler``: one task per input,
one graph, outcomes gathered in batches) with a job that returns at once (``noop``) or burns SECONDS of CPU
in its thread (``spin``, standing for the measured work of one input), and writes nothing. What remains is
what Dask and quatanim's client cost per task, which no job can avoid. ``benchmarks/batch.py`` runs it as a
command, like ``quatanim``, so that its client is timed in the same way.

The jobs are imported from this module by name (not pickled by value as ``__main__``'s would be), so that
their tasks are as small as quatanim's. The cluster's workers find it on ``sys.path``: they are spawned
from ``benchmarks/batch.py``, whose folder this is.
"""

from __future__ import annotations

import os
import sys
import time


def noop(source: str, target: str, settings: object) -> None:
    """The job that does nothing: a task's cost is then all Dask's and the client's."""


def spin(source: str, target: str, settings: object) -> None:
    """Burn ``settings.seconds`` of this thread's CPU, as the work on one input would (not a sleep: the
    work competes with the cluster's processes for the cores)."""
    until = time.thread_time() + settings.seconds  # type: ignore[attr-defined]
    while time.thread_time() < until:
        pass


class SpinSettings:
    """A job's settings, holding what ``spin`` needs, pickled like quatanim's own settings."""

    def __init__(self, seconds: float):
        self.seconds = seconds


def main() -> None:
    address, name, seconds, *rest = sys.argv[1:]
    inputs, output_dir = rest[: rest.index("--output-dir")], rest[rest.index("--output-dir") + 1]
    from quatanim import batch

    import _dask_floor  # by its module name, not __main__

    job = {"noop": _dask_floor.noop, "spin": _dask_floor.spin}[name]
    tasks = [batch.Task(path, os.path.join(output_dir, os.path.basename(path))) for path in inputs]
    outcomes = batch.run_dask(job, tasks, _dask_floor.SpinSettings(float(seconds)), address)
    failed = [o for o in outcomes if o.failed]
    if failed:
        raise SystemExit(f"{len(failed)} floor tasks failed: {failed[0].message}")


if __name__ == "__main__":
    main()
