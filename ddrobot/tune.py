"""Robust tuning of the feedback variants: ``ddrobot tune SPEC --out DIR`` (docs/tuning.md).

For each feedback variant, Optuna searches the controller parameters that minimize a worst-case
(or mean) metric over a set of plant cases while the loop, linearized in every case, stays stable
with margin. Trials run on Dask (the cluster options of ``ddrobot sweep``) and are stored in an
Optuna journal in the output folder, so a rerun resumes.

The spec: :mod:`ddrobot.tune_spec`.

A trial sets the parameters of one variant and evaluates every case: the loop linearized at
mid-stroke (:func:`ddrobot.analysis.linear_system`) broken at each motor's torque command in turn
(:func:`~ddrobot.analysis.loop_margins` on 600 frequencies from 0.1 Hz to 0.4999 × the servo rate);
if every linear constraint holds, the nonlinear simulation of every case (objective, saturation).
A trial that fails a constraint is infeasible; it is recorded with the constraint, the case and
the value (``failed``, ``failed_case``, ``failed_value``). A run that fails or diverges, or whose
metric is undefined (null), makes the trial infeasible too (constraint ``runs``).

Output folder
-------------
``spec.toml`` (the resolved spec, base inlined), ``study.journal`` (the Optuna studies, one per
variant, named by the variant), ``history.parquet`` (every trial), ``tuning.json`` (per variant the
best feasible trial, its worst-case objective and margins), ``best/<variant>.toml`` (a scenario
file ``ddrobot simulate`` accepts: the base scenario with the best parameters), ``pareto.png``,
``history.png`` and ``summary.html`` (written last). A rerun with the same spec continues the
studies until every variant has ``trials`` finished trials; a trial an interrupted run left
running is marked failed and its parameters evaluated again. Another spec on the same folder is an
error unless ``force=True``, which starts over.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers import FEEDBACK_VARIANTS
from ddrobot import scenario as sc
from ddrobot.atomic import atomic_write_text, check_folder, writing
from ddrobot.errors import ClusterLost, InputError
from ddrobot.sweep import check_workers, dask_client, run_case, start_worker_server
from ddrobot.tune_spec import (
    FEEDBACK_KEY,
    LINEAR_CONSTRAINTS,
    RUNS,
    SCHEMA,
    Constraints,
    Objective,
    TuneSpec,
    load_spec,
)
from ddrobot.urdf_io import read_urdf_text

if TYPE_CHECKING:
    import optuna

__all__ = [
    "SCHEMA",
    "SHIPPED_RESULT",
    "TuneRun",
    "evaluate_trial",
    "execute",
    "linear_case",
    "open_studies",
    "read_tuning",
    "tuned_scenario",
]

SPEC, JOURNAL, SUMMARY = "spec.toml", "study.journal", "summary.html"
SHIPPED_RESULT = sc.EXPERIMENTS / "robust_tuning_result"  # experiments/robust_tuning.toml, tuned
UNSTABLE, MARGIN_CAP = 10.0, 9.0  # normalized violations (see _limit)
PENALTY = 1e9  # the value told to Optuna for an infeasible trial: PENALTY × (1 + Σ violations)
LOOP_FREQUENCIES = 600  # log-spaced, from LOW_HZ to NYQUIST_FRACTION × the servo rate
LOW_HZ, NYQUIST_FRACTION = 0.1, 0.4999
SEED_STRIDE = 1000  # sampler seed = seed + SEED_STRIDE × variant index + trials already stored


# ------------------------------------------------------------------------------- one trial (worker)
def _limit(constraints: Constraints, name: str, cases: list[dict[str, Any]]) -> tuple[float, int | None]:
    """(violation, worst case) of a linear constraint over the cases analysed: > 0 is violated.

    Violations are normalized so that Optuna's sum of them ranks infeasible trials sensibly: a
    margin or Ms missed by its bound's own size counts 1 (at most :data:`MARGIN_CAP`), an unstable
    loop :data:`UNSTABLE` plus 10 × (spectral radius − 1), worse than any missed margin.
    """
    key, sign, bound = {
        "stable": ("spectral_radius", 1.0, 1.0),
        "phase_margin_deg": ("phase_margin_deg", -1.0, constraints.phase_margin_deg),
        "gain_margin_db": ("gain_margin_db", -1.0, constraints.gain_margin_db),
        "sensitivity_peak_db": ("sensitivity_peak_db", 1.0, constraints.sensitivity_peak_db),
        "disk_margin_deg": ("disk_margin_deg", -1.0, constraints.disk_margin_deg),
    }[name]
    values = [(sign * c[key], i) for i, c in enumerate(cases) if c.get(key) is not None]
    if not values:
        return -1.0, None  # no crossover in any case: nothing to violate
    worst, case = max(values)
    excess = float(worst - sign * bound)
    if name == "stable":
        return (UNSTABLE + 10.0 * excess if excess >= 0 else excess), case
    return min(MARGIN_CAP, excess / max(abs(bound), 1.0)), case


def _extreme(pick: Callable[..., float], values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(pick(known)) if known else None


def linear_case(
    scenario: dict[str, Any], stop_unstable: bool = False, with_disk: bool = False
) -> dict[str, float | None]:
    """The linear view of one case: the spectral radius of the closed loop (< 1: stable) and, with
    the loop broken at each motor's torque command in turn, the smallest phase margin (degrees) and
    (upward) gain margin (dB) and the largest sensitivity peak Ms (dB) over the motors (None: no crossover;
    not computed for an unstable loop with ``stop_unstable``), and (``with_disk``) the multiloop
    balanced disk phase margin ``disk_margin_deg`` (degrees; every loop perturbed at once)."""
    from ddrobot.analysis import disk_margins_of, linear_system, loop_margins_of

    loop = linear_system(scenario)
    out: dict[str, float | None] = {"spectral_radius": float(np.abs(np.linalg.eigvals(loop.closed)).max())}
    if stop_unstable and out["spectral_radius"] >= 1.0:
        return out
    top = NYQUIST_FRACTION * scenario["controller"]["rate_hz"]
    freqs = np.logspace(np.log10(LOW_HZ), np.log10(top), LOOP_FREQUENCIES)
    responses, margins = loop_margins_of(loop, freqs)  # each a list over the motors
    out["phase_margin_deg"] = _extreme(min, margins["phase_deg"])
    if with_disk:  # every loop perturbed at once (0 for an unstable loop); ddrobot.disk
        out["disk_margin_deg"] = disk_margins_of(loop, freqs, responses, refine=41)["multiloop"]["phase_deg"]
    out["gain_margin_db"] = _extreme(min, margins["gain_db"])
    out["sensitivity_peak_db"] = _extreme(max, margins["sensitivity_peak_db"])
    return out


def _linear_failure(
    constraints: Constraints, records: list[dict[str, Any]], violations: dict[str, float]
) -> dict[str, Any]:
    """Update the linear constraints' violations from the cases analysed so far; the first one
    violated (constraint, case, value) or {}."""
    failed: dict[str, Any] = {}
    for name in LINEAR_CONSTRAINTS:
        if name in violations:
            violations[name], case = _limit(constraints, name, records)
            if violations[name] > 0 and not failed and case is not None:
                key = {"stable": "spectral_radius"}.get(name, name)
                failed = {"failed": name, "failed_case": case, "failed_value": records[case][key]}
    return failed


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _outcome(cases: list[dict[str, Any]], violations: dict[str, float], **fields: Any) -> dict[str, Any]:
    """A trial's result: the cases, summaries over them, the violations and the verdict."""

    def over(pick: Callable[..., float], key: str) -> float | None:
        return _extreme(pick, [c.get(key) for c in cases])

    result = {
        "objective": None, "failed": None, "failed_case": None, "failed_value": None, "message": "",
        "worst_case": None, "simulated": False,
        "spectral_radius_max": over(max, "spectral_radius"),
        "phase_margin_min_deg": over(min, "phase_margin_deg"),
        "gain_margin_min_db": over(min, "gain_margin_db"),
        "sensitivity_peak_max_db": over(max, "sensitivity_peak_db"),
        "disk_margin_min_deg": over(min, "disk_margin_deg"),
        "saturated_fraction_max": over(max, "saturated_fraction"),
        "violations": violations, "cases": cases,
    }  # fmt: skip
    result.update(fields)
    result["feasible"] = result["failed"] is None
    return result


