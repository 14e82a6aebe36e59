"""Parameter sweeps on Dask: ``ddrobot sweep SPEC --out DIR`` and a notebook API (docs/results.md).

The spec (TOML) is :mod:`ddrobot.sweep_spec`'s.

Output folder
-------------
``DIR/spec.toml``: the resolved spec (its base inlined; a valid spec giving the same case ids).
``DIR/results/<case id>.parquet``: one row per finished case, written atomically as cases finish:
``case_id`` (hash of the resolved scenario), one column per swept key, ``status`` (ok, diverged,
failed), ``message``, ``wall_time_s`` (s), then every metric flattened (docs/results.md). An interrupt
loses at most the cases in flight. A rerun skips the cases that finished ``ok`` or ``diverged`` and
runs the rest (failed cases are retried); ``force=True`` reruns every case (after a code change: a
case id hashes the scenario, not the code). ``DIR/summary.html``: plots and the best cases.

Workers receive plain data only: the resolved scenario and the URDF text, and rebuild the models
(a pickled mimic Pinocchio model crashes, docs/model.md). Dask is imported only when a sweep runs.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ddrobot import scenario as sc
from ddrobot.atomic import atomic_write, atomic_write_text, check_folder, writing
from ddrobot.errors import ClusterLost, InputError
from ddrobot.sweep_spec import DEFAULT_METRICS, Axis, Case, SweepSpec, base_scenario, load_spec, parse_spec
from ddrobot.urdf_io import read_urdf_text

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa
    from distributed import Client

__all__ = [
    "DEFAULT_METRICS",
    "Axis",
    "Case",
    "SweepRun",
    "SweepSpec",
    "base_scenario",
    "batches",
    "check_workers",
    "dask_client",
    "execute",
    "flatten_metrics",
    "load_results",
    "load_spec",
    "parse_spec",
    "run_batch",
    "run_case",
    "run_sweep",
    "start_worker_server",
]

SPEC, RESULTS, SUMMARY = "spec.toml", "results", "summary.html"
FINISHED = ("ok", "diverged")  # statuses a rerun skips; "failed" cases are retried
MODAL_METRICS = ("natural_frequencies_hz",)  # lists of modes, not of motors
ROW_KEYS = ("case_id", "status", "message", "wall_time_s")
CLOSE_TIMEOUT_S = 10  # s: how long shutting the embedded cluster down may take


# ----------------------------------------------------------------------------------- one case (worker)
def flatten_metrics(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Metrics as table columns (docs/results.md): nested keys joined by dots, per-motor lists as .m1, .m2.

    Lists of modes (``natural_frequencies_hz``) become .mode1, .mode2; null becomes NaN.
    """
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, f"{name}."))
        elif isinstance(value, list | tuple):
            label = "mode" if name.startswith(MODAL_METRICS) else "m"
            out.update({f"{name}.{label}{i}": _number(v) for i, v in enumerate(value, 1)})
        else:
            out[name] = _number(value)
    return out


def _number(value: Any) -> Any:
    return math.nan if value is None else value


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_case(scenario: dict[str, Any], urdf_xml: str) -> dict[str, Any]:
    """Simulate one case (on a worker): status, message, wall time (s) and flattened metrics.

    A case that raises is reported as ``failed`` with the error; one that diverges as ``diverged``.
    """
    from ddrobot.simulation import simulate

    t0 = time.perf_counter()
    try:
        metrics = simulate(scenario, urdf_xml=urdf_xml, keep_timeseries=False).metrics
    except Exception as exc:  # a broken case is a result of the sweep, not the end of it
        return {"status": "failed", "message": _error_text(exc), "wall_time_s": time.perf_counter() - t0}
    diverged = bool(metrics["diverged"])
    flat = flatten_metrics({k: v for k, v in metrics.items() if k != "wall_time_s"})
    return {
        "status": "diverged" if diverged else "ok",
        "message": f"diverged at {metrics['diverged_at_s']:.4g} s" if diverged else "",
        "wall_time_s": time.perf_counter() - t0,
        "metrics": flat,
    }


