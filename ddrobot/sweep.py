"""Parameter sweeps on Dask: ``ddrobot sweep SPEC --out DIR`` and a notebook API (docs/results.md).

Sweep spec (TOML)
-----------------
::

    description = "what the sweep asks"       # optional, the summary's title
    base = "paper_radial_move.toml"           # scenario file relative to the spec file, or an inline
                                              # [base] table of scenario data; default: the paper's
    repeats = 1                               # optional: n runs per point, sensor.seed = seed0 + i
                                              # (seed0 = the base's sensor.seed)
    [set]                                     # optional: fixed overrides applied to every case
    "trajectory.settle_s" = 0.3
    [grid]                                    # optional: cartesian product, one axis per key
    "controller.feedback" = ["conventional", "model-correction"]
    [zip]                                     # optional: parallel lists of equal length, one axis
    "plant.payload.mass" = [0.0, 0.5, 1.0]    # that varies every key together (combined with
    "plant.payload.inertia" = [0.0, 2.5e-3, 5e-3]   # [grid] by product)
    [summary]                                 # optional: what summary.html shows
    metrics = ["tracking_error_rms.m1"]       # table columns; the first one picks the best case
    variants = ["controller.feedback"]        # axes drawn as separate lines/panels (default: the
                                              # non-numeric axes); the rest are the plot's parameters

Keys are scenario keys (experiments/paper_radial_move.toml). Every case is resolved and checked
before anything runs.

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

import copy
import itertools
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
from ddrobot.sweep_report import DEFAULT_METRICS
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
SPEC_KEYS = ("description", "base", "repeats", "set", "grid", "zip", "summary")
SUMMARY_KEYS = ("metrics", "variants")
FINISHED = ("ok", "diverged")  # statuses a rerun skips; "failed" cases are retried
MODAL_METRICS = ("natural_frequencies_hz",)  # lists of modes, not of motors
ROW_KEYS = ("case_id", "status", "message", "wall_time_s")
SEED_KEY = "sensor.seed"
CLOSE_TIMEOUT_S = 10  # s: how long shutting the embedded cluster down may take


@dataclass(frozen=True)
class Axis:
    """One sweep dimension: a [grid] key, or the keys of [zip] varied together.

    ``points[i]`` holds one value per key of ``keys``.
    """

    keys: tuple[str, ...]
    points: tuple[tuple[Any, ...], ...]

    @property
    def name(self) -> str:
        """The first key: the axis's column in plots."""
        return self.keys[0]

    @property
    def numeric(self) -> bool:
        """True when the axis's values (of its first key) are numbers: a plot parameter."""
        return all(isinstance(p[0], int | float) and not isinstance(p[0], bool) for p in self.points)


