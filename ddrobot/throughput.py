"""The fastest move that keeps the wafer: ``ddrobot throughput SCENARIO --out DIR`` (docs/throughput.md).

For each feedback variant, Optuna searches the motion-profile families of ``[trajectory]`` and their
parameters for the shortest move-and-settle time into the band ``metrics.settle_band_m`` (from the
start of the move until the wafer stays within the band of its target), under two requirements:

- the wafer does not slip: its actual peak acceleration (the simulated arm's, vibration included)
  is at most (1 − margin) μ g, margin ``metrics.slip_margin`` (default 2 %);
- it holds over the mode's range: every figure is the worst over three plants, the scenario's mode
  ``plant.flex.frequency_hz`` and that × (1 ± ``mode_range``) (default ±20 %).

The families (one Optuna study each, TPE, seeded): ``minimum-jerk`` (its duration), ``ruckig``
(time-optimal jerk-limited: v_max, a_max, j_max) and ``toppra`` (time-optimal under the wafer's
acceleration and the torques: a_max), each with an input shaper ``shaper`` (none, zv, zvd, ei) at
``shaper_hz``. a_max is searched as a fraction of the allowed acceleration. The reference move is
the paper's minimum-jerk move stretched until it does not slip in any of the three plants, found by
bisection on its duration (``baseline``).

The simulations are :func:`ddrobot.simulation.simulate`; the band figures are recomputed from its
time series with the scenario's ``metrics`` keys (:func:`ddrobot.metrics.band_figures`).

Output folder: ``throughput.json`` (written last), ``<variant>.toml`` (the scenario of the variant's
fastest safe move, at the nominal mode: ``ddrobot simulate`` runs it) and ``<variant>.png`` (the
wafer's distance to its target on a log scale with the band, and its acceleration against μ g, in
the three plants, the baseline beside it).
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers import FEEDBACK_VARIANTS
from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.metrics import G, band_figures

__all__ = [
    "FAMILIES",
    "SCHEMA",
    "SHIPPED_RESULT",
    "ThroughputSpec",
    "baseline",
    "evaluate",
    "execute",
    "read_throughput",
    "throughput_headline",
    "throughput_summary",
    "wafers_per_hour",
]

SCHEMA = "ddrobot.throughput/1"
SHIPPED_RESULT = sc.EXPERIMENTS / "throughput_result"  # `ddrobot throughput` of the paper's scenario
FAMILIES = ("minimum-jerk", "ruckig", "toppra")
DEFAULT_VARIANTS = ("conventional", "observer", "model-correction", "notch")
SHAPER_HZ = (10.0, 45.0)  # Hz: where the search puts a shaper (the mode 22 Hz ± 20 %, its 40 Hz partner)
DURATION_S = (0.85, 1.4)  # s: minimum-jerk durations searched
JERK = (5.0, 500.0)  # m/s³ (log)
SPEED = (0.5, 2.0)  # m/s: Ruckig's v_max (the bang-bang move peaks at 1.2 m/s)
FRACTION = (0.5, 1.0)  # of the allowed acceleration: a_max of ruckig and toppra
BASELINE_S = (0.8, 2.0)  # s: the bisection's bracket for the minimum-jerk duration
BISECTIONS = 12


@dataclass(frozen=True)
class ThroughputSpec:
    """What ``ddrobot throughput`` searches.

    Parameters
    ----------
    variants : tuple of str
        Feedback variants.
    trials : int
        Optuna trials per variant and profile family.
    mode_range : float
        Relative range of the mode, 0 ≤ r < 1: plants at f (1 − r), f, f (1 + r).
    seed : int
        Optuna's seed.
    families : tuple of str
        Profile families searched.
    """

    variants: tuple[str, ...] = DEFAULT_VARIANTS
    trials: int = 40
    mode_range: float = 0.2
    seed: int = 0
    families: tuple[str, ...] = FAMILIES
    shaper_hz: tuple[float, float] = field(default=SHAPER_HZ)

    def __post_init__(self) -> None:
        for v in self.variants:
            if v not in FEEDBACK_VARIANTS:
                raise InputError(
                    f"--variants: {v!r} is not allowed; use some of {', '.join(FEEDBACK_VARIANTS)}"
                )
        if not self.variants or len(set(self.variants)) != len(self.variants):
            raise InputError(f"--variants: {','.join(self.variants)!r} is not allowed; distinct variants")
        if not (isinstance(self.trials, int) and 1 <= self.trials <= 100_000):
            raise InputError(f"--trials: {self.trials!r} is not allowed; a whole number from 1 to 100000")
        if not (math.isfinite(self.mode_range) and 0 <= self.mode_range < 1):
            raise InputError(f"--mode-range: {self.mode_range!r} is not allowed; ≥ 0 and < 1 (a fraction)")
        for f in self.families:
            if f not in FAMILIES:
                raise InputError(f"--families: {f!r} is not allowed; use some of {', '.join(FAMILIES)}")


def wafers_per_hour(move_and_settle_s: float | None) -> float | None:
    """Wafers per hour of a pick-and-place cycle of two moves (out and back), each taking
    ``move_and_settle_s`` (s), with no other time in the cycle."""
    return None if move_and_settle_s is None or move_and_settle_s <= 0 else 3600.0 / (2 * move_and_settle_s)


def _check_base(base: dict[str, Any]) -> None:
    traj = base["trajectory"]
    if traj.get("kind") != "radial":
        raise InputError(
            f"trajectory.kind: {traj.get('kind')!r} is not allowed for ddrobot throughput; a radial move "
            "(the wafer handler's: the search bounds the wafer's acceleration along the line)"
        )
    if not base["plant"]["flex"]["enabled"] or base["plant"]["flex"]["stiffness"]:
        raise InputError(
            "plant.flex: ddrobot throughput needs plant.flex.enabled = true with the mode set by "
            "plant.flex.frequency_hz (stiffness = []), the mode whose range it covers"
        )


def allowed_acceleration(base: dict[str, Any]) -> float:
    """(1 − metrics.slip_margin) μ g, m/s²."""
    return (1.0 - base["metrics"]["slip_margin"]) * base["plant"]["wafer_friction"] * G


def mode_cases(base: dict[str, Any], mode_range: float) -> list[dict[str, Any]]:
    """Overrides of the three plants: the nominal mode, then × (1 − r) and × (1 + r)."""
    f = base["plant"]["flex"]["frequency_hz"]
    cases: list[dict[str, Any]] = [{}]
    if mode_range > 0:
        cases += [
            {"plant.flex.frequency_hz": f * (1 - mode_range)},
            {"plant.flex.frequency_hz": f * (1 + mode_range)},
        ]
    return cases


def _strip_profile(traj: dict[str, Any]) -> dict[str, Any]:
    """The trajectory table without profile keys (the search sets them afresh)."""
    from ddrobot.trajectory import _PROFILE_KEYS

    return {k: v for k, v in traj.items() if k not in _PROFILE_KEYS}


def scenario_of(base: dict[str, Any], variant: str, profile: dict[str, Any], case: dict[str, Any]) -> dict:
    """The resolved scenario of one run: ``base`` with ``variant``, the trajectory's profile keys
    replaced by ``profile`` and the case's overrides."""
    data = copy.deepcopy(base)
    data["trajectory"] = {**_strip_profile(data["trajectory"]), **profile}
    data["controller"]["feedback"] = variant
    return sc.resolve(data, case)