def run_batch(scenarios: list[dict[str, Any]], urdf_xml: str) -> list[dict[str, Any]]:
    """:func:`run_case` for several cases in one task (on a worker).

    The cases of a batch share one arm (see :func:`arm_key`), so the worker builds its Pinocchio
    models once (``RobotModel.from_spec`` keeps them) and the batch pays one task's overhead.
    Each case runs exactly as it runs alone: the rows are those of single runs.
    """
    return [run_case(scenario, urdf_xml) for scenario in scenarios]


def arm_key(scenario: dict[str, Any]) -> str:
    """What fixes a case's rigid-body models (URDF, rotors, payload, mass scales): the batch key."""
    keys = ("robot.urdf", "robot.rotor_inertia", "plant.payload", "plant.mass_scale", "controller.model")
    return json.dumps([sc.get(scenario, k) for k in keys], sort_keys=True)


def batches(cases: list[Case], workers: int) -> list[list[Case]]:
    """Cases grouped by arm and cut into batches: about four per worker, at most 16 cases each."""
    size = max(1, min(16, math.ceil(len(cases) / (4 * max(workers, 1)))))
    groups: dict[str, list[Case]] = {}
    for case in cases:
        groups.setdefault(arm_key(case.scenario), []).append(case)
    return [group[i : i + size] for group in groups.values() for i in range(0, len(group), size)]


# ----------------------------------------------------------------------------------------- results
def _row_files(results: Path) -> dict[str, Path]:
    return {p.stem: p for p in results.glob("*.parquet")} if results.is_dir() else {}


def _finished(files: dict[str, Path]) -> set[str]:
    """The case ids whose row says ok or diverged (a rerun skips them)."""
    import pyarrow.parquet as pq

    status = {c: pq.read_table(p, columns=["status"])["status"][0].as_py() for c, p in files.items()}
    return {c for c, s in status.items() if s in FINISHED}