def evaluate_trial(
    cases: list[dict[str, Any]],
    overrides: dict[str, Any],
    urdfs: dict[str, str],
    objective: Objective,
    constraints: Constraints,
    order: list[int] | None = None,
) -> dict[str, Any]:
    """Evaluate one trial on every case (on a worker): the linear constraints first, case by case
    in ``order`` (default: the cases' own), stopping at the first case that violates one; then, if
    every case holds them, the simulations. Returns plain data (see :func:`_outcome`): per case
    the linear figures, the objective value and the saturated fraction; the objective over the
    cases; ``violations`` (constraint -> value, > 0 violated; of the cases analysed); ``failed`` (the
    first violated constraint, or ``diverged``, ``simulation_failed``, ``objective_undefined``,
    ``analysis_failed``), its case and value.
    """
    t0 = time.perf_counter()
    violations = dict.fromkeys(constraints.names, 0.0)
    records: list[dict[str, Any]] = [{} for _ in cases]
    failed: dict[str, Any] = {}

    def done(**fields: Any) -> dict[str, Any]:
        return _outcome(records, violations, wall_time_s=time.perf_counter() - t0, **fields)

    scenarios: list[dict[str, Any]] = [{} for _ in cases]  # resolved when first needed
    try:
        for i in range(len(cases)) if order is None else order:
            scenarios[i] = sc.resolve(cases[i], overrides)
            disk = constraints.disk_margin_deg is not None
            records[i].update(linear_case(scenarios[i], stop_unstable=constraints.stable, with_disk=disk))
            failed = _linear_failure(constraints, records, violations)
            if failed:  # infeasible: the other cases are not analysed, nothing is simulated
                return done(**failed)
    except Exception as exc:  # a broken trial is a result of the tuning, not the end of it
        violations[RUNS] = 1.0
        return done(failed="analysis_failed", message=_error_text(exc))
    values: list[float] = []
    for i, (record, scenario) in enumerate(zip(records, scenarios, strict=True)):
        row = run_case(scenario, urdfs[scenario["robot"]["urdf"]])
        metrics = row.get("metrics", {})
        record["status"] = row["status"]
        record["objective"] = objective.of_case(metrics) if row["status"] == "ok" else None
        fractions = [v for k, v in metrics.items() if k.startswith("saturated_fraction.")]
        record["saturated_fraction"] = max(fractions) if fractions else None
        peak, limit = metrics.get("peak_wafer_acceleration"), metrics.get("wafer_acceleration_limit")
        record["acceleration_ratio"] = peak / limit if peak is not None and limit else None  # of μ g
        if row["status"] != "ok" and not failed:
            reason = "diverged" if row["status"] == "diverged" else "simulation_failed"
            failed = {"failed": reason, "failed_case": i, "message": row["message"]}
        elif record["objective"] is None and not failed:
            failed = {"failed": "objective_undefined", "failed_case": i,
                      "message": f"{objective.metric} is undefined (null)"}  # fmt: skip
        if record["objective"] is not None:
            values.append(record["objective"])
    violations[RUNS] = 1.0 if failed else 0.0
    fields: dict[str, Any] = {"simulated": True}
    if not failed:
        fields["objective"] = objective.combine(values)
        fields["worst_case"] = int(np.argmax(values))
    if "slip_margin" in violations:
        allowed = 1.0 - float(constraints.slip_margin or 0.0)
        ratios = [r.get("acceleration_ratio") for r in records]
        worst = _extreme(max, ratios)
        violations["slip_margin"] = 0.0 if worst is None else (worst - allowed) / allowed
        if worst is not None and worst > allowed and not failed:
            case = int(np.argmax([v if v is not None else -np.inf for v in ratios]))
            failed = {"failed": "slip_margin", "failed_case": case, "failed_value": worst}
    if "no_saturation" in violations:
        worst = _extreme(max, [r["saturated_fraction"] for r in records]) or 0.0
        violations["no_saturation"] = worst
        if worst > 0 and not failed:
            case = int(np.argmax([r["saturated_fraction"] or 0.0 for r in records]))
            failed = {"failed": "no_saturation", "failed_case": case, "failed_value": worst}
    return done(**fields, **failed)