def evaluate(
    base: dict[str, Any],
    variant: str,
    profile: dict[str, Any],
    cases: list[dict[str, Any]],
    keep: bool = False,
) -> dict[str, Any]:
    """Simulate ``profile`` (trajectory keys) with ``variant`` in every case.

    Returns ``move_and_settle_s`` (the worst over the cases, s; None if a case never settles into
    the band or diverges), ``peak_acceleration`` (the worst, m/s²), ``violation`` (that minus the
    allowed acceleration, m/s²; > 0: slips), ``move_time_s`` and ``cases`` (per case: figures, and
    with ``keep`` the time series).
    """
    allowed = allowed_acceleration(base)
    per_case: list[dict[str, Any]] = []
    from ddrobot.simulation import simulate

    for case in cases:
        s = scenario_of(base, variant, profile, case)
        run = simulate(s)
        m, ts = run.metrics, run.timeseries
        t, distance, acc = ts["t"].to_numpy(), ts["wafer_distance"].to_numpy(), ts["wafer_acc"].to_numpy()
        figures = band_figures(t, distance, acc, s["plant"]["wafer_friction"], s["metrics"]["settle_band_m"],
                               s["metrics"]["slip_margin"])  # fmt: skip
        finite = bool(np.all(np.isfinite(acc)))
        record = {
            "frequency_hz": s["plant"]["flex"]["frequency_hz"],
            "move_and_settle_s": None if m["diverged"] else figures["band_move_and_settle_time_s"],
            "peak_acceleration": float(np.max(acc)) if finite else math.inf,
            "residual_vibration_m": m.get("residual_vibration_m"),
            "diverged": bool(m["diverged"]),
            "saturated": bool(m["saturated"]),
            "move_time_s": float(m["move_time_s"]),
        }
        if keep:
            record["series"] = {"t": t, "distance": distance, "acceleration": acc}
            record["scenario"] = s
        per_case.append(record)
    times = [c["move_and_settle_s"] for c in per_case]
    worst = None if any(v is None for v in times) else max(times)
    peak = max(c["peak_acceleration"] for c in per_case)
    return {
        "move_and_settle_s": worst,
        "peak_acceleration": peak,
        "violation": peak - allowed,
        "feasible": worst is not None and peak <= allowed,
        "move_time_s": per_case[0]["move_time_s"],
        "cases": per_case,
    }