def _write_row(results: Path, case: Case, outcome: dict[str, Any]) -> pa.Table:
    """Write a case's row file (atomically); returns the row as written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    row = {"case_id": case.case_id, **case.params, **{k: outcome[k] for k in ROW_KEYS[1:]}}
    table = pa.Table.from_pylist([{**row, **outcome.get("metrics", {})}])  # 3x faster than pandas
    atomic_write(results / f"{case.case_id}.parquet", lambda p: pq.write_table(table, p))
    return table


def load_results(out: str | os.PathLike[str]) -> pd.DataFrame:
    """The table of a sweep folder: one row per finished case of ``DIR/spec.toml``, in case order.

    Rows left by cases an earlier version of the spec had are not included.
    """
    folder = Path(out)
    if not (folder / SPEC).is_file():
        raise InputError(f"sweep: {str(folder)!r} is not a sweep folder (no {SPEC})")
    spec = load_spec(folder / SPEC)
    return _rows(folder / RESULTS, spec.cases(), spec.columns)


def _rows(
    results: Path, cases: list[Case], columns: list[str], written: dict[str, pa.Table] | None = None
) -> pd.DataFrame:
    """The rows of ``cases`` found in ``results``, in case order: pandas' concatenation of them,
    each read by pyarrow (a tenth of ``pandas.read_parquet``'s cost for a one-row file), or taken
    from ``written`` (case id -> the row this process just wrote, the same table)."""
    import pandas as pd
    import pyarrow.parquet as pq

    written = written or {}
    files = _row_files(results)
    frames = [(written[c.case_id] if c.case_id in written else pq.read_table(files[c.case_id])).to_pandas()
              for c in cases if c.case_id in written or c.case_id in files]  # fmt: skip
    if not frames:
        return pd.DataFrame(columns=[ROW_KEYS[0], *columns, *ROW_KEYS[1:]])
    return pd.concat(frames, ignore_index=True)


# ------------------------------------------------------------------------------------------ running
@dataclass(frozen=True)
class SweepRun:
    """A finished sweep: its table, how many cases ran now and were skipped, and the run time (s)."""

    table: pd.DataFrame
    ran: int
    skipped: int
    elapsed_s: float
    out: Path

    def report(self) -> str:
        """The lines the CLI prints at the end."""
        counts = self.table["status"].value_counts()
        status = ", ".join(f"{counts.get(s, 0)} {s}" for s in ("ok", "diverged", "failed"))
        rate = f" in {self.elapsed_s:.1f} s ({self.ran / self.elapsed_s:.3g} cases/s)" if self.ran else ""
        return (
            f"{len(self.table)} cases: {self.ran} ran{rate}, {self.skipped} skipped as already done\n"
            f"status of all cases: {status}\n"
            f"results  {self.out / RESULTS}\nsummary  {self.out / SUMMARY}"
        )


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Client]:
    """A Dask client: of a running scheduler, or of an embedded LocalCluster of worker processes."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler: cannot connect to {scheduler!r} ({exc})") from None
        with client:
            client.run(_warm_worker)
            yield client
        return
    import dask

    n = workers or os.cpu_count() or 1
    method = start_worker_server()
    with dask.config.set({"distributed.worker.multiprocessing-method": method}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    try:
        client.run(_warm_worker)  # imports and kernels loaded on every worker before the first case
        yield client
    finally:  # bounded: after Ctrl-C the workers (same process group) may already be gone
        for close in (client.close, cluster.close):
            try:
                close(timeout=CLOSE_TIMEOUT_S)
            except (OSError, TimeoutError, RuntimeError):
                pass  # the worker processes are daemons: they end with this process


WORKER_PRELOAD = "ddrobot.worker_preload"


def start_worker_server() -> str:
    """Start the embedded cluster's fork server now, if this platform has one, and return the
    multiprocessing start method its workers will use ("forkserver", else "spawn").

    The server (multiprocessing's forkserver, a single-threaded process) imports
    :mod:`ddrobot.worker_preload` once: the engine, Dask's worker and the compiled kernels. Each
    worker forked from it starts warm in a fraction of a second, where a spawned one imports
    everything again (about 4 s here). Called early, the server loads while this process prepares
    the run; calling it again does nothing.
    """
    import multiprocessing
    from multiprocessing import forkserver

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"
    multiprocessing.get_context("forkserver").set_forkserver_preload([WORKER_PRELOAD])
    try:
        forkserver.ensure_running()
    except OSError:  # no socket for the server (a read-only temporary directory, say): spawn then
        return "spawn"
    return "forkserver"


def _warm_worker() -> None:
    from ddrobot.simulation import compile_kernels

    compile_kernels()


def _run_cases(
    cases: list[Case], results: Path, client: Client, total: int, progress: bool, written: dict[str, pa.Table]
) -> float:
    """Run ``cases`` on the cluster in batches, writing each row as its batch arrives (and keeping
    it in ``written``, by case id); returns the wall time, s."""
    from distributed import as_completed
    from tqdm import tqdm

    urdf = {p: read_urdf_text(p)[0] for p in {c.scenario["robot"]["urdf"] for c in cases}}
    t0 = time.perf_counter()
    groups = batches(cases, len(client.scheduler_info().get("workers", {})) or 1)
    futures = client.map(
        run_batch,
        [[c.scenario for c in group] for group in groups],
        [urdf[group[0].scenario["robot"]["urdf"]] for group in groups],
        key=[f"ddrobot-batch-{group[0].case_id}-{len(group)}" for group in groups],
    )
    by_key = {f.key: group for f, group in zip(futures, groups, strict=True)}
    pending = as_completed(futures)
    del futures  # only `pending` holds the futures: each result is released once written
    counts: Counter[str] = Counter()
    bar = tqdm(total=total, initial=total - len(cases), unit="case", desc="sweep", disable=not progress)
    with bar:
        for future in pending:
            group = by_key.pop(future.key)
            if future.status == "cancelled":
                raise ClusterLost(f"sweep: the cluster dropped case {group[0].case_id} (scheduler lost?); "
                                   "rerun to resume")  # fmt: skip
            if future.status not in ("finished", "error"):
                # its result was lost with a worker before it was gathered: the scheduler computes
                # it again, so wait for it again
                by_key[future.key] = group
                pending.add(future)
                continue
            if future.status == "finished":
                outcomes = future.result()
            else:  # e.g. KilledWorker: the batch crashed its worker every time it ran
                failed = {"status": "failed", "message": _error_text(future.exception()), "wall_time_s": 0.0}
                outcomes = [failed] * len(group)
            for case, outcome in zip(group, outcomes, strict=True):
                written[case.case_id] = _write_row(results, case, outcome)
                counts[outcome["status"]] += 1
            bar.set_postfix_str(f"diverged {counts['diverged']}, failed {counts['failed']}", refresh=False)
            bar.update(len(group))
    return time.perf_counter() - t0


def execute(
    spec: str | os.PathLike[str] | dict[str, Any] | SweepSpec,
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: bool = True,
) -> SweepRun:
    """Run a sweep (resuming in ``out``), write its summary; the table and counts as a SweepRun.

    Parameters
    ----------
    spec : path, dict or SweepSpec
        The sweep spec (module docstring).
    out : path
        Output folder (``spec.toml``, ``results/``, ``summary.html``).
    workers : int, optional
        Worker processes of the embedded LocalCluster; default: the number of cores.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``) to use instead.
    force : bool
        Rerun the cases that already finished in ``out``.
    progress : bool
        Progress bar on stderr.
    """
    from ddrobot.sweep_report import write_summary

    if workers is not None and scheduler is not None:
        raise InputError("--workers: not allowed with --scheduler (the cluster has its own workers)")
    check_workers(workers)
    if scheduler is None:
        start_worker_server()  # the workers' server loads while the cases are prepared
    sweep = load_spec(spec)
    cases = sweep.cases()
    folder = Path(out)
    check_folder(folder)
    results = folder / RESULTS
    with writing(folder):
        results.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / SPEC, sweep.to_toml())
    files = _row_files(results)
    done = set() if force else _finished(files)
    todo = [c for c in cases if c.case_id not in done]
    elapsed, written = 0.0, {}
    if todo:
        (folder / SUMMARY).unlink(missing_ok=True)  # an interrupted rerun must not look complete
        if scheduler is None:
            from ddrobot.simulation import compile_kernels

            compile_kernels()  # numba's cache filled here if it is cold (the workers' server loads it too)
        with dask_client(workers, scheduler) as client:
            for case in todo:  # old rows (failed, or forced) go once the cluster is reachable
                if case.case_id in files:
                    files[case.case_id].unlink()
            elapsed = _run_cases(todo, results, client, len(cases), progress, written)
    table = _rows(results, cases, sweep.columns, written)
    with writing(folder):
        write_summary(table, sweep, folder / SUMMARY)
    return SweepRun(table, len(todo), len(cases) - len(todo), elapsed, folder)


