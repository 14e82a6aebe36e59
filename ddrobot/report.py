"""report.html of ``ddrobot reproduce``: one self-contained page computed from metrics.json.

Every number in the text comes from metrics.json or the runs' scenario; the claims are
re-evaluated here by :func:`ddrobot.claims.evaluate_claims`, the function the job itself uses.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from pathlib import Path
from typing import Any

from ddrobot.atomic import atomic_write_text
from ddrobot.claims import (
    PLACE_KEYS,
    PLACE_LABELS,
    PLACES,
    THRESHOLDS,
    evaluate_claims,
    headline,
    study_headline,
)
from ddrobot.html_page import fmt, page, table
from ddrobot.kinematics import MID_STROKE_RADIUS
from ddrobot.metrics import ESTIMATES, MOVE_AND_SETTLE_BAND_M, RIGID_BAND_HZ, SETTLE_BAND_M
from ddrobot.results import read_scenario

__all__ = ["render", "write_report"]


def _verdict(holds: bool) -> str:
    return '<span class="ok">holds</span>' if holds else '<span class="fail">fails</span>'


def _stable(stable: bool) -> str:
    return '<span class="ok">stable</span>' if stable else '<span class="fail">unstable</span>'


def _hz(values: list[float]) -> str:
    return " and ".join(f"{v:.0f} Hz" for v in values) if values else "none"


def _place_line(claim: dict[str, Any]) -> str:
    place = claim["place"]
    return (
        f"Tracking improvement {PLACE_LABELS[place]} ({html.escape(claim['measured'])}), conventional / "
        f"model correction: RMS {fmt(claim['rms'])} (threshold ≥ {claim['rms_threshold']:g}): "
        f"{_verdict(claim['holds'])}; peak {fmt(claim['peak'])} (threshold ≥ {claim['peak_threshold']:g}): "
        f"{_verdict(claim['peak_holds'])}"
    )


def _stability_line(stab: dict[str, Any], run_s: float) -> str:
    text = (
        f"Conventional loop stable: {_verdict(stab['holds'])}. Simulated: "
        + ("does not diverge" if stab["simulated_stable"] else "diverges")
        + f" in {run_s:g} s"
    )
    if stab.get("linear_stable") is None:
        return text
    mode = stab.get("least_damped")
    where = (
        ""
        if mode is None
        else f"; least-damped mode {mode['frequency_hz']:.1f} Hz, ζ = {mode['damping']:.4f}"
    )
    radius = stab["spectral_radius"]
    text += f". Linearized at mid-stroke: {_stable(stab['linear_stable'])} (max |z| = {radius:.5f}{where})"
    if not stab["linear_stable"] and stab["simulated_stable"] and mode is not None:
        rate = -mode["damping"] * 2 * math.pi * mode["frequency_hz"]  # 1/s, σ = −ζ ωn
        growth = math.exp(rate * run_s)
        text += (
            f": its amplitude grows as e^({rate:.2g} t), ×{growth:.2f} over the {run_s:g} s run, too slowly "
            "to stand out from the move's own transients (see Linear stability)"
        )
    return text


def _claim_lines(claims: dict[str, Any], variants: dict[str, Any]) -> str:
    mc = variants["model-correction"]
    sv, svr = claims["synthetic_vs_best_other"], claims["synthetic_vs_best_other_rigid"]
    free = mc.get("natural_frequencies_hz", {}).get("free", [])
    items = [_place_line(claims[k]) for k in PLACE_KEYS.values() if k in claims]
    items += [
        f"Synthetic velocity error / min(filtered, observed): {fmt(sv['value'])} "
        f"(threshold &lt; {sv['threshold']:g}): {_verdict(sv['holds'])}",
        f"The same against the rigid-body velocity (rotor velocity low-passed at {RIGID_BAND_HZ:g} Hz, zero "
        f"phase): {fmt(svr['value'])}: {_verdict(svr['holds'])}. The difference between the two is the "
        f"rotor's vibration at its motor-side resonances ({_hz(free)} at mid-stroke), excited by encoder "
        "noise through the loop: every band-limited estimator misses it, by design, and it sets a floor "
        "under all of their errors.",
        _stability_line(claims["conventional_stable"], variants["conventional"]["sim_time_s"]),
    ]
    if "raw_vibrates" in claims:
        rv = claims["raw_vibrates"]
        what = (
            "diverged"
            if rv["diverged"]
            else f"RMS error {fmt(rv['rms_vs_model_correction'])}× model correction"
        )
        items.append(
            f"Raw-velocity feedback vibrates or diverges ({what}; threshold ≥ {rv['threshold']:g}×): "
            f"{_verdict(rv['holds'])}"
        )
    if "vibration_suppression" in claims:
        vs = claims["vibration_suppression"]
        st = vs["settling_time_s"]
        items.append(
            "No more residual vibration than conventional after the move (wafer distance to the target, "
            f"RMS after the move): conventional / model correction {fmt(vs['post_move_rms_ratio'])} (peak "
            f"{fmt(vs['post_move_peak_ratio'])}; threshold ≥ {vs['threshold']:g}, assumed: the paper gives "
            f"no number), and settling into {1e3 * SETTLE_BAND_M:g} mm no later "
            f"({fmt(st['model-correction'], 1e3)} ms vs {fmt(st['conventional'], 1e3)} ms after the move): "
            f"{_verdict(vs['holds'])}"
        )
    if "load_disturbance" in claims:
        ld = claims["load_disturbance"]
        ratios = ", ".join(f"{html.escape(k)} {fmt(v)}" for k, v in ld["peak_deviation_ratio"].items())
        items.append(
            "Load-torque disturbance rejected no worse than by the conventional loop (peak wafer deviation, "
            f"conventional / model correction: {ratios}; threshold ≥ {ld['threshold']:g}, assumed): "
            f"{_verdict(ld['holds'])}"
        )
    if "no_slip" in claims:
        ns = claims["no_slip"]
        margins = ", ".join(
            f"{k} {fmt(v, digits=2)} m/s² ({fmt(100 * ns['margin_ratio'][k], digits=2)} %)"
            for k, v in ns["margin_mps2"].items()
        )
        items.append(
            f"The wafer does not slip (peak acceleration below μg = {ns['limit_mps2']:.3f} m/s²; margin "
            f"μg − peak: {margins}): {_verdict(ns['holds'])}"
        )
    return "<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>"


def _variant_table(variants: dict[str, dict[str, Any]]) -> str:
    rows = [
        [
            name, fmt(m["tracking_error_rms"], 1e3), fmt(m["tracking_error_peak"], 1e3),
            fmt(m.get("link_tracking_error_rms"), 1e3), fmt(m.get("wafer_error_rms_m"), 1e3),
            fmt(m["wafer_error_peak_m"], 1e3), fmt(m["settling_time_s"], 1e3),
            fmt(m["move_and_settle_time_s"]), fmt(m["peak_twist_rad"], 1e3), fmt(m["rms_torque"]),
            fmt(m["peak_wafer_acceleration"], digits=4), fmt(m["diverged"]),
        ]
        for name, m in variants.items()
    ]  # fmt: skip
    return table(
        ["variant", "rotor tracking RMS [mrad]", "rotor tracking peak [mrad]", "link tracking RMS [mrad]",
         "wafer error RMS [mm]", "wafer error peak [mm]", f"settling ({1e3 * SETTLE_BAND_M:g} mm) [ms]",
         f"move+settle ({1e6 * MOVE_AND_SETTLE_BAND_M:g} µm) [s]",
         "peak twist [mrad]", "RMS torque [N m]", "peak wafer acc. [m/s²]", "diverged"],
        rows,
    )  # fmt: skip


def _velocity_table(variants: dict[str, dict[str, Any]]) -> str:
    rows = []
    for name, m in variants.items():
        for key, label in (
            ("velocity_error_rms", "rotor velocity"),
            ("velocity_error_rms_rigid", "rigid-body"),
        ):
            v = m[key]
            rows.append([f"{name} ({label})", *(fmt(v.get(e)) for e in ESTIMATES)])
    return table(["run (reference)", *ESTIMATES], rows)


def _delay_table(variants: dict[str, dict[str, Any]]) -> str:
    rows = []
    for name, m in variants.items():
        d = m.get("velocity_delay_ms")
        if d is None:
            continue
        rows.append([name, *(fmt(d.get(e), digits=2) for e in ESTIMATES)])
    return table(["run", *ESTIMATES], rows) if rows else ""


def _stability_table(loops: dict[str, dict[str, Any]], variants: dict[str, dict[str, Any]]) -> str:
    rows = []
    for name, loop in loops.items():
        worst = loop["least_damped"][0] if loop["least_damped"] else None
        m = variants.get(name, {})
        sim = "—" if not m else ("diverged" if m["diverged"] else f"bounded over {m['sim_time_s']:g} s")
        rows.append([
            name, _stable(loop["stable"]), f"{loop['spectral_radius']:.5f}",
            "—" if worst is None else f"{worst['frequency_hz']:.1f} Hz, ζ = {worst['damping']:.4f}",
            sim, fmt(m.get("tracking_error_rms"), 1e3),
        ])  # fmt: skip
    return table(
        [
            "feedback",
            "linear loop",
            "max |z|",
            "least-damped pole",
            "simulated run",
            "rotor tracking RMS [mrad]",
        ],
        rows,
    )


def _servo_section(
    servo: dict[str, Any] | None, loops: dict[str, Any], fig: dict[str, str], folder: Path
) -> str:
    """Margins, S/T peaks, compliance and step responses of every variant (``ddrobot analyze``)."""
    if not servo:
        return "<p>Not computed.</p>"
    rows = []
    for name, m in servo["margins"].items():
        sens, comp = servo["sensitivity"][name], servo["compliance"][name]
        load, ref = servo["load_step"][name], servo["reference_step"][name]
        radial = ref["radial"]
        stable = loops.get(name, {}).get("stable", True)
        disk = (servo.get("disk_margins") or {}).get(name)
        if disk is None:
            disks = "—"
        elif not disk["stable"]:
            disks = "none (unstable)"
        else:
            pair, at_once = "±{}° ±{} dB".format, disk["loop_at_a_time"]
            each = ", ".join(pair(fmt(x["phase_deg"]), fmt(x["gain_upper_db"])) for x in at_once)
            ml = disk["multiloop"]
            disks = f"{each} | {pair(fmt(ml['phase_deg']), fmt(ml['gain_upper_db']))}"
        rows.append([
            html.escape(name) + ("" if stable else " (unstable)"), fmt(m["phase_deg"]), fmt(m["gain_db"]),
            fmt(m.get("gain_reduction_db")), fmt(m["delay_ms"]),
            fmt(m["gain_crossover_hz"]), fmt(sens["peak_db"]), fmt(sens["complementary_peak_db"]),
            fmt(comp["wafer_peak_m_per_nm"], 1e6),
            "unstable" if load["unstable"] else f"{fmt(load['peak_wafer_m_per_nm'], 1e6)} µm at "
            f"{fmt(load['peak_time_ms'])} ms, {fmt(load['settling_time_ms'])} ms",
            "unstable" if ref["unstable"] else f"{fmt(radial['overshoot_pct'], digits=2)} %, "
            f"{fmt(radial['rise_time_ms'])} ms, {fmt(radial['settling_time_ms'])} ms",
            disks,
        ])  # fmt: skip
    head = ["feedback", "phase margin [deg]", "gain margin up [dB]", "gain margin down [dB]",
            "delay margin [ms]", "gain crossover [Hz]",
            "Ms [dB]", "Mt [dB]", "wafer compliance peak [µm/(N m)]",
            "1 N m load step: wafer peak, time, settling (5 %)",
            "radial step: overshoot, rise 10–90 %, settling (2 %)",
            "disk margins (phase, gain): each loop alone | all loops at once"]  # fmt: skip
    shown = ("loop", "sensitivity", "compliance", "steps", "tracking")
    images = "".join(_image(folder, fig[k]) for k in shown if k in fig)
    return (
        f"<p>The loop linearized at rest at r = {MID_STROKE_RADIUS:g} m, as above. Margins: the loop broken "
        "at one motor's torque input with the other loop closed (motor 1, 2; python-control on the sampled "
        "response; gain margin up and down: the gain increase and decrease that reach −1 at the upper "
        "and lower −180° crossings, as the flexible modes make these loops conditionally stable; an "
        "unstable loop's margins describe its crossings only); Ms and Mt: the peaks of S = 1/(1 + L) "
        "and T = L/(1 + L); disk margins: balanced (skew 0) disks of simultaneous gain and phase change, "
        "α = 1/max_ω |S_i − 1/2| with one loop perturbed and the others closed, and α = 1/max_ω μ(S − I/2) "
        "with every loop perturbed at once (D-scaled upper bound; gain ±20 log10((1 + α/2)/(1 − α/2)) dB, "
        "phase ±2 atan(α/2)); compliance: link-side load "
        "torque to the wafer; steps: the linearized closed loop, no feedforward (the tests hold it to a "
        "small simulated step within 0.2 % of the step). <code>ddrobot analyze</code> adds the tuning "
        "guidance for a scenario.</p>" + table(head, rows) + images
    )


def _robust_section(
    robust: dict[str, Any] | None, fair: dict[str, Any] | None, variants: dict[str, Any]
) -> str:
    """The robustly tuned loops (a shipped ``ddrobot tune`` result) beside the shared-gain protocol
    and the nominal best-vs-best comparison."""
    if robust is None:
        return "<p>No tuning result (run <code>ddrobot tune experiments/robust_tuning.toml</code>).</p>"
    metric, which = html.escape(robust["metric"]), "worst case" if robust["aggregate"] == "worst" else "mean"
    scale = 1e3 if robust["metric"].endswith(("_m", "_s")) else 1.0
    unit = " [mm]" if robust["metric"].endswith("_m") else " [ms]" if robust["metric"].endswith("_s") else ""
    mc = robust["variants"].get("model-correction", {}).get("objective")
    rows = []
    for name, v in robust["variants"].items():
        params = ", ".join(f"{html.escape(k.removeprefix('controller.'))} = {val:.3g}"
                           for k, val in (v["params"] or {}).items())  # fmt: skip
        ratio = (
            "—"
            if name == "model-correction" or not mc or v["objective"] is None
            else fmt(v["objective"] / mc)
        )
        rows.append([html.escape(name), fmt(v["objective"], scale), ratio, fmt(v["phase_margin_min_deg"]),
                     fmt(v["sensitivity_peak_max_db"]), f"{v['feasible']} / {v['trials']}",
                     params or "none feasible"])  # fmt: skip
    head = ["loop", f"{which} {metric}{unit}", "ratio to model correction", "min phase margin [deg]",
            "max Ms [dB]", "feasible / trials", "tuned parameters"]  # fmt: skip
    table_html = table(head, rows, left=(0, 6))
    shared = (
        variants["conventional"].get("wafer_error_rms_m"),
        variants["model-correction"].get("wafer_error_rms_m"),
    )
    compare = [["shared gains (the paper's protocol), nominal plant", "wafer RMS error",
                fmt(shared[0] / shared[1]) if all(shared) else "—"]]  # fmt: skip
    if fair is not None and fair.get("conventional", {}).get("wafer_ratio_best_for_wafer") is not None:
        compare.append(["each loop at its best grid point, nominal plant", "wafer RMS error",
                        fmt(fair["conventional"]["wafer_ratio_best_for_wafer"])])  # fmt: skip
    robust_conv = robust["variants"].get("conventional", {}).get("objective")
    compare.append([f"each loop robustly tuned, {robust['cases']} plant cases", f"{which} {metric}",
                    fmt(robust_conv / mc) if robust_conv and mc else "—"])  # fmt: skip
    return (
        f"<p>Each loop tuned by <code>ddrobot tune</code> (Optuna, {robust['trials_per_variant']} trials per "
        f"loop) for the {which} {metric} over {robust['cases']} plant cases "
        f"({html.escape(robust['case_spans'])}), "
        f"with {html.escape(robust['constraint_text'])} in every case; read from the shipped result "
        f"<code>{html.escape(Path(robust['source']).name)}</code>, not tuned by this run. Ratios: a loop's "
        "objective over model correction's (above 1: model correction is better).</p>"
        + table_html
        + f"<p>Conventional / model correction, {len(compare)} ways:</p>"
        + table(["comparison", "measure", "conventional / model correction"], compare, left=(0, 1))
    )


PAIR = ("conventional", "model-correction")
CASE_KEYS = ("plant.payload.mass", "plant.flex.frequency_hz", "controller.model.mass_scale")


def _claim_cell(claim: dict[str, Any] | None) -> str:
    if claim is None:
        return "—"
    return f"{fmt(claim['rms'])} ({'holds' if claim['holds'] and claim['peak_holds'] else 'fails'})"


def _studies_section(studies: dict[str, Any] | None) -> str:
    """The claims, best-vs-best and robustly tuned rows under every protocol × mode reading, with
    the per-case table of each robust tuning beside its worst case."""
    if not studies:
        return "<p>Not run.</p>"
    head = ["combination", "modes at mid-stroke [Hz]", "rotor RMS ratio", "link RMS ratio", "wafer RMS ratio",
            "wafer RMS [mm]: conventional / model correction"]  # fmt: skip
    rows, best_rows, robust_rows, details = [], [], [], []
    for key, st in studies.items():
        nf = st.get("natural_frequencies_hz") or {}
        modes = f"locked {_hz(nf.get('locked_rotor', []))}; free {_hz(nf.get('free', []))}"
        claims, err = st["claims"], st["errors"]
        wafer = " / ".join(fmt(err[v]["wafer_error_rms_m"], 1e3) for v in PAIR)
        rows.append([html.escape(key), modes, *(_claim_cell(claims.get(PLACE_KEYS[p])) for p in PLACE_KEYS),
                     wafer])  # fmt: skip
        fair = st.get("fair_comparison") or {}
        conv, mc = fair.get("conventional") or {}, fair.get("model-correction") or {}
        missing = "not run (shared gains only)" if st.get("reference_filtered") else "not run (--quick)"
        missing = "none admissible" if fair else missing
        points = [
            (_grid_point(f["best"]) + (" (grid edge)" if f.get("best_on_grid_edge") else "")) if f.get("best")
            else missing
            for f in (conv, mc)
        ]  # fmt: skip
        best_rows.append([html.escape(key), *points, fmt(conv.get("ratio_best_vs_best")),
                          fmt(conv.get("wafer_ratio_best_vs_best"))])  # fmt: skip
        robust = st.get("robust_tuning")
        if robust is None:
            why = "not tuned (shared gains only)" if st.get("reference_filtered") else "no tuning result"
            robust_rows.append([html.escape(key), why, "", "", ""])
            continue
        names = list(robust["variants"])
        cells = ", ".join(
            f"{html.escape(n)} {fmt(robust['variants'][n]['objective'], 1e3)}"
            + (
                " (the paper protocol's tuning, C = 0)"
                if robust["variants"][n].get("from_paper_tuning")
                else ""
            )  # fmt: skip
            for n in names
        )
        feasible = ", ".join(
            f"{robust['variants'][n]['feasible']}/{robust['variants'][n]['trials']}" for n in names
        )
        robust_rows.append([html.escape(key), cells, html.escape(str(robust["best_other"])),
                            fmt(robust["ratio"]), feasible])  # fmt: skip
        first = st["robust_cases"][0] if st["robust_cases"] else {}
        case_keys = [k for k in CASE_KEYS if k in first]
        case_rows = []
        for row in st["robust_cases"]:
            values = [row.get(n) for n in names]
            finite = [v for v in values if v is not None]
            winner = names[values.index(min(finite))] if finite else "—"
            case_rows.append([*(fmt(row[k]) for k in case_keys), *(fmt(v, 1e3) for v in values), winner])
        details.append(
            f"<details><summary>{html.escape(key)}: per plant case, wafer RMS [mm] of each robustly tuned "
            "loop (the worst case is each column's maximum)</summary>"
            + table([*(k.split(".")[-1] for k in case_keys), *names, "lowest"], case_rows)
            + "</details>"
        )
    return (
        "<p>The same experiment under two protocols — the paper's (no compliance feedforward) and an "
        "engineer's (the rotor reference leads by the expected twist C θ̈r, C from the controller's model and "
        "its spring estimate, for every loop) — and two readings of the 22 Hz mode: the drive's locked-rotor "
        "mode (an anti-resonance at the encoder) and a distal mode the encoder sees as a resonance "
        "(docs/plant.md). Each combination also runs with the reference velocity through the same "
        "low-pass F as the measured velocity in the conventional and notch loops (<code>filtered-reference"
        "</code>, <code>controller.filter.on_reference</code>: the D term then compares like with like, as a "
        "drive engineer would build it; model correction, observer and raw are unchanged), at the shared "
        "gains only. "
        "Ratios are conventional / model correction; the claim needs ≥ "
        f"{THRESHOLDS['tracking_rms']:g}× RMS and ≥ {THRESHOLDS['tracking_peak']:g}× peak.</p>"
        + table(head, rows, left=(0, 1))
        + "<h3>Each loop at its own best stable tuning (nominal plant)</h3>"
        + table(
            [
                "combination",
                "conventional best",
                "model correction best",
                "rotor RMS ratio",
                "wafer RMS ratio",
            ],
            best_rows,
            left=(0, 1, 2),
        )  # fmt: skip
        + "<h3>Robustly tuned (shipped <code>ddrobot tune</code> results; worst-case wafer RMS [mm])</h3>"
        + table(
            [
                "combination",
                "worst case per loop",
                "best other loop",
                "best other / model correction",
                "feasible / trials",
            ],
            robust_rows,
            left=(0, 1, 2, 4),
        )  # fmt: skip
        + "".join(details)
    )


def _robustness_table(rows: list[dict[str, Any]]) -> str:
    out = []
    for row in rows:
        c = evaluate_claims(row["conventional"], row["model-correction"])
        cells = [html.escape(row["name"])]
        for key in PLACE_KEYS.values():
            claim = c.get(key)
            cells += ["—", "—"] if claim is None else [fmt(claim["rms"]), _verdict(claim["holds"])]
        ti, sv = c["tracking_improvement"], c["synthetic_vs_best_other"]
        cells += [fmt(ti["peak"]), _verdict(ti["peak_holds"]), fmt(sv["value"]), _verdict(sv["holds"]),
                  fmt(row["conventional"]["diverged"])]  # fmt: skip
        out.append(cells)
    rms, peak, syn = THRESHOLDS["tracking_rms"], THRESHOLDS["tracking_peak"], THRESHOLDS["synthetic_ratio"]
    header = ["case"]
    for place in PLACE_KEYS:
        header += [f"RMS improvement {place}", f"≥ {rms:g}"]
    header += [
        "rotor peak improvement",
        f"≥ {peak:g}",
        "synthetic ratio",
        f"&lt; {syn:g}",
        "conventional diverged",
    ]
    return table(header, out)


def _edges(keys: list[str]) -> str:
    return ", ".join(k.split(".")[-2] for k in keys) or "no"


def _grid_point(best: dict[str, float]) -> str:
    return ", ".join(f"{k.split('.')[-2]} {v:g} Hz" for k, v in best.items())


def _fair_section(fair: dict[str, Any] | None) -> str:
    if fair is None:
        return "<p>Not run (quick mode).</p>"
    grids = fair.get("grids", {"conventional": fair["grid"], "notch": fair["grid"]})
    grid_text = "; ".join(
        f"{v}: " + ", ".join(f"<code>{k}</code> ∈ {vals}" for k, vals in g.items()) for v, g in grids.items()
    )
    rows, wafer_rows = [], []
    for variant in grids:
        f = fair.get(variant)
        if f is None:
            continue
        best = "none admissible" if f["best"] is None else _grid_point(f["best"])
        edge = _edges(f.get("best_on_grid_edge", []))
        rows.append([
            variant, best, edge, fmt(f.get("spectral_radius"), digits=5),
            fmt(f.get("tracking_error_rms"), 1e3),
            fmt(f.get("wafer_error_rms_m"), 1e3),
            "—" if variant == "model-correction" else fmt(f["ratio"]),
            "—" if variant == "model-correction" else fmt(f.get("ratio_best_vs_best")),
            str(f["admissible"]), str(f.get("linearly_unstable", "—")),
        ])  # fmt: skip
        bw = f.get("best_for_wafer")
        if bw is not None:
            wafer_rows.append([
                variant, _grid_point(bw["best"]), _edges(bw["best_on_grid_edge"]),
                fmt(bw["wafer_error_rms_m"], 1e3), fmt(bw["tracking_error_rms"], 1e3),
                "—" if variant == "model-correction" else fmt(f.get("wafer_ratio_best_for_wafer")),
            ])  # fmt: skip
    protocol = fair.get("protocol_ratio")
    return (
        f"<p>Every loop gets its own best gains and filter from a grid ({grid_text}); the objective is the "
        "lowest worst-motor RMS rotor tracking error among runs that neither diverge nor saturate (a run "
        "stops at its first clipped torque) and whose linearized closed loop is stable (max |z| &lt; 1). "
        "Model correction at the shared defaults has worst-motor RMS "
        f"{fmt(fair['model_correction_worst_rms'], 1e3)} "
        f"mrad; under the shared-gain protocol conventional / model correction is {fmt(protocol)} on this "
        "measure. Ratios: a tuned baseline over model correction at its defaults, and over model correction "
        "at its own best grid point (best vs best).</p>"
        + table(
            [
                "loop",
                "best grid point",
                "on the grid's edge",
                "max |z|",
                "rotor tracking RMS [mrad]",
                "wafer RMS [mm]",
                "ratio to default model correction",
                "ratio best vs best",
                "admissible runs",
                "excluded: linearly unstable",
            ],
            rows,
        )  # fmt: skip
        + (
            "<p>The same admissible runs, each loop's best for the wafer instead (lowest wafer RMS error; "
            "ratio: baseline / model correction, both so tuned):</p>"
            + table(
                [
                    "loop",
                    "best grid point",
                    "on the grid's edge",
                    "wafer RMS [mm]",
                    "rotor tracking RMS [mrad]",
                    "wafer ratio",
                ],
                wafer_rows,
            )  # fmt: skip
            if wafer_rows
            else ""
        )
    )


def _estimator_section(est: dict[str, Any] | None, figure: str | None, folder: Path) -> str:
    if est is None:
        return ""
    cutoff = est["cutoff_hz"]
    rows = []
    for name, per_motor in est["estimates"].items():
        for i, e in enumerate(per_motor, 1):
            rel = e["relative_error"]
            rows.append([
                f"{name}, motor {i}", f"{e['peak_gain_db']:+.2f} dB at {e['peak_gain_hz']:.0f} Hz",
                f"{e['peak_lead_deg']:+.1f}° at {e['peak_lead_hz']:.0f} Hz",
                *(f"{100 * rel[k]:.1f} %" for k in ("1", "cutoff/4", "cutoff", "2 cutoff")),
            ])  # fmt: skip
    marks = est["marks_hz"]
    obs, syn = est["estimates"].get("observed"), est["estimates"].get("synthetic")
    text = ""
    if obs and syn:
        lo = max(o["relative_error"]["1"] for o in obs)
        at_c = min(o["relative_error"]["cutoff"] for o in obs)
        shape = "high-pass" if at_c > 3 * lo else "not high-pass"
        gains = ", ".join(f"{s['peak_gain_db']:+.1f} dB at {s['peak_gain_hz']:.0f} Hz" for s in syn)
        phases = ", ".join(f"{s['peak_lead_deg']:+.0f}° at {s['peak_lead_hz']:.0f} Hz" for s in syn)
        text = (
            "<p>The synthetic velocity is the observer's, corrected by the low-passed difference from the "
            "raw "
            "velocity (x₂ + F·(raw − x₂)); the premise of the paper's eq. 6 is that the correction removes "
            "the "
            "observer's error due to the model error, which needs that error to sit below ωc. Here the "
            f"observer's relative error |x₂/θ̇ − 1| is {shape}: {100 * lo:.1f} % at {marks['1']:.0f} Hz, "
            f"{100 * at_c:.0f} % at ωc/2π = {cutoff:g} Hz, so the part above ωc passes through uncorrected "
            f"and the synthetic velocity is not flat: synthetic/true reaches {gains} and {phases} "
            "(motor 1, 2).</p>"
        )
    head = [
        "estimate",
        "largest gain",
        "largest phase lead",
        f"|est/true − 1| at {marks['1']:.0f} Hz",
        f"at {marks['cutoff/4']:.0f} Hz",
        f"at {marks['cutoff']:.0f} Hz",
        f"at {marks['2 cutoff']:.0f} Hz",
    ]
    ratio = ", ".join(f"{r:.3f}" for r in est["model_ratio"])
    return (
        "<h3>Estimators' frequency response under the model error</h3>"
        f"<p>Each estimate over the true velocity of a rigid axis at rest at r = {MID_STROKE_RADIUS:g} m, "
        "with "
        f"the controller's model against the truth (mass-matrix ratio {ratio}; <code>ddrobot "
        "analyze</code>).</p>" + text + table(head, rows) + (_image(folder, figure) if figure else "")
    )


def _nonzero(value: float | list[float]) -> bool:
    """A per-motor override (one number for all, or a list) that is not all zero."""
    return any(value) if isinstance(value, list) else bool(value)


def _load_section(load: dict[str, Any] | None, figure: str | None, folder: Path) -> str:
    if not load:
        return ""
    first = next(iter(next(iter(load["experiments"].values()))["variants"].values()))
    band = first.get("band_m", SETTLE_BAND_M)
    parts = [
        "<p>A link-side load torque added to the paper's move (plant.disturbance); the paper names "
        "load-torque variation among the disturbances but gives no values, so these are assumed. Deviation: "
        f"{html.escape(load['deviation'])}. Recovery: time from the onset of a step until the deviation "
        f"stays within {1e3 * band:g} mm.</p>"
    ]
    for name, exp in load["experiments"].items():
        ov = {k.split(".")[-1]: v for k, v in exp["overrides"].items()}
        what = []
        if _nonzero(ov.get("load_torque", 0.0)):
            what.append(f"step of {fmt(ov['load_torque'])} N m")
        if _nonzero(ov.get("sine_amplitude", 0.0)):
            what.append(f"sine of {fmt(ov['sine_amplitude'])} N m at {ov['sine_frequency_hz']:g} Hz")
        rows = [
            [v, fmt(r["peak_deviation_m"], 1e3), fmt(r["rms_deviation_m"], 1e3), fmt(r["peak_time_s"]),
             fmt(r["recovery_time_s"], 1e3), fmt(r["diverged"])]
            for v, r in exp["variants"].items()
        ]  # fmt: skip
        header = [
            "variant",
            "peak deviation [mm]",
            "RMS deviation [mm]",
            "at [s]",
            "recovery [ms]",
            "diverged",
        ]
        start = ov.get("start_s", 0.0)
        parts.append(
            f"<h3>{html.escape(name)}: {' + '.join(what)} (motor 1, 2), from t = {start:g} s</h3>"
            + table(header, rows)
        )
    if figure:
        parts.append(_image(folder, figure))
    return "".join(parts)


def _slip_section(variants: dict[str, dict[str, Any]]) -> str:
    mc = variants["model-correction"]
    if "slip_margin_mps2" not in mc:
        return ""
    limit = mc["wafer_acceleration_limit"]
    ref = mc.get("reference_wafer_acceleration_peak")
    rows = [
        [v, fmt(m["peak_wafer_acceleration"], digits=4), fmt(m["slip_margin_mps2"], digits=3),
         fmt(100 * m["slip_margin_ratio"], digits=3), fmt(m["wafer_slip"])]
        for v, m in variants.items()
    ]  # fmt: skip
    slipping = [v for v, m in variants.items() if m["wafer_slip"]]
    close = [m["slip_margin_ratio"] for v, m in variants.items() if v != "raw"]
    ref_text = ""
    if ref is not None:
        ref_text = (
            f" The reference alone peaks at {ref:.3f} m/s², a margin of {limit - ref:.3f} m/s² "
            f"({100 * (limit - ref) / limit:.1f} % of μg); tracking errors spend it."
        )
    verdict = (
        f"{len(slipping)} of {len(variants)} variants exceed it ({', '.join(slipping)})"
        if slipping
        else "no variant exceeds it"
    )
    header = ["variant", "peak wafer acc. [m/s²]", "slip margin μg − peak [m/s²]", "margin / μg [%]", "slips"]
    lo, hi = 100 * min(close), 100 * max(close)
    return (
        f"<p>A wafer held by friction slips when its acceleration exceeds μg = {limit:.3f} m/s²: {verdict}; "
        f"the variants other than raw end {lo:+.2f} % to {hi:+.2f} % from the limit (margin / μg; negative = "
        f"beyond it).{ref_text}</p>" + table(header, rows)
    )


def _toml_comments(path: Path) -> dict[str, str]:
    """``section.key`` → the comment beside it in a scenario TOML (continuation lines joined)."""
    comments: dict[str, str] = {}
    section, last = "", None
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return comments
    for line in lines:
        head = re.match(r"^\s*\[([^\]]+)\]\s*(?:#\s*(.*))?$", line)
        if head:
            section, last = head.group(1).strip(), None
            continue
        item = re.match(r"^\s*([A-Za-z0-9_]+)\s*=.*?#\s*(.*)$", line)
        if item:
            last = f"{section}.{item.group(1)}" if section else item.group(1)
            comments[last] = item.group(2).strip()
            continue
        if re.match(r"^\s*[A-Za-z0-9_]+\s*=", line):
            last = None
            continue
        more = re.match(r"^\s+#\s*(.*)$", line)
        if more and last is not None:
            comments[last] += " " + more.group(1).strip()
    return comments


def _scenario_table(scenario: dict[str, Any], comments: dict[str, str]) -> str:
    rows = []

    def walk(node: dict[str, Any], prefix: str) -> None:
        for k, v in node.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                note = comments.get(f"{prefix}{k}", "")
                rows.append([f"<code>{prefix}{k}</code>", html.escape(json.dumps(v)), html.escape(note)])

    walk(scenario, "")
    return table(["key", "value", "unit, range and source (the scenario file's comment)"], rows, left=(0, 2))


def _image(folder: Path, name: str) -> str:
    data = base64.b64encode((folder / name).read_bytes()).decode()
    return f'<img alt="{name}" src="data:image/png;base64,{data}">'


def _move_text(scenario: dict[str, Any]) -> str:
    tr = scenario["trajectory"]
    if tr["kind"] == "radial":
        what = f"radial move {tr['r_start']:g} → {tr['r_end']:g} m"
    else:
        what = f"{tr['kind']} move"
    return f"{what} in {tr['duration_s']:g} s ({tr['profile']}), then {tr['settle_s']:g} s of settling"


def _throughput_headline(summary: dict[str, Any] | None) -> list[str]:
    from ddrobot.throughput import throughput_headline

    return throughput_headline(summary)


def _throughput_section(summary: dict[str, Any] | None) -> str:
    """Per controller: the shortest minimum-jerk move that does not slip and the fastest safe move of
    the shipped ``ddrobot throughput`` search, both simulated by this run in the mode's range."""
    if not summary:
        return (
            "<p>Not run (quick mode, another scenario, or no <code>experiments/throughput_result</code>).</p>"
        )

    def num(v: Any, digits: int = 3) -> str:
        return "–" if v is None else f"{v:.{digits}f}"

    rows = []
    for variant, row in summary["variants"].items():
        best = row["best"] or {}
        profile = best.get("profile", {})
        name = profile.get("profile", "–") + (f" + {profile['shaper']} at {profile['shaper_hz']:.3g} Hz"
                                              if profile.get("shaper") else "")  # fmt: skip
        rows.append(
            f"<tr><td>{html.escape(variant)}</td><td>{num(row['baseline_duration_s'])}</td>"
            f"<td>{num(row['baseline_move_and_settle_s'])}</td><td>{html.escape(name)}</td>"
            f"<td>{num(best.get('move_time_s'))}</td><td>{num(best.get('move_and_settle_s'))}</td>"
            f"<td>{num(best.get('peak_acceleration'))}</td><td>{num(best.get('ratio_to_baseline'))}</td>"
            f"<td>{num(best.get('wafers_per_hour'), 0)}</td></tr>"
        )
    band = 1e6 * summary["settle_band_m"]
    return (
        f"<p>Move and settle: from the start of the move until the wafer stays within {band:g} µm of its "
        f"target, the worst of the mode at {', '.join(f'{f:.3g}' for f in summary['mode_hz'])} Hz; safe: "
        f"the wafer's actual peak acceleration ≤ {summary['allowed_acceleration']:.4f} m/s² ((1 − margin) "
        f"μ g) in all of them. The baseline is the paper's minimum-jerk move, stretched by bisection until "
        f"it does not slip; the best moves are those of <code>{html.escape(summary['source'])}</code> "
        f"(<code>ddrobot throughput</code>), simulated again here. The move alone cannot be faster than "
        f"{summary['floor_s']:.3f} s (bang-bang at the allowed acceleration). Wafers per hour: a "
        "pick-and-place cycle of two such moves.</p>"
        "<table><tr><th>feedback</th><th>minimum jerk, no slip [s]</th><th>its move and settle [s]</th>"
        "<th>fastest safe move</th><th>move [s]</th><th>move and settle [s]</th><th>peak wafer acc. "
        "[m/s²]</th><th>× baseline</th><th>wafers/h</th></tr>" + "".join(rows) + "</table>"
    )


