"""The spec of ``ddrobot sweep`` (docs/results.md): its base scenario, fixed keys, axes and
summary, parsed and checked before anything runs, and its cases, resolved.

Below :mod:`ddrobot.sweep` (which runs the cases) and :mod:`ddrobot.sweep_report` (which draws
them), so neither imports the other back; :mod:`ddrobot.tune_spec` builds its plant cases here.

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

"""

from __future__ import annotations

import copy
import itertools
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ddrobot import scenario as sc
from ddrobot.errors import InputError

__all__ = [
    "DEFAULT_METRICS",
    "SEED_KEY",
    "Axis",
    "Case",
    "SweepSpec",
    "base_scenario",
    "load_spec",
    "parse_spec",
]

SPEC_KEYS = ("description", "base", "repeats", "set", "grid", "zip", "summary")
SUMMARY_KEYS = ("metrics", "variants")
SEED_KEY = "sensor.seed"
# the summary's metrics when a spec names none (they then follow the robot: sweep_report.render_summary)
DEFAULT_METRICS = ("tracking_error_rms.m1", "tracking_error_rms.m2", "wafer_error_peak_m")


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