def run_sweep(
    spec: str | os.PathLike[str] | dict[str, Any] | SweepSpec, out: str | os.PathLike[str], **options: Any
) -> pd.DataFrame:
    """Run a sweep (``options`` as for :func:`execute`) and return its table (notebooks).

    The embedded cluster spawns worker processes: a script calling this needs the usual
    ``if __name__ == "__main__":`` guard (a notebook does not).

    Examples
    --------
    Two feedback variants at two payloads (four cases; not run here, as it starts a cluster):

    >>> spec = {
    ...     "set": {"trajectory.duration_s": 0.2},
    ...     "grid": {"controller.feedback": ["model-correction", "conventional"],
    ...              "plant.payload.mass": [0.0, 0.5]},
    ... }
    >>> len(load_spec(spec).cases())
    4
    >>> table = run_sweep(spec, "out/feedback_payload", workers=2)  # doctest: +SKIP
    >>> table[["controller.feedback", "plant.payload.mass", "tracking_error_rms.m1"]]  # doctest: +SKIP
    """
    return execute(spec, out, **options).table


# ---------------------------------------------------------------------------------------------- CLI
def check_workers(workers: int | None) -> None:
    """InputError unless ``workers`` (local worker processes) is None or 1 to 4 × the cores."""
    most = 4 * (os.cpu_count() or 1)
    if workers is not None and not 1 <= workers <= most:
        raise InputError(f"--workers: {workers} is not allowed; a whole number from 1 to {most} (4 × cores)")
