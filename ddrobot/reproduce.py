"""``ddrobot reproduce``: the paper's experiment, every feedback variant, claims, figures, report.

The claims (docs/experiment.md) are computed from the variants' metrics by
:func:`ddrobot.claims.evaluate_claims`, the same function the report uses on ``metrics.json``, so
the report can never disagree with the data. Beside the paper's protocol (the same gains and
filter for every loop) the job runs a robustness grid, a fair comparison (every loop at its own
best stable tuning, stability judged on the linearized closed loop) and load-disturbance
experiments, and computes the estimators' frequency response under the model error.
"""

from __future__ import annotations

import itertools
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot import scenario as sc
from ddrobot.analysis import (
    closed_loop_poles,
    estimator_error_summary,
    estimator_response,
    loop_analysis,
    pole_summary,
    write_estimator_figure,
)
from ddrobot.atomic import atomic_write
from ddrobot.claims import THRESHOLDS, evaluate_claims, headline, study_headline
from ddrobot.errors import InputError
from ddrobot.metrics import disturbance_response
from ddrobot.report import write_report
from ddrobot.results import read_timeseries, write_json
from ddrobot.runner import Job, run_jobs

__all__ = [
    "PROTOCOLS",
    "READINGS",
    "THRESHOLDS",
    "VARIANTS",
    "evaluate_claims",
    "fair_comparison",
    "reproduce",
    "robust_tuning_summary",
    "robustness_jobs",
    "combination_of",
    "study_base",
    "study_jobs",
    "study_summary",
]

VARIANTS = ("model-correction", "conventional", "observer", "raw", "notch")
ROBUST_PAYLOADS = (0.0, 0.058, 0.5)  # kg, unknown to the controller
ROBUST_FLEX_HZ = (15.0, 22.0, 35.0)
WAFER_DISK_RADIUS = 0.1  # m: a payload's inertia is that of a 200 mm disk of its mass
ROTATIONAL = {"kind": "rotational", "radius": 0.45, "direction_start": 0.0, "direction_end": math.pi / 2}
# Earlier searches put both baselines' optimum on the grid's edge (PD 12 Hz of {4, 8, 12}, then
# PD 20 and 24 Hz of {8, ..., 20} and {12, ..., 24}; cutoff 60 and 80 Hz of {15, 30, 60} and
# {40, 60, 80}); under the drive reading a probe at PD 28 Hz, cutoff 60 Hz, was worse than 24 Hz
# and PD 40 Hz or cutoff 120 Hz saturated. The distal reading has no 330 Hz resonance and puts the
# optimum higher (PD 28 Hz, cutoff 100 Hz on a grid that ended there), so the grid reaches PD 40 Hz
# and cutoff 200 Hz; DOB 0 (off) is its natural lower edge.
FAIR_GRID = {
    "controller.pd.bandwidth_hz": [16.0, 20.0, 24.0, 28.0, 32.0, 40.0],
    "controller.dob.bandwidth_hz": [0.0, 2.5],
    "controller.filter.cutoff_hz": [40.0, 60.0, 80.0, 100.0, 140.0, 200.0],
}
# Model correction's own grid, for the best-vs-best comparison: a search over PD 8–32 Hz, DOB
# 0–20 Hz and cutoff 10–60 Hz found a flat optimum near PD 20–24 Hz, DOB 5–15 Hz, cutoff 20–40 Hz
# (observer at its 40 Hz default) under the drive reading; the distal reading and the compliance
# feedforward moved it to the edges of that box, so the grid is one step wider on each.
FAIR_GRID_MODEL_CORRECTION = {
    "controller.pd.bandwidth_hz": [16.0, 20.0, 24.0, 28.0, 32.0],
    "controller.dob.bandwidth_hz": [5.0, 10.0, 15.0, 20.0],
    "controller.filter.cutoff_hz": [20.0, 30.0, 40.0, 60.0],
}
FAIR_GRIDS = {"conventional": FAIR_GRID, "notch": FAIR_GRID, "model-correction": FAIR_GRID_MODEL_CORRECTION}
# Load-torque variation, which the paper names among the disturbances without giving values: the
# magnitudes and frequencies here are ASSUMED (a step of about a third of the move's peak torque,
# in the middle of the move; sines inside the 8 Hz servo band and near the 22 Hz structural mode).
LOAD_EXPERIMENTS = {
    "step": {"plant.disturbance.load_torque": 1.0, "plant.disturbance.start_s": 0.5},
    "sine-5hz": {
        "plant.disturbance.sine_amplitude": 0.5,
        "plant.disturbance.sine_frequency_hz": 5.0,
        "plant.disturbance.start_s": 0.0,
    },
    "sine-20hz": {
        "plant.disturbance.sine_amplitude": 0.5,
        "plant.disturbance.sine_frequency_hz": 20.0,
        "plant.disturbance.start_s": 0.0,
    },
}
LOAD_FOLDER = "load"


