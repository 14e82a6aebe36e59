"""The spec of ``ddrobot tune`` (docs/tuning.md): what to tune, over which plant cases, for which
objective, under which constraints; parsed and checked before anything runs (one line per mistake).

Tune spec (TOML)
----------------
::

    description = "what the tuning asks"      # optional, the summary's title
    [tune]
    base = "paper_radial_move.toml"           # scenario file relative to the spec, or an inline
                                              # [tune.base] table; default: the paper's
    variants = ["conventional", "model-correction"]   # default: all five
    trials = 100                              # finished trials per variant (--trials overrides)
    batch = 8                                 # trials asked per variant and round, told in trial
                                              # order (the same trials on any number of workers)
    sampler = "tpe"                           # "tpe" (default) or "cmaes" (CMA-ES; ≥ 2 parameters)
    seed = 0
    [set]                                     # optional: overrides for every case
    "trajectory.settle_s" = 0.3
    [parameters."controller.pd.bandwidth_hz"] # one table per tuned scenario key
    low = 2.0                                 # interval, in the key's unit
    high = 20.0
    log = true                                # optional: sample on a log scale (low > 0)
    variants = ["model-correction"]           # optional: tuned for these variants only
    [cases]                                   # optional (default: the base scenario alone)
    grid = { "plant.flex.frequency_hz" = [15.0, 35.0] }            # cartesian product
    zip = { "plant.payload.mass" = [0.0, 1.0], "plant.payload.inertia" = [0.0, 5e-3] }  # together
    # or, instead of zip: a Latin hypercube sample (scipy.stats.qmc), combined with grid by product
    # sample = { n = 8, seed = 0, ranges = { "controller.model.mass_scale" = [0.85, 1.15] } }
    [objective]
    metric = "wafer_error_rms_m"              # a metric of a run, flattened (docs/results.md); a
                                              # per-motor name without .m1/.m2 takes the worse motor
    aggregate = "worst"                       # over the cases: "worst" (max) or "mean"
    [constraints]                             # every case must satisfy them
    stable = true                             # the linearized closed loop (default true)
    phase_margin_deg = 30.0                   # optional: minimum phase margin, degrees
    gain_margin_db = 6.0                      # optional: minimum gain margin, dB
    sensitivity_peak_db = 6.0                 # optional: maximum of |S| (Ms), dB
    disk_margin_deg = 25.0                    # optional: minimum multiloop disk phase margin, degrees
                                              # (balanced disk, every loop perturbed at once; issue 31)
    no_saturation = true                      # optional: no torque is ever clipped (default false)
    slip_margin = 0.02                        # optional: the wafer's peak acceleration ≤ (1 − 0.02) μ g
                                              # in every case (the objective may be a move time:
                                              # band_move_and_settle_time_s, docs/throughput.md)
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers import FEEDBACK_VARIANTS
from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.sweep_spec import Case, base_scenario
from ddrobot.sweep_spec import parse_spec as parse_sweep_spec

if TYPE_CHECKING:
    import optuna

__all__ = [
    "AGGREGATES",
    "SCHEMA",
    "CONSTRAINT_NAMES",
    "FEEDBACK_KEY",
    "LINEAR_CONSTRAINTS",
    "RUNS",
    "SAMPLERS",
    "Constraints",
    "Objective",
    "Parameter",
    "TuneSpec",
    "load_spec",
    "parse_spec",
]

SCHEMA = "ddrobot.tune/1"  # of a tuning folder's tuning.json
SPEC_KEYS = ("description", "tune", "set", "parameters", "cases", "objective", "constraints")
TUNE_KEYS = ("base", "variants", "trials", "batch", "sampler", "seed")
PARAMETER_KEYS = ("low", "high", "log", "variants")
CASES_KEYS = ("grid", "zip", "sample")
SAMPLE_KEYS = ("n", "seed", "ranges")
SEED_MAX = 2**32 - 1  # numpy's and Optuna's seeds
RANGES: dict[str, tuple[float, float, str]] = {  # field: (lowest, highest, unit) allowed
    "tune.trials": (1, 100_000, "trials"),
    "tune.batch": (1, 256, "trials"),
    "tune.seed": (0, SEED_MAX, ""),
    "cases.sample.n": (1, 10_000, "cases"),
    "cases.sample.seed": (0, SEED_MAX, ""),
    "constraints.phase_margin_deg": (0.0, 90.0, "degrees"),
    "constraints.gain_margin_db": (0.0, 60.0, "dB"),
    "constraints.sensitivity_peak_db": (0.0, 40.0, "dB"),  # sup |S| ≥ 1 (0 dB) for any stable loop
    # the balanced disk's phase margin 2 atan(α/2) is below 90° for any loop whose α < 2
    "constraints.disk_margin_deg": (0.0, 90.0, "degrees"),
    "constraints.slip_margin": (0.0, 0.5, "(a fraction of μ g)"),
}
OBJECTIVE_KEYS = ("metric", "aggregate")
SAMPLERS = ("tpe", "cmaes")
AGGREGATES = ("worst", "mean")
# In the order they are checked; "runs" (analysis and simulations ran, none diverged, the objective
# is defined) always applies.
CONSTRAINT_NAMES = (
    "stable", "phase_margin_deg", "gain_margin_db", "sensitivity_peak_db", "disk_margin_deg", "no_saturation",
    "slip_margin",
)  # fmt: skip
LINEAR_CONSTRAINTS = CONSTRAINT_NAMES[:5]
RUNS = "runs"
FEEDBACK_KEY = "controller.feedback"


@dataclass(frozen=True)
class Parameter:
    """One tuned scenario key: its interval (in the key's unit) and the variants it is tuned for.

    A key whose default is a whole number is tuned over whole numbers; a per-motor key gets one
    value for every motor.
    """

    key: str
    low: float
    high: float
    log: bool = False
    integer: bool = False
    variants: tuple[str, ...] = ()

    def suggest(self, trial: optuna.Trial) -> float | int:
        """The trial's value of this parameter (Optuna's suggest API)."""
        if self.integer:
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.key, self.low, self.high, log=self.log)


@dataclass(frozen=True)
class Objective:
    """What a trial minimizes: ``metric`` of every case, combined by ``aggregate`` (worst or mean)."""

    metric: str = "wafer_error_rms_m"
    aggregate: str = "worst"

    def of_case(self, metrics: dict[str, Any]) -> float | None:
        """The metric in one run's flattened metrics (the worse motor of a per-motor name); None if
        it is undefined (NaN) or missing."""
        if self.metric in metrics:
            values = [metrics[self.metric]]
        else:
            pattern = re.compile(rf"{re.escape(self.metric)}\.m\d+")
            values = [v for k, v in metrics.items() if pattern.fullmatch(k)]
        numbers = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
        if not numbers or len(numbers) != len(values) or not all(math.isfinite(v) for v in numbers):
            return None
        return max(numbers)

    def combine(self, values: list[float]) -> float:
        """The trial's objective from the cases' values."""
        return max(values) if self.aggregate == "worst" else float(np.mean(values))

    def check(self, metrics: dict[str, Any]) -> None:
        """InputError unless ``metric`` names one of ``metrics`` (a run's flattened metrics) or a
        per-motor metric of them."""
        motors = {re.sub(r"\.m\d+$", "", k) for k in metrics if re.search(r"\.m\d+$", k)}
        if self.metric not in metrics and self.metric not in motors:
            names = sorted(k for k, v in metrics.items() if isinstance(v, int | float)) + sorted(motors)
            close = difflib.get_close_matches(self.metric, names, n=5, cutoff=0.4)
            hint = f"e.g. {', '.join(close)}" if close else f"e.g. {', '.join(names[:5])}"
            raise InputError(
                f"tune spec objective.metric: {self.metric!r} is not allowed; a numeric metric of a run "
                f"({hint}; all {len(names)} in docs/results.md)"
            )


@dataclass(frozen=True)
class Constraints:
    """The linear and nonlinear requirements on every case (None or False: not required).

    Units: degrees, dB; ``slip_margin`` a fraction: every case's peak wafer acceleration at most
    (1 − slip_margin) μ g. A loop whose response crosses 0 dB nowhere has no phase margin to fail;
    one that crosses -180° nowhere no gain margin.
    """

    stable: bool = True
    phase_margin_deg: float | None = None
    gain_margin_db: float | None = None
    sensitivity_peak_db: float | None = None
    disk_margin_deg: float | None = None  # the multiloop disk phase margin's minimum (ddrobot.disk)
    no_saturation: bool = False
    slip_margin: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """The constraints in force, in the order they are checked, then ``runs``."""
        return (*(n for n in CONSTRAINT_NAMES if getattr(self, n) not in (None, False)), RUNS)


@dataclass(frozen=True)
class TuneSpec:
    """A parsed tune spec (see the module docstring for the TOML format)."""

    base: dict[str, Any]
    fixed: dict[str, Any]
    variants: tuple[str, ...]
    parameters: tuple[Parameter, ...]
    grid: dict[str, list[Any]]
    zipped: dict[str, list[Any]]
    sample: dict[str, Any] | None
    objective: Objective
    constraints: Constraints
    trials: int = 50
    batch: int = 8
    sampler: str = "tpe"
    seed: int = 0
    description: str = ""

    def tuned(self, variant: str) -> tuple[Parameter, ...]:
        """The parameters tuned for ``variant``."""
        return tuple(p for p in self.parameters if variant in p.variants)

    def sampled(self) -> dict[str, list[float]]:
        """The Latin hypercube points of ``[cases] sample`` as parallel lists (key -> values)."""
        if self.sample is None:
            return {}
        from scipy.stats import qmc

        ranges = self.sample["ranges"]
        unit = qmc.LatinHypercube(d=len(ranges), rng=self.sample["seed"]).random(self.sample["n"])
        lows = np.array([lo for lo, _ in ranges.values()])
        highs = np.array([hi for _, hi in ranges.values()])
        points = lows + unit * (highs - lows)
        return {k: [float(v) for v in points[:, i]] for i, k in enumerate(ranges)}

    @cached_property
    def cases(self) -> list[Case]:
        """The plant cases: base ⊕ [set] ⊕ each case's values, resolved and checked (sweep cases)."""
        zipped = self.zipped or self.sampled()
        data: dict[str, Any] = {"base": self.base, "set": self.fixed, "grid": self.grid, "zip": zipped}
        return parse_sweep_spec(data).cases()

    def scenario(self, variant: str, params: dict[str, Any], case: dict[str, Any] | None = None) -> dict:
        """A case's scenario (default: the nominal one, base ⊕ [set]) with ``variant`` and ``params``."""
        start = case if case is not None else sc.resolve(self.base, self.fixed)
        return sc.resolve(start, {FEEDBACK_KEY: variant, **params})

    def to_data(self) -> dict[str, Any]:
        """The spec as TOML data, base inlined: a valid spec giving the same cases and studies."""
        tune = {"base": self.base, "variants": list(self.variants), "trials": self.trials,
                "batch": self.batch, "sampler": self.sampler, "seed": self.seed}  # fmt: skip
        cases: dict[str, Any] = {k: v for k, v in (("grid", self.grid), ("zip", self.zipped)) if v}
        if self.sample is not None:
            cases["sample"] = self.sample
        parameters = {
            p.key: {"low": p.low, "high": p.high, "log": p.log, "variants": list(p.variants)}
            for p in self.parameters
        }
        constraints = {n: getattr(self.constraints, n) for n in CONSTRAINT_NAMES}
        return {
            "description": self.description, "tune": tune, "set": self.fixed, "parameters": parameters,
            "cases": cases,
            "objective": {"metric": self.objective.metric, "aggregate": self.objective.aggregate},
            "constraints": {k: v for k, v in constraints.items() if v is not None},
        }  # fmt: skip

    def to_toml(self) -> str:
        """:meth:`to_data` as TOML text."""
        import tomli_w

        return tomli_w.dumps(self.to_data())


def _table(data: dict[str, Any], field: str, name: str, allowed: tuple[str, ...] | None = None) -> dict:
    """``data[field]`` (a table, default empty) named ``name`` in errors, its keys checked against
    ``allowed``."""
    table = data.get(field, {})
    if not isinstance(table, dict):
        raise InputError(f"tune spec {name}: {table!r} is not allowed; it must be a table")
    unknown = sorted(set(table) - set(allowed)) if allowed is not None else []
    if unknown:
        raise InputError(f"tune spec {name}.{unknown[0]}: unknown key; allowed: {', '.join(allowed or ())}")
    return table


def _number(name: str, value: Any, allowed: str = "a number") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"tune spec {name}: {value!r} is not allowed; {allowed}")
    return float(value)