# ------------------------------------------------------------------------------------------ studies
def _quiet_optuna() -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Constraints have been set, but CmaEsSampler")


def _sampler(spec: TuneSpec, variant: str, stored: int) -> optuna.samplers.BaseSampler:
    """The variant's sampler; the seed moves on with the trials stored, so a resumed study does
    not replay the random start-up points it already has."""
    import optuna

    seed = spec.seed + SEED_STRIDE * FEEDBACK_VARIANTS.index(variant) + stored
    if spec.sampler == "cmaes":
        try:
            import cmaes  # noqa: F401 (optuna's CmaEsSampler needs it)
        except ImportError:
            raise InputError(
                "tune spec tune.sampler: 'cmaes' is not allowed here; it needs the cmaes package "
                "(pip install cmaes), or use 'tpe'"
            ) from None
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True)


def open_studies(folder: str | os.PathLike[str], spec: TuneSpec | None = None) -> dict[str, optuna.Study]:
    """The Optuna studies of a tune folder (``study.journal``), one per variant, by variant name.

    With ``spec``, missing studies are created with the spec's sampler; without, the stored ones are
    loaded for reading.
    """
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    _quiet_optuna()
    storage = JournalStorage(JournalFileBackend(str(Path(folder) / JOURNAL)))
    if spec is None:
        names = [s.study_name for s in storage.get_all_studies()]
        return {n: optuna.load_study(study_name=n, storage=storage) for n in names}
    studies = {}
    for variant in spec.variants:
        study = optuna.create_study(storage=storage, study_name=variant, direction="minimize",
                                    load_if_exists=True)  # fmt: skip
        stored = len(study.get_trials(deepcopy=False))
        studies[variant] = optuna.load_study(study_name=variant, storage=storage,
                                             sampler=_sampler(spec, variant, stored))  # fmt: skip
    return studies