def baseline(base: dict[str, Any], variant: str, cases: list[dict[str, Any]]) -> dict[str, Any]:
    """The shortest minimum-jerk move (duration to 1 ms by bisection) whose wafer stays within the
    allowed acceleration in every case, and its evaluation (``duration_s`` None if none in
    :data:`BASELINE_S` is)."""
    lo, hi = BASELINE_S

    def safe(duration: float) -> tuple[bool, dict[str, Any]]:
        result = evaluate(base, variant, {"profile": "minimum-jerk", "duration_s": duration}, cases)
        return result["peak_acceleration"] <= allowed_acceleration(base), result

    ok, result = safe(hi)
    if not ok:
        return {"duration_s": None, **result}
    best = result
    for _ in range(BISECTIONS):
        if hi - lo < 1e-3:
            break
        mid = round(0.5 * (lo + hi), 4)
        ok, result = safe(mid)
        if ok:
            hi, best = mid, result
        else:
            lo = mid
    return {"duration_s": hi, "profile": {"profile": "minimum-jerk", "duration_s": hi}, **best}


def _suggest(trial: Any, family: str, allowed: float, spec: ThroughputSpec) -> dict[str, Any]:
    """The trajectory keys of one trial of ``family``."""
    from ddrobot.shaping import SHAPERS

    profile: dict[str, Any] = {"profile": family}
    if family == "minimum-jerk":
        profile["duration_s"] = trial.suggest_float("duration_s", *DURATION_S)
    else:
        profile["a_max"] = trial.suggest_float("a_fraction", *FRACTION) * allowed
    if family == "ruckig":
        profile["v_max"] = trial.suggest_float("v_max", *SPEED)
        profile["j_max"] = trial.suggest_float("j_max", *JERK, log=True)
    shaper = trial.suggest_categorical("shaper", list(SHAPERS))
    if shaper != "none":
        profile["shaper"] = shaper
        profile["shaper_hz"] = trial.suggest_float("shaper_hz", *spec.shaper_hz)
    return profile


def _clean(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in ("series", "scenario")}


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    return {
        "move_and_settle_s": result["move_and_settle_s"],
        "move_time_s": result["move_time_s"],
        "peak_acceleration": result["peak_acceleration"],
        "feasible": result["feasible"],
        "cases": [_clean(c) for c in result["cases"]],
    }


def search(
    base: dict[str, Any], variant: str, spec: ThroughputSpec, cases: list[dict[str, Any]], bar: Any = None
) -> list[dict[str, Any]]:
    """Every trial of every family for ``variant``: its profile and :func:`evaluate`'s summary."""
    import optuna

    from ddrobot.tune import _quiet_optuna

    _quiet_optuna()
    allowed = allowed_acceleration(base)
    history: list[dict[str, Any]] = []
    for family in spec.families:
        seed = spec.seed + 1000 * FEEDBACK_VARIANTS.index(variant) + 100 * FAMILIES.index(family)
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, group=True)
        study = optuna.create_study(study_name=f"{variant}/{family}", sampler=sampler)
        for _ in range(spec.trials):
            trial = study.ask()
            profile = _suggest(trial, family, allowed, spec)
            try:
                result = _summary(evaluate(base, variant, profile, cases))
                error = None
            except InputError as exc:  # e.g. limits Ruckig cannot meet: an infeasible trial
                result = {"move_and_settle_s": None, "peak_acceleration": math.inf, "feasible": False,
                          "move_time_s": None, "cases": []}  # fmt: skip
                error = str(exc)
            time_s = result["move_and_settle_s"]
            violation = result["peak_acceleration"] - allowed
            undefined = time_s is None
            trial.set_constraint("slip", min(violation, 1e3) if math.isfinite(violation) else 1e3)
            trial.set_constraint("settles", 1.0 if undefined else -1.0)
            study.tell(trial, 10.0 if undefined else time_s)
            history.append({"variant": variant, "family": family, "trial": trial.number, "profile": profile,
                            "error": error, **result})  # fmt: skip
            if bar is not None:
                bar.update(1)
    return history


