"""Run several scenarios in parallel worker processes (the reproduce job's engine).

Workers receive plain scenario dicts (never Pinocchio models, docs/model.md) and rebuild everything.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ddrobot.results import write_result

__all__ = ["Job", "run_job", "run_jobs"]


@dataclass(frozen=True)
class Job:
    """One simulation: a name, a resolved scenario, and where to write its result folder (or not)."""

    name: str
    scenario: dict[str, Any]
    out: Path | None = None


def run_job(job: Job) -> dict[str, Any]:
    """Simulate one job in this process; returns its metrics."""
    from ddrobot.simulation import simulate

    result = simulate(job.scenario)
    if job.out is not None:
        write_result(job.out, result.metrics, result.timeseries, job.scenario)
    return result.metrics


def run_jobs(
    jobs: Iterable[Job], workers: int | None = None, progress: bool = True, desc: str = "runs"
) -> dict[str, dict[str, Any]]:
    """Run jobs on ``workers`` processes (default: all cores); metrics by job name."""
    from ddrobot.simulation import compile_kernels

    jobs = list(jobs)
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    compile_kernels()  # fill numba's cache once here, not in every worker
    out: dict[str, dict[str, Any]] = {}
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress, leave=False)
    # longest first (raw feedback vibrates and makes the integrator work hardest)
    jobs.sort(key=lambda j: j.scenario["controller"]["feedback"] != "raw")
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_job, job): job.name for job in jobs}
        for fut in as_completed(futures):
            out[futures[fut]] = fut.result()
            bar.update(1)
    bar.close()
    return out