def _recover(study: optuna.Study) -> int:
    """Trials an interrupted run left running: marked failed, their parameters queued again."""
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for trial in stale:
        study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
    return len(stale)


def _finished(study: optuna.Study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def _tell(study: optuna.Study, trial: optuna.Trial, result: dict[str, Any]) -> None:
    """Record a result: user attr ``result``, the constraints, and the value (the objective, or the
    penalty of an infeasible trial)."""
    trial.set_user_attr("result", result)
    for name, value in result["violations"].items():
        trial.set_constraint(name, value)
    excess = sum(max(0.0, v) for v in result["violations"].values())
    study.tell(trial, result["objective"] if result["feasible"] else PENALTY * (1.0 + excess))


# ------------------------------------------------------------------------------------------ running
class _Done:
    """A finished task of :class:`_Inline`, shaped like the part of a Dask future the loop uses."""

    def __init__(self, key: str, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.key, self._error, self._value = key, None, None
        try:
            self._value = fn(*args)
            self.status = "finished"
        except Exception as exc:  # as Dask reports it
            self._error, self.status = exc, "error"

    def result(self) -> Any:
        return self._value

    def exception(self) -> BaseException | None:
        return self._error


class _Inline:
    """Runs the tasks one by one in this process as they are collected (tests, debugging): the
    loop's view of a cluster."""

    def __init__(self) -> None:
        self._queue: deque[tuple[str, Callable[..., Any], tuple[Any, ...]]] = deque()

    def submit(self, fn: Callable[..., Any], *args: Any, key: str) -> None:
        self._queue.append((key, fn, args))

    def __iter__(self) -> Iterator[_Done]:
        while self._queue:
            yield _Done(*self._queue.popleft())


class _Cluster:
    """Tasks on a Dask client, yielded as they complete."""

    def __init__(self, client: Any) -> None:
        from distributed import as_completed

        self._client, self._pending = client, as_completed()

    def submit(self, fn: Callable[..., Any], *args: Any, key: str) -> Any:
        future = self._client.submit(fn, *args, key=key, pure=False)
        self._pending.add(future)
        return future

    def __iter__(self) -> Iterator[Any]:
        for future in self._pending:
            if future.status == "cancelled":
                raise ClusterLost(f"tune: the cluster dropped trial task {future.key} (scheduler lost?); "
                                  "rerun to resume")  # fmt: skip
            if future.status not in ("finished", "error"):  # lost with a worker: Dask computes it again
                self._pending.add(future)
                continue
            yield future


def _drive(
    spec: TuneSpec, studies: dict[str, optuna.Study], runner: _Inline | _Cluster, progress: bool
) -> tuple[int, float]:
    """Ask, evaluate and tell in rounds until every variant has ``spec.trials`` finished trials;
    returns (trials evaluated, wall time in s).

    A round asks up to ``spec.batch`` trials of every variant still open (in the spec's order),
    evaluates them all in parallel and tells the results in trial order, each as soon as the
    trials before it are told. The order of a trial's cases (those that failed most often first)
    is updated between rounds, in trial order. So the same spec and seed ask the same trials and
    find the same best on any number of workers, in this process or on a separate scheduler.
    """
    from tqdm import tqdm

    cases = [c.scenario for c in spec.cases]
    urdfs = {p: read_urdf_text(p)[0] for p in {c["robot"]["urdf"] for c in cases}}
    finished = {v: _finished(s) for v, s in studies.items()}
    failures = [0] * len(cases)  # the cases that failed most often are analysed first
    total = len(studies) * spec.trials
    t0, evaluated = time.perf_counter(), 0
    start = sum(min(n, spec.trials) for n in finished.values())
    bar = tqdm(total=total, initial=start, unit="trial", desc="tune", disable=not progress)
    with bar:
        while True:
            counts = {v: min(spec.batch, spec.trials - finished[v]) for v in studies}
            asked = [(variant, studies[variant].ask()) for variant, n in counts.items() for _ in range(n)]
            if not asked:
                break
            order = sorted(range(len(cases)), key=lambda i: -failures[i])
            keys = []
            for variant, trial in asked:
                params = {p.key: p.suggest(trial) for p in spec.tuned(variant)}
                keys.append(f"ddrobot-tune-{variant}-{trial.number}-{os.urandom(4).hex()}")
                runner.submit(evaluate_trial, cases, {FEEDBACK_KEY: variant, **params}, urdfs, spec.objective,
                              spec.constraints, order, key=keys[-1])  # fmt: skip
            results: dict[str, dict[str, Any]] = {}
            told = 0
            for task in runner:
                results[task.key] = _task_result(spec, task)
                while told < len(asked) and keys[told] in results:  # tell in trial order
                    variant, trial = asked[told]
                    result = results[keys[told]]
                    _tell(studies[variant], trial, result)
                    if result["failed_case"] is not None:
                        failures[result["failed_case"]] += 1
                    finished[variant] += 1
                    told += 1
                    bar.set_postfix_str(variant, refresh=False)
                    bar.update(1)
            evaluated += told
    return evaluated, time.perf_counter() - t0


def _task_result(spec: TuneSpec, task: Any) -> dict[str, Any]:
    """A finished task's trial result; a task that crashed its worker is a failed simulation."""
    if task.status == "finished":
        return task.result()
    violations = dict.fromkeys(spec.constraints.names, 0.0) | {RUNS: 1.0}  # e.g. KilledWorker
    return _outcome([], violations, failed="simulation_failed", message=_error_text(task.exception()),
                    wall_time_s=0.0)  # fmt: skip


@dataclass(frozen=True)
class TuneRun:
    """A tuning run: the summary (tuning.json), trials evaluated now, their wall time (s), the folder."""

    summary: dict[str, Any]
    evaluated: int
    elapsed_s: float
    out: Path

    def report(self) -> str:
        """The lines the CLI prints at the end."""
        from ddrobot.html_page import fmt

        objective = self.summary["objective"]
        head = f"{objective['aggregate']} {objective['metric']}"
        lines = [f"{'variant':<17} {head:<30} min PM [deg]  max Ms [dB]  feasible/trials"]
        for name, v in self.summary["variants"].items():
            pm, ms = fmt(v["phase_margin_min_deg"]), fmt(v["sensitivity_peak_max_db"])
            value = fmt(v["objective"], digits=4)
            lines.append(f"{name:<17} {value:<30} {pm:<13} {ms:<12} {v['feasible']}/{v['trials']}")
        ratio = self.summary.get("model_correction_vs_best_other")
        if ratio is not None:
            lines.append(f"model-correction / best other ({ratio['best_other']}): {ratio['ratio']:.3g}")
        rate = (
            f" in {self.elapsed_s:.1f} s ({self.evaluated / self.elapsed_s:.3g} trials/s)"
            if self.evaluated
            else ""
        )
        lines.append(f"{self.evaluated} trials evaluated{rate}")
        lines.append(f"summary  {self.out / SUMMARY}")
        return "\n".join(lines)


def _identity(data: dict[str, Any]) -> dict[str, Any]:
    """A spec's data without what a rerun may change (the number of trials, the batch)."""
    out = json.loads(json.dumps(data))
    out.get("tune", {}).pop("trials", None)
    out.get("tune", {}).pop("batch", None)
    return out


def _check_same_spec(folder: Path, spec: TuneSpec, force: bool) -> None:
    """InputError if ``folder`` holds another spec's studies (unless ``force``, which clears them)."""
    stored = folder / SPEC
    journal = folder / JOURNAL
    if force or not stored.is_file():
        if force:
            journal.unlink(missing_ok=True)
            for old_best in (folder / "best").glob("*.toml"):  # variants the new spec may not have
                old_best.unlink()
        return
    old, new = _identity(sc.read_toml(stored, "tune spec")), _identity(spec.to_data())
    if old != new:
        section = next((k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)), "?")
        raise InputError(
            f"--out: {str(folder)!r} is not allowed; it holds a tuning of another spec ({section} differs "
            "from its spec.toml); use --force to start over, or another folder"
        )


def execute(
    spec: str | os.PathLike[str] | dict[str, Any] | TuneSpec,
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    trials: int | None = None,
    force: bool = False,
    progress: bool = True,
    in_process: bool = False,
) -> TuneRun:
    """Tune (resuming in ``out``), then write the outputs; the summary and counts as a TuneRun.

    Parameters
    ----------
    spec : path, dict or TuneSpec
        The tune spec (module docstring).
    out : path
        Output folder (module docstring).
    workers : int, optional
        Worker processes of the embedded Dask LocalCluster; default: the number of cores.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``) to use instead.
    trials : int, optional
        Finished trials per variant, instead of the spec's.
    force : bool
        Start over in a folder that holds an earlier tuning.
    progress : bool
        Progress bar on stderr.
    in_process : bool
        Evaluate the trials one by one in this process, without Dask (tests, debugging).

    Notes
    -----
    The embedded cluster spawns processes: a script calling this needs the usual
    ``if __name__ == "__main__":`` guard. After an interrupt (KeyboardInterrupt) the finished trials
    are in the journal and the outputs are written for them (``tuning.json`` says
    ``"complete": false``, and there is no ``summary.html``) before the interrupt goes on.
    """
    from ddrobot.simulation import compile_kernels
    from ddrobot.tune_report import write_outputs

    if workers is not None and scheduler is not None:
        raise InputError("--workers: not allowed with --scheduler (the cluster has its own workers)")
    check_workers(workers)
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
        raise InputError(f"--trials: {trials!r} is not allowed; a whole number ≥ 1")
    if scheduler is None and not in_process:
        start_worker_server()  # the workers' server loads while the spec and studies are prepared
    tune = load_spec(spec)
    if trials is not None:
        tune = replace(tune, trials=trials)
    folder = Path(out)
    check_folder(folder)
    _check_same_spec(folder, tune, force)
    compile_kernels()  # numba's cache filled here if it is cold (the workers' server loads it too)
    first = tune.cases[0].scenario
    nominal = run_case(
        sc.resolve(first, {FEEDBACK_KEY: tune.variants[0]}), read_urdf_text(first["robot"]["urdf"])[0]
    )
    if "metrics" in nominal:
        tune.objective.check(nominal["metrics"])
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / SPEC, tune.to_toml())
        studies = open_studies(folder, tune)
        for study in studies.values():
            _recover(study)
    todo = any(_finished(s) < tune.trials for s in studies.values())
    evaluated, elapsed = 0, 0.0
    if todo:
        (folder / SUMMARY).unlink(missing_ok=True)  # an interrupted run must not look complete
        try:
            if in_process:
                evaluated, elapsed = _drive(tune, studies, _Inline(), progress)
            else:
                with dask_client(workers, scheduler) as client:
                    evaluated, elapsed = _drive(tune, studies, _Cluster(client), progress)
        except BaseException:
            try:
                with writing(folder):
                    write_outputs(folder, tune, studies, complete=False)
            except Exception:  # the interrupt (or the error) is what the user must see
                pass
            raise
    with writing(folder):
        summary = write_outputs(folder, tune, studies, complete=True)
    return TuneRun(summary, evaluated, elapsed, folder)