def _best(history: list[dict[str, Any]], **where: Any) -> dict[str, Any] | None:
    rows = [h for h in history if h["feasible"] and all(_group(h, k) == v for k, v in where.items())]
    return min(rows, key=lambda h: h["move_and_settle_s"]) if rows else None


def _group(row: dict[str, Any], key: str) -> Any:
    if key == "family":
        return row["family"]
    if key == "shaped":
        return row["profile"].get("shaper", "none") != "none"
    raise KeyError(key)


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def execute(
    scenario_path: str | os.PathLike[str] | None,
    out: str | os.PathLike[str],
    spec: ThroughputSpec | None = None,
    overrides: list[str] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the search (module docstring) and write the output folder; returns throughput.json's data."""
    from ddrobot.atomic import atomic_write_text, check_folder, writing

    spec = spec or ThroughputSpec()
    base = sc.load(scenario_path, overrides or [])
    _check_base(base)
    check_folder(out)
    cases = mode_cases(base, spec.mode_range)
    total = len(spec.variants) * (len(spec.families) * spec.trials)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="trial", desc="throughput", leave=False)
    variants: dict[str, Any] = {}
    plots: dict[str, Any] = {}
    try:
        for variant in spec.variants:
            reference = baseline(base, variant, cases)
            history = search(base, variant, spec, cases, bar)
            best = _best(history)
            entry: dict[str, Any] = {
                "baseline": {"duration_s": reference["duration_s"], **_summary(reference),
                             "wafers_per_hour": wafers_per_hour(reference["move_and_settle_s"])},
                "best": None,
                "by_family": {},
                "trials": len(history),
                "feasible_trials": sum(h["feasible"] for h in history),
            }  # fmt: skip
            for family in spec.families:
                entry["by_family"][family] = {
                    "unshaped": _row(_best(history, family=family, shaped=False)),
                    "shaped": _row(_best(history, family=family, shaped=True)),
                }
            if best is not None:
                final = evaluate(base, variant, best["profile"], cases, keep=True)
                entry["best"] = {
                    "profile": best["profile"], **_summary(final),
                    "wafers_per_hour": wafers_per_hour(final["move_and_settle_s"]),
                    "ratio_to_baseline": _ratio(final["move_and_settle_s"], reference["move_and_settle_s"]),
                }  # fmt: skip
                ref_run = None
                if reference["duration_s"] is not None:
                    ref_run = evaluate(base, variant, reference["profile"], cases[:1], keep=True)
                plots[variant] = (final, ref_run)
            entry["history"] = [{k: v for k, v in h.items() if k != "cases"} for h in history]
            variants[variant] = entry
    finally:
        if bar is not None:
            bar.close()
    data = {
        "schema": SCHEMA,
        "scenario": scenario_path and str(scenario_path),
        "settle_band_m": base["metrics"]["settle_band_m"],
        "slip_margin": base["metrics"]["slip_margin"],
        "wafer_friction": base["plant"]["wafer_friction"],
        "allowed_acceleration": allowed_acceleration(base),
        "mode_hz": [sc.resolve(base, c)["plant"]["flex"]["frequency_hz"] for c in cases],
        "mode_range": spec.mode_range,
        "floor_s": bang_bang_floor(base),
        "trials_per_family": spec.trials,
        "families": list(spec.families),
        "seed": spec.seed,
        "variants": variants,
    }  # fmt: skip
    with writing(out):
        folder = Path(out)
        for variant, (final, ref) in plots.items():
            scenario = final["cases"][0]["scenario"]
            atomic_write_text(folder / f"{variant}.toml", _scenario_text(scenario, variants[variant]))
            _plot(folder / f"{variant}.png", variant, final, ref, base)
        atomic_write_text(folder / "throughput.json", json.dumps(_plain(data), indent=2) + "\n")
    return data