def render(folder: Path) -> str:
    """The report's HTML for a reproduce folder (claims recomputed from its metrics.json)."""
    metrics = json.loads((folder / "metrics.json").read_text())
    variants = metrics["variants"]
    loops = metrics.get("loop_stability", {})
    load = metrics.get("load_disturbance")
    claims = evaluate_claims(
        variants["conventional"],
        variants["model-correction"],
        variants.get("raw"),
        loop=loops.get("conventional"),
        load=None if load is None else load["experiments"],
    )
    fair = metrics["fair_comparison"]
    fig = metrics["figures"]
    playback = (
        '<p>Watch the move: <a href="playback.html">playback.html</a> (model correction solid, conventional '
        "ghosted; Meshcat, plays offline).</p>"
        if (folder / "playback.html").is_file()
        else ""
    )
    scenario = read_scenario(folder / "model-correction")
    comments = _toml_comments(Path(metrics["scenario"]))
    c = scenario["controller"]
    mc = variants["model-correction"]
    run_s = mc["sim_time_s"]
    free = mc.get("natural_frequencies_hz", {}).get("free", [])
    parts = [
        "<h1>Model correction control of a direct-drive wafer handler</h1>",
        '<div class="headline">'
        + "".join(
            f"<p>{html.escape(s)}</p>"
            for s in headline(claims, fair, metrics.get("robust_tuning"))
            + study_headline(metrics.get("studies") or {})
            + _throughput_headline(metrics.get("throughput"))
        )
        + "</div>",
        f"<p>Scenario <code>{html.escape(metrics['scenario'])}</code>: {_move_text(scenario)}; "
        f"{metrics['runs']} simulations in {metrics['wall_time_s']:.0f} s. Protocol of this reproduction: "
        "the same "
        f"gains and filter for every loop (PD {c['pd']['bandwidth_hz']:g} Hz, disturbance observer "
        f"{c['dob']['bandwidth_hz']:g} Hz, corrector filter {c['filter']['cutoff_hz']:g} Hz, observer "
        f"{c['observer']['bandwidth_hz']:g} Hz); the conventional loop is model correction with the observer "
        "disconnected (θ̇s = F·raw).</p>",
        playback,
        "<h2>Claims</h2>",
        "<p>The tracking claim is checked at three places along the drive, against the same thresholds: "
        + "; ".join(f"{PLACE_LABELS[p]}: {html.escape(m)}" for p, (_, _, m) in PLACES.items())
        + ". The paper's Figs. 6–7 plot the motor (rotor) tracking error.</p>",
        _claim_lines(claims, variants),
        "<h3>Linear stability at mid-stroke, beside the simulated runs</h3><p>The loop linearized at rest "
        "at "
        f"r = {MID_STROKE_RADIUS:g} m (flexible drive and viscous friction; Coulomb friction and ripple "
        "left out), "
        "discretized with its zero-order hold and closed by each variant's discrete controller "
        f"(<code>ddrobot analyze</code>). A run of {run_s:g} s cannot show a mode that grows by a fraction "
        "of a "
        "percent per period; this can.</p>",
        _stability_table(loops, variants),
        "<h3>Margins, sensitivity, compliance and step responses</h3>",
        _servo_section(metrics.get("servo_analysis"), loops, fig, folder),
        "<h2>Metrics per feedback variant</h2>",
        _variant_table(variants),
        "<h3>RMS velocity error [rad/s] of every estimate, against the true rotor velocity and its "
        "rigid-body part</h3>",
        _velocity_table(variants),
        "<h3>Equivalent time shift of every estimate [ms] (<code>velocity_delay_ms</code>)</h3><p>The shift "
        "s "
        "that best fits estimate(t) ≈ true rotor velocity(t + s) during the move (least squares; negative: "
        "the "
        "estimate lags, positive: it leads), motor 1, 2.</p>",
        _delay_table(variants),
        "<h2>Velocity estimates (Figs. 4–5)</h2><p>Top: the paper's panel, with each estimate's time shift "
        "in "
        "the legend, and a zoom beside it (the shaded span). Bottom: each estimate minus the true rotor "
        f"velocity; the synthetic velocity's residual is the motor-side vibration ({_hz(free)}) that no "
        "band-limited estimate follows.</p>",
        _image(folder, fig["velocity_motor1"]),
        _image(folder, fig["velocity_motor2"]),
        _estimator_section(metrics.get("estimators"), fig.get("estimators"), folder),
        "<h2>Tracking error (Figs. 6–7)</h2><p>Conventional vs model correction at the rotor (θref − "
        "θrotor, the "
        "angle the encoder reads: the paper's motor tracking error) and at the link side (θref − θlink), "
        "then "
        "at the wafer, then the wafer error of every variant.</p>",
        _image(folder, fig["tracking_motor1"]),
        _image(folder, fig["tracking_motor2"]),
        _image(folder, fig["tracking_wafer"]) if "tracking_wafer" in fig else "",
        _image(folder, fig["wafer_error"]),
        "<h2>Load disturbance</h2>",
        _load_section(load, fig.get("load_disturbance"), folder) or "<p>Not run.</p>",
        "<h2>Wafer slip</h2>",
        _slip_section(variants),
        "<h2>Robustness</h2><p>The claims re-evaluated with a payload unknown to the controller, a "
        "different structural mode, and a rotational move; nothing is retuned per row.</p>",
        _robustness_table(metrics["robustness"]) if metrics["robustness"] else "<p>Not run (quick mode).</p>",
        "<h2>Fair comparison: each loop at its own best stable tuning</h2>",
        _fair_section(fair),
        "<h2>Robustly tuned: each loop at its best tuning over a range of plants</h2>",
        _robust_section(metrics.get("robust_tuning"), fair, variants),
        _image(folder, fig["robust_tuning_pareto"]) if "robust_tuning_pareto" in fig else "",
        "<h2>Throughput: the fastest move that keeps the wafer</h2>",
        _throughput_section(metrics.get("throughput")),
        "<h2>What survives the review: protocols × readings of the interfering mode</h2>",
        _studies_section(metrics.get("studies")),
        "<h2>Scenario</h2>",
        _scenario_table(scenario, comments),
    ]
    return page("ddrobot: model correction control", parts)


def write_report(folder: Path) -> Path:
    """Write ``folder/report.html`` atomically; returns its path."""
    return atomic_write_text(folder / "report.html", render(folder))