# ------------------------------------------------------------------------------------------ reading
def read_tuning(folder: str | os.PathLike[str] = SHIPPED_RESULT) -> dict[str, Any]:
    """A tuning result (``tuning.json``; default: the shipped one of experiments/robust_tuning.toml).

    Per variant (``["variants"][name]``): ``params`` (the best feasible parameters, scenario key ->
    value), ``objective`` (its worst-case or mean metric over the cases), ``phase_margin_min_deg``,
    ``gain_margin_min_db``, ``sensitivity_peak_max_db``, ``spectral_radius_max`` (over the cases
    and motors), ``trials``, ``feasible``, ``scenario`` (the best/ file, relative to the folder);
    all None where no trial was feasible. Also ``objective``, ``constraints``, ``cases``,
    ``model_correction_vs_best_other`` and ``complete``.
    """
    path = Path(folder) / "tuning.json"
    if not path.is_file():
        raise InputError(f"tuning: {str(folder)!r} is not a tuning folder (no tuning.json)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"tuning: {str(path)!r} is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise InputError(f"tuning: {str(path)!r} is not allowed; its schema must be {SCHEMA!r}")
    return data


def tuned_scenario(variant: str, folder: str | os.PathLike[str] = SHIPPED_RESULT) -> dict[str, Any]:
    """The resolved scenario of ``variant``'s best parameters in a tuning folder (``best/<variant>.toml``)."""
    entry = read_tuning(folder)["variants"].get(variant)
    if entry is None or entry.get("scenario") is None:
        raise InputError(f"tuning: {variant!r} is not allowed; no feasible tuning of it in {str(folder)!r}")
    return sc.load(Path(folder) / entry["scenario"])