@dataclass(frozen=True)
class Case:
    """One run of a sweep: its id, its swept values (column → value) and its resolved scenario."""

    case_id: str
    params: dict[str, Any]
    scenario: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec (see the module docstring for the TOML format)."""

    base: dict[str, Any]
    fixed: dict[str, Any]
    axes: tuple[Axis, ...]
    repeats: int = 1
    metrics: tuple[str, ...] = DEFAULT_METRICS
    variants: tuple[str, ...] = ()
    description: str = ""

    @property
    def columns(self) -> list[str]:
        """The swept scenario keys, in spec order (``sensor.seed`` too when repeats > 1)."""
        keys = [k for axis in self.axes for k in axis.keys]
        return keys + [SEED_KEY] if self.repeats > 1 else keys

    @property
    def parameter_axes(self) -> tuple[Axis, ...]:
        """The axes plotted along x/y (the others are variants)."""
        return tuple(a for a in self.axes if a.name not in self.variants)

    def cases(self) -> list[Case]:
        """Every case (grid × zip × repeats), resolved and checked; InputError on a bad value."""
        seed0 = sc.get(sc.resolve(self.base, self.fixed), SEED_KEY)
        cases: list[Case] = []
        seen: dict[str, int] = {}
        for combo in itertools.product(*(axis.points for axis in self.axes)):
            overrides = dict(self.fixed)
            for axis, point in zip(self.axes, combo, strict=True):
                overrides.update(zip(axis.keys, point, strict=True))
            for i in range(self.repeats):
                if self.repeats > 1:
                    overrides[SEED_KEY] = seed0 + i
                scenario = sc.resolve(self.base, overrides)
                case_id = sc.scenario_hash(scenario)
                if case_id in seen:
                    raise InputError(
                        f"sweep: cases {seen[case_id] + 1} and {len(cases) + 1} are the same scenario "
                        "(a value repeated in [grid] or [zip]?)"
                    )
                seen[case_id] = len(cases)
                params = {k: _cell(sc.get(scenario, k)) for k in self.columns}
                cases.append(Case(case_id, params, scenario))
        return cases

    def to_toml(self) -> str:
        """The spec with its base inlined: a valid spec that gives the same case ids."""
        import tomli_w

        data: dict[str, Any] = {"description": self.description, "repeats": self.repeats, "base": self.base}
        if self.fixed:
            data["set"] = self.fixed
        grid = {a.name: [p[0] for p in a.points] for a in self.axes if len(a.keys) == 1}
        zipped = [a for a in self.axes if len(a.keys) > 1]
        if grid:
            data["grid"] = grid
        if zipped:
            data["zip"] = {k: [p[i] for p in zipped[0].points] for i, k in enumerate(zipped[0].keys)}
        data["summary"] = {"metrics": list(self.metrics), "variants": list(self.variants)}
        return tomli_w.dumps(data)


def _cell(value: Any) -> Any:
    """A table cell: scalars as they are, per-motor lists as JSON text."""
    return json.dumps(value) if isinstance(value, list | dict) else value


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise InputError(f"sweep spec {name}: {table!r} is not allowed; it must be a table")
    return table


def _values(field: str, values: Any) -> list[Any]:
    if not isinstance(values, list) or not values:
        raise InputError(f"sweep spec {field}: {values!r} is not allowed; it must be a non-empty list")
    return values


def base_scenario(base: Any, base_dir: Path, field: str = "sweep spec base") -> dict[str, Any]:
    """A spec's base scenario: None (the paper's), a scenario file name (relative to ``base_dir``) or
    a table; InputError naming ``field`` otherwise."""
    if base is None:
        return sc.load()
    if isinstance(base, str):
        return sc.load(base_dir / base)
    if isinstance(base, dict):
        return sc.resolve(base, base_dir=base_dir)
    raise InputError(f"{field}: {base!r} is not allowed; a scenario file name or a table")


def parse_spec(data: dict[str, Any], base_dir: str | os.PathLike[str] = ".") -> SweepSpec:
    """A sweep spec from its data (the parsed TOML); a relative ``base`` is read from ``base_dir``."""
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise InputError(f"sweep spec {unknown[0]}: unknown key; allowed: {', '.join(SPEC_KEYS)}")
    fixed, grid, zipped = _table(data, "set"), _table(data, "grid"), _table(data, "zip")
    axes = [Axis((k,), tuple((v,) for v in _values(f"grid.{k}", vs))) for k, vs in grid.items()]
    if zipped:
        lists = {k: _values(f"zip.{k}", vs) for k, vs in zipped.items()}
        lengths = {k: len(vs) for k, vs in lists.items()}
        if len(set(lengths.values())) > 1:
            raise InputError(f"sweep spec zip: the lists must have equal lengths, got {lengths}")
        axes.append(Axis(tuple(lists), tuple(zip(*lists.values(), strict=True))))
    for section, keys in (("grid", grid), ("zip", zipped)):
        for key in keys:
            if key in fixed or (section == "zip" and key in grid):
                raise InputError(f"sweep spec {section}.{key}: the key is also in [set] or [grid]; use one")
    repeats = data.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise InputError(f"sweep spec repeats: {repeats!r} is not allowed; a whole number ≥ 1")
    if repeats > 1 and any(SEED_KEY in a.keys for a in axes):
        raise InputError(f"sweep spec repeats: {SEED_KEY} is swept; repeats must be 1")
    summary = _table(data, "summary")
    bad = sorted(set(summary) - set(SUMMARY_KEYS))
    if bad:
        raise InputError(f"sweep spec summary.{bad[0]}: unknown key; allowed: {', '.join(SUMMARY_KEYS)}")
    metrics = summary.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        raise InputError(f"sweep spec summary.metrics: {metrics!r} is not allowed; a list of metric names")
    names = [a.name for a in axes]
    variants = summary.get("variants", [a.name for a in axes if not a.numeric])
    if not isinstance(variants, list) or any(v not in names for v in variants):
        raise InputError(
            f"sweep spec summary.variants: {variants!r} is not allowed; a list of swept keys "
            f"({', '.join(names) or 'none swept'}; of [zip], its first key)"
        )
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InputError(f"sweep spec description: {description!r} is not allowed; it must be a string")
    return SweepSpec(
        base=base_scenario(data.get("base"), Path(base_dir)),
        fixed=dict(fixed),
        axes=tuple(axes),
        repeats=repeats,
        metrics=tuple(metrics),
        variants=tuple(variants),
        description=description,
    )


def load_spec(spec: str | os.PathLike[str] | dict[str, Any] | SweepSpec) -> SweepSpec:
    """A sweep spec from a TOML file, a dict (paths relative to the working directory) or itself."""
    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, dict):
        return parse_spec(copy.deepcopy(spec))
    path = Path(spec)
    return parse_spec(sc.read_toml(path, "sweep spec"), path.parent)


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
