"""``ddrobot reproduce``: the paper's experiment, every feedback variant, claims, figures, report.

The claims (DESIGN §5) are computed from the variants' metrics by :func:`evaluate_claims`, the
same function the report uses on ``metrics.json``, so the report can never disagree with the data.
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

from ddrobot import scenario as sc
from ddrobot.results import write_json
from ddrobot.runner import Job, run_jobs

VARIANTS = ("model-correction", "conventional", "observer", "raw", "notch")
THRESHOLDS = {"tracking_rms": 10.0, "tracking_peak": 5.0, "synthetic_ratio": 0.75, "raw_vibration": 10.0}
ROBUST_PAYLOADS = (0.0, 0.058, 0.5)  # kg, unknown to the controller
ROBUST_FLEX_HZ = (15.0, 22.0, 35.0)
WAFER_DISK_RADIUS = 0.1  # m: a payload's inertia is that of a 200 mm disk of its mass
ROTATIONAL = {"kind": "rotational", "radius": 0.45, "direction_start": 0.0, "direction_end": math.pi / 2}
# Earlier searches put both baselines' optimum on the grid's edge (PD 12 Hz of {4, 8, 12}, then
# PD 20 and 24 Hz of {8, ..., 20} and {12, ..., 24}; cutoff 60 and 80 Hz of {15, 30, 60} and
# {40, 60, 80}); a probe at PD 28 Hz, cutoff 60 Hz, was worse than 24 Hz and PD 40 Hz or cutoff
# 120 Hz saturated. This grid brackets the optimum; DOB 0 (off) is its natural lower edge.
FAIR_GRID = {
    "controller.pd.bandwidth_hz": [16.0, 20.0, 24.0, 28.0],
    "controller.dob.bandwidth_hz": [0.0, 2.5],
    "controller.filter.cutoff_hz": [40.0, 60.0, 80.0, 100.0],
}


def _ratio(num: list[float], den: list[float]) -> list[float | None]:
    return [n / d if d > 0 else None for n, d in zip(num, den, strict=True)]


def _holds(values: list[float | None], threshold: float, above: bool) -> bool:
    return all(v is not None and (v >= threshold if above else v < threshold) for v in values)


def _synthetic_ratio(errors: dict[str, list[float]]) -> list[float | None]:
    best_other = [min(f, o) for f, o in zip(errors["filtered"], errors["observed"], strict=True)]
    return _ratio(errors["synthetic"], best_other)


def evaluate_claims(
    conventional: dict[str, Any], correction: dict[str, Any], raw: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The paper's claims from two (or three) runs' metrics.

    ``tracking_improvement``: conventional / model-correction RMS and peak tracking error per motor
    (≥ 10 and ≥ 5). ``synthetic_vs_best_other``: synthetic RMS velocity error over the smaller of
    the filtered and observed ones, in the model-correction run (< 0.75), against the true rotor
    velocity and (``_rigid``) against its rigid-body part. With ``raw``: raw velocity
    feedback vibrates (RMS tracking error ≥ 10× model correction) or diverges; the conventional
    loop is stable.
    """
    rms = _ratio(conventional["tracking_error_rms"], correction["tracking_error_rms"])
    peak = _ratio(conventional["tracking_error_peak"], correction["tracking_error_peak"])
    synthetic, synthetic_rigid = (
        _synthetic_ratio(correction[key]) for key in ("velocity_error_rms", "velocity_error_rms_rigid")
    )
    stable = not (conventional["diverged"] or correction["diverged"])
    claims: dict[str, Any] = {
        "tracking_improvement": {
            "rms": rms,
            "peak": peak,
            "rms_threshold": THRESHOLDS["tracking_rms"],
            "peak_threshold": THRESHOLDS["tracking_peak"],
            "holds": stable and _holds(rms, THRESHOLDS["tracking_rms"], True),
            "peak_holds": stable and _holds(peak, THRESHOLDS["tracking_peak"], True),
        },
        "synthetic_vs_best_other": {
            "value": synthetic,
            "threshold": THRESHOLDS["synthetic_ratio"],
            "holds": not correction["diverged"] and _holds(synthetic, THRESHOLDS["synthetic_ratio"], False),
        },
        "synthetic_vs_best_other_rigid": {
            "value": synthetic_rigid,
            "threshold": THRESHOLDS["synthetic_ratio"],
            "reference": "rotor velocity low-passed at 100 Hz (zero phase): the rigid-body part",
            "holds": not correction["diverged"]
            and _holds(synthetic_rigid, THRESHOLDS["synthetic_ratio"], False),
        },
        "conventional_stable": {"holds": not conventional["diverged"]},
    }
    if raw is not None:
        vib = _ratio(raw["tracking_error_rms"], correction["tracking_error_rms"])
        claims["raw_vibrates"] = {
            "diverged": raw["diverged"],
            "rms_vs_model_correction": vib,
            "threshold": THRESHOLDS["raw_vibration"],
            "holds": raw["diverged"] or _holds(vib, THRESHOLDS["raw_vibration"], True),
        }
    return claims


def _payload_overrides(mass: float) -> dict[str, Any]:
    return {"plant.payload.mass": mass, "plant.payload.inertia": 0.5 * mass * WAFER_DISK_RADIUS**2}


def _pair(name: str, base: dict[str, Any], overrides: dict[str, Any]) -> list[Job]:
    return [
        Job(f"{name}|{fb}", sc.resolve(base, {**overrides, "controller.feedback": fb}))
        for fb in ("conventional", "model-correction")
    ]