def _payload_overrides(mass: float) -> dict[str, Any]:
    return {"plant.payload.mass": mass, "plant.payload.inertia": 0.5 * mass * WAFER_DISK_RADIUS**2}


def _pair(name: str, base: dict[str, Any], overrides: dict[str, Any]) -> list[Job]:
    return [
        Job(f"{name}|{fb}", sc.resolve(base, {**overrides, "controller.feedback": fb}))
        for fb in ("conventional", "model-correction")
    ]


def _move_label(trajectory: dict[str, Any]) -> str:
    if trajectory["kind"] == "radial":
        return f"radial {trajectory['r_start']:g} → {trajectory['r_end']:g} m"
    sweep = math.degrees(trajectory["direction_end"] - trajectory["direction_start"])
    return f"{trajectory['kind']} {sweep:g}° at r = {trajectory['radius']:g} m"


def robustness_jobs(base: dict[str, Any]) -> tuple[list[Job], list[dict[str, Any]]]:
    """Conventional and model-correction runs on the payload × mode grid and a rotational move."""
    rows, jobs = [], []
    move = _move_label(base["trajectory"])
    for mass, hz in itertools.product(ROBUST_PAYLOADS, ROBUST_FLEX_HZ):
        name = f"payload {mass:g} kg, mode {hz:g} Hz"
        rows.append({"name": name, "payload_kg": mass, "flex_hz": hz, "move": move})
        jobs += _pair(name, base, {**_payload_overrides(mass), "plant.flex.frequency_hz": hz})
    trajectory = {
        **ROTATIONAL,
        "profile": base["trajectory"]["profile"],
        "duration_s": base["trajectory"]["duration_s"],
        "settle_s": base["trajectory"]["settle_s"],
    }
    name = _move_label(trajectory)
    rows.append(
        {
            "name": name,
            "payload_kg": base["plant"]["payload"]["mass"],
            "flex_hz": base["plant"]["flex"]["frequency_hz"],
            "move": name,
        }
    )
    jobs += _pair(name, {**base, "trajectory": trajectory}, {})
    return jobs, rows


def _grid_name(variant: str, values: tuple[float, ...]) -> str:
    return f"{variant}|" + ",".join(f"{v:g}" for v in values)


def fair_jobs(base: dict[str, Any]) -> list[Job]:
    """The grid searches giving every loop (conventional, notch, model correction) its own best
    gains and filter (:data:`FAIR_GRIDS`); a run stops at its first clipped torque."""
    return [
        Job(
            _grid_name(fb, values),
            sc.resolve(
                base,
                {
                    **dict(zip(grid, values, strict=True)),
                    "controller.feedback": fb,
                    "sim.stop_on_saturation": True,
                },
            ),
        )
        for fb, grid in FAIR_GRIDS.items()
        for values in itertools.product(*grid.values())
    ]


def _worst(metrics: dict[str, Any]) -> float:
    return max(metrics["tracking_error_rms"])


def _grid_values(name: str) -> list[float]:
    return [float(v) for v in name.split("|", 1)[1].split(",")]