def _whole(name: str, value: Any) -> int:
    """A whole-number field inside its range :data:`RANGES` (one line naming it otherwise)."""
    low, high, _ = RANGES[name]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise InputError(f"tune spec {name}: {value!r} is not allowed; a whole number from {low} to {high:,}")
    return value


def _limit(name: str, value: Any) -> float:
    """A constraint's bound inside its range :data:`RANGES`."""
    low, high, unit = RANGES[name]
    allowed = f"a number from {low:g} to {high:g} {unit}"
    number = _number(name, value, allowed)
    if not low <= number <= high:
        raise InputError(f"tune spec {name}: {value!r} is not allowed; {allowed}")
    return number


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"tune spec {name}: {value!r} is not allowed; true or false")
    return value


def _lists(name: str, table: dict[str, Any]) -> dict[str, list[Any]]:
    for key, values in table.items():
        if not isinstance(values, list) or not values:
            raise InputError(f"tune spec {name}.{key}: {values!r} is not allowed; a non-empty list of values")
    return table


def _variants(name: str, value: Any, allowed: tuple[str, ...]) -> tuple[str, ...]:
    if (
        not isinstance(value, list)
        or not value
        or any(v not in allowed for v in value)
        or len(set(value)) != len(value)
    ):
        raise InputError(
            f"tune spec {name}: {value!r} is not allowed; a non-empty list of distinct variants of "
            + ", ".join(allowed)
        )
    return tuple(value)