def robustness_jobs(base: dict[str, Any]) -> tuple[list[Job], list[dict[str, Any]]]:
    """Conventional and model-correction runs on the payload × mode grid and a rotational move."""
    rows, jobs = [], []
    for mass, hz in itertools.product(ROBUST_PAYLOADS, ROBUST_FLEX_HZ):
        name = f"payload {mass:g} kg, mode {hz:g} Hz"
        rows.append({"name": name, "payload_kg": mass, "flex_hz": hz, "move": "radial 0.2 → 0.7 m"})
        jobs += _pair(name, base, {**_payload_overrides(mass), "plant.flex.frequency_hz": hz})
    name = "rotational 90° at r = 0.45 m"
    rows.append(
        {
            "name": name,
            "payload_kg": base["plant"]["payload"]["mass"],
            "flex_hz": base["plant"]["flex"]["frequency_hz"],
            "move": name,
        }
    )
    trajectory = {
        **ROTATIONAL,
        "profile": base["trajectory"]["profile"],
        "duration_s": base["trajectory"]["duration_s"],
        "settle_s": base["trajectory"]["settle_s"],
    }
    jobs += _pair(name, {**base, "trajectory": trajectory}, {})
    return jobs, rows


def fair_jobs(base: dict[str, Any]) -> list[Job]:
    """The grid search giving the conventional and notch loops their own best gains and filter."""
    keys = list(FAIR_GRID)
    return [
        Job(
            f"{fb}|" + ",".join(f"{v:g}" for v in values),
            sc.resolve(
                base,
                {
                    **dict(zip(keys, values, strict=True)),
                    "controller.feedback": fb,
                    "sim.stop_on_saturation": True,
                },
            ),
        )
        for fb in ("conventional", "notch")
        for values in itertools.product(*FAIR_GRID.values())
    ]


def _worst(metrics: dict[str, Any]) -> float:
    return max(metrics["tracking_error_rms"])


def fair_comparison(results: dict[str, dict[str, Any]], correction: dict[str, Any]) -> dict[str, Any]:
    """Best grid point per variant (lowest worst-motor RMS error, not diverged, not saturated)."""
    out: dict[str, Any] = {
        "grid": FAIR_GRID,
        "objective": "max over motors of tracking_error_rms",
        "model_correction_worst_rms": _worst(correction),
    }
    keys = list(FAIR_GRID)
    for variant in ("conventional", "notch"):
        admissible = {
            name: m for name, m in results.items()
            if name.startswith(f"{variant}|") and not m["diverged"] and not m["saturated"]
        }  # fmt: skip
        if not admissible:
            out[variant] = {"best": None, "ratio": None, "admissible": 0}
            continue
        name = min(admissible, key=lambda n: _worst(admissible[n]))
        values = [float(v) for v in name.split("|", 1)[1].split(",")]
        best = admissible[name]
        on_edge = [
            k for k, v in zip(keys, values, strict=True)
            if v in (FAIR_GRID[k][0], FAIR_GRID[k][-1]) and v > 0  # 0 = off: a natural edge
        ]  # fmt: skip
        out[variant] = {
            "best": dict(zip(keys, values, strict=True)),
            "best_on_grid_edge": on_edge,
            "tracking_error_rms": best["tracking_error_rms"],
            "worst_rms": _worst(best),
            "ratio": _worst(best) / _worst(correction),
            "admissible": len(admissible),
        }
    return out


def reproduce(
    out: str | Path = "out/paper", workers: int | None = None, progress: bool = True, quick: bool = False
) -> Path:
    """Run the paper's experiment and write figures, metrics.json and report.html into ``out``.

    ``quick`` skips the robustness grid and the fair-comparison search (tests use it).
    """
    from ddrobot.analysis import closed_loop_poles, pole_summary
    from ddrobot.figures import write_figures
    from ddrobot.playback import write_html
    from ddrobot.report import write_report

    t0 = time.perf_counter()
    folder = Path(out)
    base = sc.load(sc.PAPER_SCENARIO)
    main = [Job(v, sc.resolve(base, {"controller.feedback": v}), folder / v) for v in VARIANTS]
    robust, rows = ([], []) if quick else robustness_jobs(base)
    fair = [] if quick else fair_jobs(base)
    results = run_jobs(main + robust + fair, workers, progress, desc="reproduce")
    variants = {v: results[v] for v in VARIANTS}
    claims = evaluate_claims(variants["conventional"], variants["model-correction"], variants["raw"])
    for row in rows:
        row["conventional"] = results[f"{row['name']}|conventional"]
        row["model-correction"] = results[f"{row['name']}|model-correction"]
    fair_result = (
        None
        if quick
        else fair_comparison({j.name: results[j.name] for j in fair}, variants["model-correction"])
    )
    loops = {v: pole_summary(closed_loop_poles(sc.resolve(base, {"controller.feedback": v})),
                             1.0 / base["controller"]["rate_hz"]) for v in VARIANTS}  # fmt: skip
    figures = write_figures(folder, VARIANTS)
    write_html([folder / "model-correction", folder / "conventional"], folder / "playback.html")
    metrics = {
        "schema": "ddrobot.reproduce/1",
        "scenario": str(sc.PAPER_SCENARIO),
        "variants": variants,
        "claims": claims,
        "robustness": rows,
        "fair_comparison": fair_result,
        "loop_stability": loops,
        "figures": figures,
        "runs": len(results),
        "wall_time_s": time.perf_counter() - t0,
    }
    write_json(folder / "metrics.json", metrics)
    return write_report(folder)