def _row(row: dict[str, Any] | None) -> dict[str, Any] | None:
    if row is None:
        return None
    return {"profile": row["profile"], "move_and_settle_s": row["move_and_settle_s"],
            "move_time_s": row["move_time_s"], "peak_acceleration": row["peak_acceleration"]}  # fmt: skip


def bang_bang_floor(base: dict[str, Any]) -> float:
    """The fastest rest-to-rest move of the radial stroke at the allowed acceleration, s: 2 √(D / a)."""
    traj = base["trajectory"]
    return 2.0 * math.sqrt(abs(traj["r_end"] - traj["r_start"]) / allowed_acceleration(base))


def _scenario_text(scenario: dict[str, Any], entry: dict[str, Any]) -> str:
    best = entry["best"]
    band = 1e6 * scenario["metrics"]["settle_band_m"]
    head = (
        f"# ddrobot throughput: the fastest safe move of {scenario['controller']['feedback']}: move and "
        f"settle into {band:g} µm in {best['move_and_settle_s']:.4f} s (worst of the mode's range), "
        f"peak wafer acceleration {best['peak_acceleration']:.4f} m/s²\n"
    )
    return head + sc.to_toml(scenario)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    return value


def _plot(
    path: Path, variant: str, final: dict[str, Any], ref: dict[str, Any] | None, base: dict[str, Any]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ddrobot.atomic import atomic_write

    band = base["metrics"]["settle_band_m"]
    mu_g = base["plant"]["wafer_friction"] * G
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for case in final["cases"]:
        series = case["series"]
        label = f"best, mode {case['frequency_hz']:.3g} Hz"
        top.semilogy(series["t"], np.maximum(series["distance"], 1e-9), lw=1, label=label)
        bottom.plot(series["t"], series["acceleration"], lw=1, label=label)
    if ref is not None:
        series = ref["cases"][0]["series"]
        top.semilogy(
            series["t"], np.maximum(series["distance"], 1e-9), "k:", lw=1, label="minimum jerk, no slip"
        )
        bottom.plot(series["t"], series["acceleration"], "k:", lw=1, label="minimum jerk, no slip")
    top.axhline(band, color="r", ls="--", lw=0.8, label=f"band {1e6 * band:g} µm")
    ms = final["move_and_settle_s"]
    if ms is not None:
        top.axvline(ms, color="r", lw=0.6)
    top.set_ylabel("wafer distance to target [m]")
    top.set_ylim(1e-7, 1.0)
    top.legend(fontsize=7)
    top.set_title(f"{variant}: move and settle {ms:.3f} s (worst over the mode's range)" if ms else variant)
    bottom.axhline(mu_g, color="r", lw=0.8, label="μ g")
    bottom.axhline(allowed_acceleration(base), color="r", ls="--", lw=0.8, label="(1 − margin) μ g")
    bottom.set_ylabel("wafer acceleration [m/s²]")
    bottom.set_xlabel("t [s]")
    bottom.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    plt.close(fig)


def read_throughput(folder: str | os.PathLike[str] = SHIPPED_RESULT) -> dict[str, Any]:
    """A throughput folder's ``throughput.json`` (InputError if missing or of another schema)."""
    path = Path(folder) / "throughput.json"
    if not path.is_file():
        raise InputError(f"throughput result: {str(path)!r} does not exist; run ddrobot throughput")
    data = json.loads(path.read_text())
    if data.get("schema") != SCHEMA:
        raise InputError(f"throughput result: {str(path)!r} is not a {SCHEMA} file")
    return data


def report_lines(data: dict[str, Any]) -> str:
    """The command's summary on stdout: per variant the fastest safe move against the baseline."""
    lines = [f"band {1e6 * data['settle_band_m']:g} µm, allowed {data['allowed_acceleration']:.4f} m/s², "
             f"floor {data['floor_s']:.3f} s (bang-bang)"]  # fmt: skip
    for variant, entry in data["variants"].items():
        ref, best = entry["baseline"], entry["best"]
        ref_text = (
            "no safe minimum-jerk move"
            if ref["duration_s"] is None
            else (
                f"minimum jerk {ref['duration_s']:.3f} s -> {ref['move_and_settle_s'] or float('nan'):.3f} s"
            )
        )
        if best is None:
            lines.append(f"{variant:17s} {ref_text}; no safe move found")
            continue
        profile = best["profile"]
        shaper = profile.get("shaper", "none")
        ratio = best["ratio_to_baseline"]
        lines.append(
            f"{variant:17s} {ref_text}; best {profile['profile']}+{shaper} move {best['move_time_s']:.3f} s, "
            f"move and settle {best['move_and_settle_s']:.3f} s"
            + (f" ({ratio:.3f} x)" if ratio is not None else "")
            + f", {best['wafers_per_hour']:.0f} wafers/h"
        )
    return "\n".join(lines)


REPORTED = ("model-correction", "conventional", "notch")  # the reproduction's throughput rows
TARGET_RATIO = 0.80  # issue 30: model correction's best move and settle ≤ 0.80 × the baseline's


def throughput_summary(
    base: dict[str, Any], folder: str | os.PathLike[str] = SHIPPED_RESULT, mode_range: float | None = None
) -> dict[str, Any] | None:
    """The reproduction's throughput rows, computed here: per controller of :data:`REPORTED` the
    shortest minimum-jerk move that does not slip (bisection) and the fastest safe move a
    ``ddrobot throughput`` search found (read from ``folder``), both simulated now in the three
    plants of the mode's range; None if there is no result in ``folder``."""
    try:
        data = read_throughput(folder)
    except InputError:
        return None
    rng = data["mode_range"] if mode_range is None else mode_range
    cases = mode_cases(base, rng)
    rows: dict[str, Any] = {}
    for variant in REPORTED:
        entry = data["variants"].get(variant)
        reference = baseline(base, variant, cases)
        row: dict[str, Any] = {
            "baseline_duration_s": reference["duration_s"],
            "baseline_move_and_settle_s": reference["move_and_settle_s"],
            "baseline_peak_acceleration": reference["peak_acceleration"],
            "best": None,
        }
        if entry is not None and entry["best"] is not None:
            profile = entry["best"]["profile"]
            final = evaluate(base, variant, profile, cases)
            row["best"] = {
                "profile": profile,
                "move_time_s": final["move_time_s"],
                "move_and_settle_s": final["move_and_settle_s"],
                "peak_acceleration": final["peak_acceleration"],
                "feasible": final["feasible"],
                "wafers_per_hour": wafers_per_hour(final["move_and_settle_s"]),
                "ratio_to_baseline": _ratio(final["move_and_settle_s"], reference["move_and_settle_s"]),
                "by_family": entry["by_family"],
            }
        rows[variant] = row
    return {
        "source": str(folder),
        "settle_band_m": base["metrics"]["settle_band_m"],
        "allowed_acceleration": allowed_acceleration(base),
        "mode_hz": [sc.resolve(base, c)["plant"]["flex"]["frequency_hz"] for c in cases],
        "floor_s": bang_bang_floor(base),
        "target_ratio": TARGET_RATIO,
        "variants": rows,
    }


def throughput_headline(summary: dict[str, Any] | None) -> list[str]:
    """The report's throughput sentence, from :func:`throughput_summary`'s numbers."""
    if not summary or "model-correction" not in summary["variants"]:
        return []
    row = summary["variants"]["model-correction"]
    best, ref = row["best"], row["baseline_move_and_settle_s"]
    if best is None or best["move_and_settle_s"] is None or ref is None:
        return ["Throughput: no safe move of model correction was found."]
    ratio = best["ratio_to_baseline"]
    met = "meets" if best["feasible"] and ratio <= summary["target_ratio"] else "misses"
    return [
        f"Throughput: model correction's fastest safe move ({best['profile']['profile']}, shaper "
        f"{best['profile'].get('shaper', 'none')}) moves and settles into "
        f"{1e6 * summary['settle_band_m']:g} µm in {best['move_and_settle_s']:.3f} s (worst of the mode at "
        f"{', '.join(f'{f:.3g}' for f in summary['mode_hz'])} Hz), {ratio:.3f} × the {ref:.3f} s of the "
        f"shortest minimum-jerk move that does not slip ({row['baseline_duration_s']:.3f} s long); it "
        f"{met} the target of ≤ {summary['target_ratio']:.2f} ×; the bang-bang floor of the move alone is "
        f"{summary['floor_s']:.3f} s."
    ]