def _parameter(key: str, table: Any, nominal: dict[str, Any], variants: tuple[str, ...]) -> Parameter:
    name = f"parameters.{key}"
    if not isinstance(table, dict):
        raise InputError(
            f"tune spec {name}: {table!r} is not allowed; a table with low, high (log, variants)"
        )
    table = _table({key: table}, key, name, PARAMETER_KEYS)
    try:
        default = sc.get(nominal, key)
    except InputError:
        raise InputError(f"tune spec {name}: unknown key; a numeric scenario key") from None
    numeric = isinstance(default, int | float) and not isinstance(default, bool)
    if key == FEEDBACK_KEY or not (numeric or (isinstance(default, list) and default)):
        raise InputError(
            f"tune spec {name}: {default!r} is not a number; only numeric scenario keys are tuned"
        )
    for bound in ("low", "high"):
        if bound not in table:
            raise InputError(f"tune spec {name}.{bound}: missing; give the interval as low and high")
    low, high = _number(f"{name}.low", table["low"]), _number(f"{name}.high", table["high"])
    if not low < high:
        raise InputError(
            f"tune spec {name}.high: {high!r} is not allowed; it must be greater than low = {low!r}"
        )
    log = _flag(f"{name}.log", table.get("log", False))
    if log and low <= 0:
        raise InputError(f"tune spec {name}.low: {low!r} is not allowed; > 0 with log = true")
    integer = isinstance(default, int) and not isinstance(default, bool)
    if integer and (low != int(low) or high != int(high)):
        raise InputError(f"tune spec {name}: [{low!r}, {high!r}] is not allowed; whole numbers (the key is)")
    tuned = _variants(f"{name}.variants", table.get("variants", list(variants)), variants)
    for variant in tuned:
        for bound, value in (("low", low), ("high", high)):
            try:
                sc.resolve(nominal, {FEEDBACK_KEY: variant, key: int(value) if integer else value})
            except InputError as exc:
                raise InputError(f"tune spec {name}.{bound}: {exc}") from None
    return Parameter(key, low, high, log, integer, tuned)