def _on_edge(grid: dict[str, list[float]], values: list[float]) -> list[str]:
    return [
        k for k, v in zip(grid, values, strict=True)
        if v in (grid[k][0], grid[k][-1]) and v > 0  # 0 = off: a natural edge
    ]  # fmt: skip


def fair_comparison(
    results: dict[str, dict[str, Any]],
    correction: dict[str, Any],
    linear: dict[str, dict[str, Any]] | None = None,
    protocol: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Best grid point per variant: the lowest worst-motor RMS error among runs that neither diverge
    nor saturate and (with ``linear``, pole summaries by run name) whose linearized loop is stable.

    ``ratio``: a tuned baseline over model correction at its defaults; ``ratio_best_vs_best``:
    over model correction at its own best grid point (when the results hold its grid);
    ``wafer_ratio_best_vs_best``: the same tunings' wafer RMS error ratio. ``best_for_wafer``: the
    admissible grid point with the lowest wafer RMS error instead (``wafer_ratio_best_for_wafer``).
    ``protocol``: the conventional run at the shared defaults, giving ``protocol_ratio``, the
    paper-protocol figure to set beside them.
    """
    out: dict[str, Any] = {
        "grid": FAIR_GRID,
        "grids": FAIR_GRIDS,
        "objective": "max over motors of tracking_error_rms",
        "admissible": "neither diverged nor saturated, linearized closed loop stable (max |z| < 1)",
        "model_correction_worst_rms": _worst(correction),
        "protocol_ratio": None if protocol is None else _worst(protocol) / _worst(correction),
    }
    for variant, grid in FAIR_GRIDS.items():
        keys = list(grid)
        simulated = {
            name: m for name, m in results.items()
            if name.startswith(f"{variant}|") and not m["diverged"] and not m["saturated"]
        }  # fmt: skip
        unstable = [n for n in simulated if linear is not None and n in linear and not linear[n]["stable"]]
        admissible = {n: m for n, m in simulated.items() if n not in unstable}
        if not admissible:
            out[variant] = {"best": None, "ratio": None, "admissible": 0, "linearly_unstable": len(unstable)}
            continue
        name = min(admissible, key=lambda n: _worst(admissible[n]))
        values = _grid_values(name)
        best = admissible[name]
        on_edge = _on_edge(grid, values)
        wafer_name = min(admissible, key=lambda n: admissible[n].get("wafer_error_rms_m") or math.inf)
        wafer_values = _grid_values(wafer_name)
        out[variant] = {
            "best": dict(zip(keys, values, strict=True)),
            "best_on_grid_edge": on_edge,
            "tracking_error_rms": best["tracking_error_rms"],
            "worst_rms": _worst(best),
            "wafer_error_rms_m": best.get("wafer_error_rms_m"),
            "spectral_radius": None
            if linear is None or name not in linear
            else linear[name]["spectral_radius"],
            "ratio": _worst(best) / _worst(correction),
            "admissible": len(admissible),
            "linearly_unstable": len(unstable),
            "best_for_wafer": {
                "best": dict(zip(keys, wafer_values, strict=True)),
                "best_on_grid_edge": _on_edge(grid, wafer_values),
                "wafer_error_rms_m": admissible[wafer_name].get("wafer_error_rms_m"),
                "tracking_error_rms": admissible[wafer_name]["tracking_error_rms"],
            },
        }
    mc = out["model-correction"]
    for variant in ("conventional", "notch"):
        entry = out[variant]
        if mc["best"] is None or entry["best"] is None:
            continue
        entry["ratio_best_vs_best"] = entry["worst_rms"] / mc["worst_rms"]
        if entry["wafer_error_rms_m"] and mc["wafer_error_rms_m"]:
            entry["wafer_ratio_best_vs_best"] = entry["wafer_error_rms_m"] / mc["wafer_error_rms_m"]
        own, theirs = entry["best_for_wafer"]["wafer_error_rms_m"], mc["best_for_wafer"]["wafer_error_rms_m"]
        if own and theirs:
            entry["wafer_ratio_best_for_wafer"] = own / theirs
    return out


def load_jobs(base: dict[str, Any], folder: Path) -> list[Job]:
    """Every variant under each load-torque experiment of :data:`LOAD_EXPERIMENTS`."""
    return [
        Job(
            f"load:{name}|{v}",
            sc.resolve(base, {**overrides, "controller.feedback": v}),
            folder / LOAD_FOLDER / name / v,
        )
        for name, overrides in LOAD_EXPERIMENTS.items()
        for v in VARIANTS
    ]


def _wafer(frame: Any) -> np.ndarray:
    return np.column_stack([frame["wafer_x"].to_numpy(), frame["wafer_y"].to_numpy()])


def load_disturbance(folder: Path, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Peak and RMS wafer deviation from each variant's undisturbed run, and the time to recover
    into 0.1 mm after a step (a sustained sine has none)."""
    undisturbed = {v: read_timeseries(folder / v) for v in VARIANTS}
    experiments: dict[str, Any] = {}
    for name, overrides in LOAD_EXPERIMENTS.items():
        start = overrides.get("plant.disturbance.start_s", 0.0)
        sustained = bool(np.any(overrides.get("plant.disturbance.sine_amplitude", 0.0)))
        runs = {}
        for v in VARIANTS:
            frame = read_timeseries(folder / LOAD_FOLDER / name / v)
            base = undisturbed[v]
            t = base["t"].to_numpy()
            metrics = results[f"load:{name}|{v}"]
            response = disturbance_response(t, _wafer(frame), _wafer(base), start)
            if sustained:
                response["recovery_time_s"] = None  # a sine never ends: nothing to recover from
            runs[v] = {
                **response,
                "diverged": metrics["diverged"],
                "wafer_error_peak_m": metrics["wafer_error_peak_m"],
                "tracking_error_peak": metrics["tracking_error_peak"],
            }
        experiments[name] = {
            "overrides": overrides,
            "folder": f"{LOAD_FOLDER}/{name}",
            "sustained": sustained,
            "variants": runs,
        }
    return {
        "deviation": "distance of the wafer to where the same variant's undisturbed run puts it (same noise)",
        "experiments": experiments,
    }


def robust_tuning_summary(folder: str | Path | None = None) -> dict[str, Any] | None:
    """The robustly tuned comparison read from a ``ddrobot tune`` result (default: the shipped
    tuning of experiments/robust_tuning.toml), or None if there is none.

    ``variants``: per feedback variant its tuned worst-case (or mean) ``objective``, the smallest
    phase margin (deg) and largest Ms (dB) over the cases, ``feasible`` / ``trials`` and ``params``;
    ``best_other``: the variant other than model correction with the best objective; ``ratio``: its
    objective over model correction's (> 1: model correction is better).
    """
    from ddrobot.tune import SHIPPED_RESULT, read_tuning

    source = Path(folder) if folder is not None else SHIPPED_RESULT
    try:
        data = read_tuning(source)
    except InputError:
        return None
    keys = ("objective", "phase_margin_min_deg", "gain_margin_min_db", "sensitivity_peak_max_db", "feasible",
            "trials", "params", "scenario")  # fmt: skip
    variants = {name: {k: entry.get(k) for k in keys} for name, entry in data["variants"].items()}
    best_other, ratio = _ranking(variants)
    limits = data["constraints"]
    text = [f"phase margin ≥ {limits['phase_margin_deg']:g}°" if "phase_margin_deg" in limits else "",
            f"Ms ≤ {limits['sensitivity_peak_db']:g} dB" if "sensitivity_peak_db" in limits else "",
            "no saturation" if limits.get("no_saturation") else ""]  # fmt: skip
    cases = data["cases"]
    spans = ", ".join(
        f"{key} {min(c[key] for c in cases):g}–{max(c[key] for c in cases):g}" for key in cases[0]
    )
    return {
        "source": str(source),
        "description": data.get("description", ""),
        "case_spans": spans,
        "metric": data["objective"]["metric"],
        "aggregate": data["objective"]["aggregate"],
        "cases": len(cases),
        "constraint_text": ", ".join(t for t in text if t) or "no constraints",
        "constraints": limits,
        "trials_per_variant": data.get("trials_per_variant"),
        "complete": data.get("complete"),
        "variants": variants,
        "best_other": best_other,
        "ratio": ratio,
    }


def _ranking(variants: dict[str, dict[str, Any]]) -> tuple[str | None, float | None]:
    """The tuned loop other than model correction with the lowest objective, and its objective over
    model correction's (> 1: model correction is better)."""
    others = {n: v["objective"] for n, v in variants.items()
              if n != "model-correction" and v["objective"] is not None}  # fmt: skip
    mc = variants.get("model-correction", {}).get("objective")
    best_other = min(others, key=others.get) if others else None
    return best_other, None if best_other is None or not mc else others[best_other] / mc


def _linear(scenario: dict[str, Any]) -> dict[str, Any]:
    return pole_summary(closed_loop_poles(scenario), 1.0 / scenario["controller"]["rate_hz"])


# ------------------------------------------------------------- protocols × readings of the mode
PROTOCOLS = {
    "paper": ("paper's protocol (no compliance feedforward)", {}),
    "engineer": ("engineer's protocol (compliance feedforward from the controller's model, every loop)",
                 {"controller.feedforward.from_model": True}),
}  # fmt: skip
READINGS = {
    "drive": ("22 Hz the drive's locked-rotor mode", {}),
    "distal": ("22 Hz the lowest mode the encoder sees (distal)",
               {"plant.flex.reading": "distal", "controller.feedforward.reading": "distal"}),
}  # fmt: skip
STUDY_TUNINGS = {  # the shipped `ddrobot tune` result of each combination (experiments/)
    ("paper", "drive"): "robust_tuning_result",
    ("engineer", "drive"): "robust_tuning_engineer_result",
    ("paper", "distal"): "robust_tuning_distal_result",
    ("engineer", "distal"): "robust_tuning_distal_engineer_result",
}


FILTERED_REFERENCE = {"controller.filter.on_reference": True}  # issue 31: a drive engineer's baseline
ERROR_KEYS = ("tracking_error_rms", "link_tracking_error_rms", "wafer_error_rms_m", "diverged")
FILTERED_VARIANTS = ("conventional", "notch")  # the variants the key acts on (simulation.FILTERED_FEEDBACK)


def combination_of(scenario: dict[str, Any]) -> tuple[str, str]:
    """The (protocol, reading) a scenario is run under: ``engineer`` with compliance feedforward."""
    ff = scenario["controller"]["feedforward"]
    protocol = "engineer" if ff["from_model"] or any(ff["compliance_s2"]) else "paper"
    return protocol, scenario["plant"]["flex"]["reading"]


def study_base(base: dict[str, Any], protocol: str, reading: str, filtered: bool = False) -> dict[str, Any]:
    """``base`` (the paper's scenario) under one protocol and one reading of the interfering mode,
    the reference velocity unfiltered (the paper's) or, ``filtered``, through the loop's own F
    (``controller.filter.on_reference``, issue 31)."""
    plain = {"controller.feedforward.from_model": False, "controller.feedforward.compliance_s2": 0.0,
             "plant.flex.reading": "drive", "controller.feedforward.reading": "drive",
             "controller.filter.on_reference": filtered}  # fmt: skip
    return sc.resolve(base, {**plain, **PROTOCOLS[protocol][1], **READINGS[reading][1]})


def _study_key(protocol: str, reading: str, filtered: bool = False) -> str:
    return f"{protocol}/{reading}" + ("/filtered-reference" if filtered else "")


def _is_own(base: dict[str, Any], protocol: str, reading: str) -> bool:
    """The main reproduction runs this (unfiltered) combination: the base's own."""
    return (protocol, reading) == combination_of(base) and not base["controller"]["filter"]["on_reference"]


def study_jobs(base: dict[str, Any], quick: bool = False) -> list[Job]:
    """Every variant and (unless ``quick``) the fair-comparison grids of every combination but the
    base's own (:func:`combination_of`; the main reproduction runs it)."""
    jobs = []
    for protocol, reading in STUDY_TUNINGS:
        # the filtered-reference baseline: the two loops the key acts on (the others are the same runs)
        key, scenario = _study_key(protocol, reading, True), study_base(base, protocol, reading, True)
        jobs += [Job(f"study:{key}|{v}", sc.resolve(scenario, {"controller.feedback": v}))
                 for v in FILTERED_VARIANTS]  # fmt: skip
        if _is_own(base, protocol, reading):  # the main reproduction runs it
            continue
        key, scenario = _study_key(protocol, reading), study_base(base, protocol, reading)
        jobs += [Job(f"study:{key}|{v}", sc.resolve(scenario, {"controller.feedback": v})) for v in VARIANTS]
        if not quick:
            jobs += [Job(f"study:{key}|grid:{j.name}", j.scenario) for j in fair_jobs(scenario)]
    return jobs


def _case_table(robust: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Per plant case, each robustly tuned loop's objective (the worst case is their maximum)."""
    if robust is None:
        return []
    from ddrobot.tune import read_tuning

    data = read_tuning(robust["source"])
    rows = [dict(case) for case in data["cases"]]
    for name, entry in data["variants"].items():
        for row, case in zip(rows, entry.get("cases") or [], strict=False):
            row[name] = case.get("objective")
    return rows


def study_summary(
    results: dict[str, dict[str, Any]],
    base: dict[str, Any],
    main: dict[str, Any],
) -> dict[str, Any]:
    """The claims, best-vs-best and robustly tuned rows of every protocol × reading combination, and
    of each with the reference velocity filtered (``<protocol>/<reading>/filtered-reference``: the
    conventional and notch runs with ``controller.filter.on_reference``, the other variants the
    unfiltered combination's own runs, as the key does not act on them; no fair grid or robust
    tuning of their own: those rows are null).

    ``main``: the main reproduction's variants, fair comparison and robust tuning (the base's own
    combination).
    """
    out: dict[str, Any] = {}
    for protocol, reading in STUDY_TUNINGS:
        key = _study_key(protocol, reading)
        if _is_own(base, protocol, reading):
            variants, fair, robust = main["variants"], main["fair"], main["robust"]
        else:
            variants = {v: results[f"study:{key}|{v}"] for v in VARIANTS}
            grid = {
                n.split("|grid:", 1)[1]: m for n, m in results.items() if n.startswith(f"study:{key}|grid:")
            }
            fair = None
            if grid:
                scenario = study_base(base, protocol, reading)
                linear = {
                    j.name: _linear(j.scenario) for j in fair_jobs(scenario)
                    if j.name in grid and not (grid[j.name]["diverged"] or grid[j.name]["saturated"])
                }  # fmt: skip
                fair = fair_comparison(grid, variants["model-correction"], linear, variants["conventional"])
            robust = robust_tuning_summary(sc.EXPERIMENTS / STUDY_TUNINGS[(protocol, reading)])
        out[key] = {
            "protocol": protocol,
            "reading": reading,
            "label": f"{PROTOCOLS[protocol][0]}; {READINGS[reading][0]}",
            "overrides": {**PROTOCOLS[protocol][1], **READINGS[reading][1]},
            "errors": {
                v: {
                    k: variants[v].get(k)
                    for k in (
                        "tracking_error_rms",
                        "link_tracking_error_rms",
                        "wafer_error_rms_m",
                        "diverged",
                    )
                }
                for v in VARIANTS
            },  # fmt: skip
            "natural_frequencies_hz": variants["model-correction"].get("natural_frequencies_hz"),
            "claims": evaluate_claims(
                variants["conventional"], variants["model-correction"], variants["raw"]
            ),
            "fair_comparison": fair,
            "robust_tuning": robust,
            "robust_cases": _case_table(robust),
            "reference_filtered": False,
        }
        filtered = {**variants, **{v: results[f"study:{_study_key(protocol, reading, True)}|{v}"]
                                   for v in FILTERED_VARIANTS}}  # fmt: skip
        out[_study_key(protocol, reading, True)] = {
            **out[key],
            "label": out[key]["label"] + "; reference velocity through the loop's F",
            "overrides": {**out[key]["overrides"], **FILTERED_REFERENCE},
            "errors": {v: {k: filtered[v].get(k) for k in ERROR_KEYS} for v in VARIANTS},
            "claims": evaluate_claims(
                filtered["conventional"], filtered["model-correction"], filtered["raw"]
            ),
            "fair_comparison": None,
            "robust_tuning": None,
            "robust_cases": [],
            "reference_filtered": True,
        }
    for reading in READINGS:
        _best_of_both(out[_study_key("engineer", reading)], out[_study_key("paper", reading)])
    return out


def _best_of_both(engineer: dict[str, Any], paper: dict[str, Any]) -> None:
    """The engineer's protocol tunes C from 0 up, so the paper protocol's tuning of a loop (C = 0,
    same cases and constraints) is a candidate of its search too: where that search found worse,
    the loop's robust row and per-case column are the paper protocol's, marked ``from_paper_tuning``."""
    eng, pap = engineer["robust_tuning"], paper["robust_tuning"]
    keys = ("plant.payload.mass", "plant.flex.frequency_hz", "controller.model.mass_scale")
    cases = [[row.get(k) for k in keys] for row in engineer["robust_cases"]]
    if eng is None or pap is None or cases != [[row.get(k) for k in keys] for row in paper["robust_cases"]]:
        return
    for name, entry in eng["variants"].items():
        theirs = pap["variants"].get(name, {})
        if theirs.get("objective") is None or (entry["objective"] is not None
                                                and entry["objective"] <= theirs["objective"]):  # fmt: skip
            continue
        eng["variants"][name] = {**theirs, "from_paper_tuning": True, "searched": entry["objective"]}
        for row, other in zip(engineer["robust_cases"], paper["robust_cases"], strict=True):
            row[name] = other.get(name)
    eng["best_other"], eng["ratio"] = _ranking(eng["variants"])


def _check_wafer_handler(base: dict[str, Any]) -> None:
    """InputError unless the scenario's robot is a wafer handler (the claims are the wafer's)."""
    from ddrobot.simulation import build_robot

    robot = build_robot(base, controller=False)
    if not robot.is_radial_arm or robot.spec.tool_frame != "wafer":
        raise InputError(
            f"reproduce: {base['robot']['urdf']!r} is not allowed; the paper's comparison and claims are "
            "the wafer handler's (a belt-driven radial arm with a 'wafer' frame); run simulate, analyze, "
            "sweep or tune on this robot"
        )


def _throughput_headline(summary: dict[str, Any] | None) -> list[str]:
    from ddrobot.throughput import throughput_headline

    return throughput_headline(summary)


def reproduce(
    out: str | Path = "out/paper",
    workers: int | None = None,
    progress: bool = True,
    quick: bool = False,
    overrides: list[str] | dict[str, Any] = (),  # type: ignore[assignment]
    scenario: str | Path | None = None,
) -> Path:
    """Run the paper's experiment and write figures, metrics.json and report.html into ``out``.

    ``quick`` skips the robustness grid and the fair-comparison search (tests use it);
    ``overrides`` (``--set``) change the paper's scenario, e.g. ``plant.flex.reading = "distal"``
    to reproduce Figs. 4–7 and the claims under the distal reading of the mode. ``scenario``: run
    the comparison and the claims on another scenario of a wafer handler (a radial arm with a
    wafer frame, e.g. experiments/z_lift_move.toml); the review's studies and the shipped robust
    tunings belong to the paper's scenario and are left out.
    """
    from ddrobot.figures import write_figures
    from ddrobot.playback import write_html

    t0 = time.perf_counter()
    folder = Path(out)
    source = Path(scenario).resolve() if scenario is not None else sc.PAPER_SCENARIO
    base = sc.load(source, overrides)
    paper = source == sc.PAPER_SCENARIO.resolve()
    _check_wafer_handler(base)
    own = combination_of(base)
    main = [Job(v, sc.resolve(base, {"controller.feedback": v}), folder / v) for v in VARIANTS]
    robust, rows = ([], []) if quick else robustness_jobs(base)
    fair = [] if quick else fair_jobs(base)
    load = load_jobs(base, folder)
    studied = study_jobs(base, quick) if paper else []
    results = run_jobs(main + load + robust + fair + studied, workers, progress, desc="reproduce")
    variants = {v: results[v] for v in VARIANTS}
    servo = loop_analysis(base, folder)  # margins, S/T, compliance, steps; poles.png, loop.png, ...
    loops = {v: servo["loop"][v] for v in VARIANTS}
    load_result = load_disturbance(folder, results)
    claims = evaluate_claims(
        variants["conventional"],
        variants["model-correction"],
        variants["raw"],
        loop=loops["conventional"],
        load=load_result["experiments"],
    )
    for row in rows:
        row["conventional"] = results[f"{row['name']}|conventional"]
        row["model-correction"] = results[f"{row['name']}|model-correction"]
    fair_result = None
    if not quick:
        grid_runs = {j.name: results[j.name] for j in fair}
        ran = [j for j in fair if not (grid_runs[j.name]["diverged"] or grid_runs[j.name]["saturated"])]
        linear = {j.name: _linear(j.scenario) for j in ran}
        fair_result = fair_comparison(
            grid_runs, variants["model-correction"], linear, variants["conventional"]
        )
    robust, studies = None, {}
    if paper:  # the shipped tuning of this combination, and the review's studies
        robust = robust_tuning_summary(sc.EXPERIMENTS / STUDY_TUNINGS[own])
        studies = study_summary(results, base, {"variants": variants, "fair": fair_result, "robust": robust})
    throughput = None
    if paper and not quick:  # issue 30: the shipped search's fastest safe moves, simulated here
        from ddrobot.throughput import throughput_summary

        throughput = throughput_summary(base)
    cutoff = base["controller"]["filter"]["cutoff_hz"]
    freqs = np.logspace(-0.5, np.log10(0.45 * base["controller"]["rate_hz"]), 300)
    response = estimator_response(base, freqs)
    write_estimator_figure(response, folder / "estimators.png")
    figures = write_figures(folder, VARIANTS, list(LOAD_EXPERIMENTS))
    figures["estimators"] = "estimators.png"
    linear_figures = ("poles", "loop", "sensitivity", "compliance", "steps", "tracking")
    figures |= {name: f"{name}.png" for name in linear_figures}
    pareto = None if robust is None else Path(robust["source"]) / "pareto.png"
    if pareto is not None and pareto.is_file():  # the shipped tuning's performance-robustness plot
        atomic_write(folder / "robust_tuning_pareto.png", lambda p: shutil.copyfile(pareto, p))
        figures["robust_tuning_pareto"] = "robust_tuning_pareto.png"
    write_html([folder / "model-correction", folder / "conventional"], folder / "playback.html")
    metrics = {
        "schema": "ddrobot.reproduce/1",
        "scenario": str(source),
        "overrides": list(overrides) if not isinstance(overrides, dict) else overrides,
        "combination": "/".join(own),
        "variants": variants,
        "claims": claims,
        "headline": headline(claims, fair_result, robust)
        + study_headline(studies)
        + _throughput_headline(throughput),
        "throughput": throughput,  # computed: the baseline and the shipped best moves, simulated now
        "studies": studies,
        "robustness": rows,
        "fair_comparison": fair_result,
        "robust_tuning": robust,  # read from the shipped `ddrobot tune` result, not tuned here
        "loop_stability": loops,
        "servo_analysis": {k: v for k, v in servo.items() if k != "loop"},  # as analysis.json has them
        "load_disturbance": load_result,
        "estimators": estimator_error_summary(response, cutoff),
        "figures": figures,
        "runs": len(results),
        "wall_time_s": time.perf_counter() - t0,
    }
    write_json(folder / "metrics.json", metrics)
    return write_report(folder)