def _sample(table: dict[str, Any]) -> dict[str, Any]:
    table = _table({"sample": table}, "sample", "cases.sample", SAMPLE_KEYS)
    n = _whole("cases.sample.n", table.get("n"))
    seed = _whole("cases.sample.seed", table.get("seed", 0))
    ranges = _table(table, "ranges", "cases.sample.ranges")
    if not ranges:
        raise InputError("tune spec cases.sample.ranges: {} is not allowed; a table of key = [low, high]")
    out: dict[str, list[float]] = {}
    for key, bounds in ranges.items():
        name = f"cases.sample.ranges.{key}"
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise InputError(f"tune spec {name}: {bounds!r} is not allowed; [low, high]")
        lo, hi = (_number(name, b, "[low, high], two numbers") for b in bounds)
        if lo > hi:
            raise InputError(f"tune spec {name}: {bounds!r} is not allowed; low ≤ high")
        out[key] = [lo, hi]
    return {"n": n, "seed": seed, "ranges": out}


def parse_spec(data: dict[str, Any], base_dir: str | os.PathLike[str] = ".") -> TuneSpec:
    """A tune spec from its data (the parsed TOML); a relative base is read from ``base_dir``.

    Every field is checked, every case resolved and every parameter's interval checked against the
    key's allowed range: a mistake is one InputError naming the field, the value and what is allowed.
    """
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise InputError(f"tune spec {unknown[0]}: unknown key; allowed: {', '.join(SPEC_KEYS)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InputError(f"tune spec description: {description!r} is not allowed; a string")
    tune = _table(data, "tune", "tune", TUNE_KEYS)
    base = base_scenario(tune.get("base"), Path(base_dir), "tune spec tune.base")
    variants = _variants("tune.variants", tune.get("variants", list(FEEDBACK_VARIANTS)), FEEDBACK_VARIANTS)
    trials = _whole("tune.trials", tune.get("trials", 50))
    batch = _whole("tune.batch", tune.get("batch", 8))
    sampler = tune.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise InputError(f"tune spec tune.sampler: {sampler!r} is not allowed; one of {', '.join(SAMPLERS)}")
    seed = _whole("tune.seed", tune.get("seed", 0))
    fixed = _table(data, "set", "set")
    if FEEDBACK_KEY in fixed:
        raise InputError(f"tune spec set.{FEEDBACK_KEY}: not allowed; the variants are [tune] variants")
    nominal = sc.resolve(base, fixed)
    parameters = tuple(
        _parameter(k, t, nominal, variants) for k, t in _table(data, "parameters", "parameters").items()
    )
    for p in parameters:
        if p.key in fixed:
            raise InputError(
                f"tune spec parameters.{p.key}: not allowed; the key is also in [set] (give it one role)"
            )
    for variant in variants:
        if not any(variant in p.variants for p in parameters):
            raise InputError(f"tune spec parameters: variant {variant!r} has no parameter to tune")
    cases = _table(data, "cases", "cases", CASES_KEYS)
    grid = _lists("cases.grid", _table(cases, "grid", "cases.grid"))
    zipped = _lists("cases.zip", _table(cases, "zip", "cases.zip"))
    if zipped and "sample" in cases:
        raise InputError("tune spec cases.sample: not allowed with cases.zip; give one of them")
    lengths = {len(v) for v in zipped.values()}
    if len(lengths) > 1:
        raise InputError(
            f"tune spec cases.zip: lists of {sorted(lengths)} values; they must be of equal length"
        )
    sample = _sample(cases["sample"]) if "sample" in cases else None
    tuned = {p.key for p in parameters}
    seen: set[str] = set()
    for section, keys in (
        ("grid", grid),
        ("zip", zipped),
        ("sample.ranges", (sample or {}).get("ranges", {})),
    ):
        for key in keys:
            if key == FEEDBACK_KEY or key in tuned or key in fixed or key in seen:
                raise InputError(
                    f"tune spec cases.{section}.{key}: not allowed; the key is also tuned, in [set], in "
                    "another case table, or the variant (give each key one role)"
                )
            seen.add(key)
    objective = _table(data, "objective", "objective", OBJECTIVE_KEYS)
    metric = objective.get("metric", Objective.metric)
    if not isinstance(metric, str) or not metric:
        raise InputError(f"tune spec objective.metric: {metric!r} is not allowed; a metric name")
    aggregate = objective.get("aggregate", Objective.aggregate)
    if aggregate not in AGGREGATES:
        raise InputError(
            f"tune spec objective.aggregate: {aggregate!r} is not allowed; one of {', '.join(AGGREGATES)}"
        )
    raw = _table(data, "constraints", "constraints", CONSTRAINT_NAMES)
    limits: dict[str, Any] = {}
    for name in CONSTRAINT_NAMES:
        if name in raw:
            flag = name in ("stable", "no_saturation")
            limits[name] = (
                _flag(f"constraints.{name}", raw[name]) if flag else _limit(f"constraints.{name}", raw[name])
            )
    spec = TuneSpec(
        base=base, fixed=fixed, variants=variants, parameters=parameters, grid=grid, zipped=zipped,
        sample=sample, objective=Objective(metric, aggregate), constraints=Constraints(**limits),
        trials=trials, batch=batch, sampler=sampler, seed=seed, description=description,
    )  # fmt: skip
    try:
        spec.cases  # noqa: B018 (every case resolved and checked now, before anything runs)
    except InputError as exc:
        raise InputError(f"tune spec cases: {exc}") from None
    return spec


def load_spec(spec: str | os.PathLike[str] | dict[str, Any] | TuneSpec) -> TuneSpec:
    """A tune spec from a TOML file, a dict (paths relative to the working directory) or itself."""
    if isinstance(spec, TuneSpec):
        return spec
    if isinstance(spec, dict):
        return parse_spec(json.loads(json.dumps(spec)))
    path = Path(spec)
    return parse_spec(sc.read_toml(path, "tune spec"), path.parent)
