"""report.html of ``ddrobot reproduce``: one self-contained page computed from metrics.json."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

from ddrobot.atomic import atomic_write_text
from ddrobot.metrics import ESTIMATES
from ddrobot.reproduce import evaluate_claims
from ddrobot.results import read_scenario

CSS = """
body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:1em 0;font-size:13px;display:block;overflow-x:auto}
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.ok{color:#0a0;font-weight:bold}.fail{color:#c00;font-weight:bold}
img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}
code{background:#f3f3f3;padding:1px 4px}
"""


def _fmt(v: Any, scale: float = 1.0, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list):
        return ", ".join(_fmt(x, scale, digits) for x in v)
    return f"{scale * v:.{digits}g}"


def _verdict(holds: bool) -> str:
    return '<span class="ok">holds</span>' if holds else '<span class="fail">fails</span>'


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f'<th class="{"l" if i == 0 else ""}">{h}</th>' for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(f'<td class="{"l" if i == 0 else ""}">{c}</td>' for i, c in enumerate(r)) + "</tr>"
        for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _claim_lines(claims: dict[str, Any], loops: dict[str, Any]) -> str:
    ti, sv = claims["tracking_improvement"], claims["synthetic_vs_best_other"]
    svr = claims["synthetic_vs_best_other_rigid"]
    items = [
        f"RMS tracking improvement, conventional / model correction: {_fmt(ti['rms'])} "
        f"(motor 1, 2; threshold ≥ {ti['rms_threshold']:g}): {_verdict(ti['holds'])}",
        f"Peak tracking improvement: {_fmt(ti['peak'])} (threshold ≥ {ti['peak_threshold']:g}): "
        f"{_verdict(ti['peak_holds'])}",
        f"Synthetic velocity error / min(filtered, observed): {_fmt(sv['value'])} "
        f"(threshold &lt; {sv['threshold']:g}): {_verdict(sv['holds'])}",
        f"The same against the rigid-body velocity ({svr['reference']}): {_fmt(svr['value'])}: "
        f"{_verdict(svr['holds'])}. The difference between the two is the rotor's vibration at its "
        "motor-side resonances (300–450 Hz), excited by encoder noise through the loop: every band-limited "
        "estimator misses it, by design, and it sets a floor under all of their errors.",
        f"Conventional loop stable (does not diverge in the run): "
        f"{_verdict(claims['conventional_stable']['holds'])}" + _linear_note(loops.get("conventional")),
    ]
    if "raw_vibrates" in claims:
        rv = claims["raw_vibrates"]
        what = (
            "diverged"
            if rv["diverged"]
            else f"RMS error {_fmt(rv['rms_vs_model_correction'])}× model correction"
        )
        items.append(
            f"Raw-velocity feedback vibrates or diverges ({what}; threshold ≥ {rv['threshold']:g}×): "
            f"{_verdict(rv['holds'])}"
        )
    return "<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>"


def _linear_note(loop: dict[str, Any] | None) -> str:
    if loop is None or loop["stable"] or not loop["least_damped"]:
        return ""
    mode = loop["least_damped"][0]
    return (
        f". Linearized, though, it is unstable: a {mode['frequency_hz']:.1f} Hz mode with damping "
        f"{mode['damping']:.3f} grows too slowly to show in 1.5 s (see Linear stability)"
    )


def _variant_table(variants: dict[str, dict[str, Any]]) -> str:
    rows = [
        [
            name, _fmt(m["tracking_error_rms"], 1e3), _fmt(m["tracking_error_peak"], 1e3),
            _fmt(m["wafer_error_peak_m"], 1e3), _fmt(m["settling_time_s"], 1e3),
            _fmt(m["move_and_settle_time_s"]), _fmt(m["peak_twist_rad"], 1e3), _fmt(m["rms_torque"]),
            _fmt(m["peak_wafer_acceleration"]), _fmt(m["diverged"]),
        ]
        for name, m in variants.items()
    ]  # fmt: skip
    return _table(
        ["variant", "tracking RMS [mrad]", "tracking peak [mrad]", "wafer peak error [mm]",
         "settling (0.1 mm) [ms]", "move+settle (50 µm) [s]", "peak twist [mrad]", "RMS torque [N m]",
         "peak wafer acc. [m/s²]", "diverged"],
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
            rows.append([f"{name} ({label})", *(_fmt(v.get(e)) for e in ESTIMATES)])
    return _table(["run (reference)", *ESTIMATES], rows)


def _stability_table(loops: dict[str, dict[str, Any]]) -> str:
    rows = []
    for name, loop in loops.items():
        worst = loop["least_damped"][0] if loop["least_damped"] else None
        rows.append([
            name, _verdict(loop["stable"]).replace("holds", "stable").replace("fails", "unstable"),
            f"{loop['spectral_radius']:.5f}",
            "—" if worst is None else f"{worst['frequency_hz']:.1f} Hz, ζ = {worst['damping']:.3f}",
        ])  # fmt: skip
    return _table(["feedback", "linear loop", "max |z|", "least-damped pole"], rows)


def _robustness_table(rows: list[dict[str, Any]]) -> str:
    out = []
    for row in rows:
        c = evaluate_claims(row["conventional"], row["model-correction"])
        ti, sv = c["tracking_improvement"], c["synthetic_vs_best_other"]
        out.append([
            html.escape(row["name"]), _fmt(ti["rms"]), _verdict(ti["holds"]), _fmt(ti["peak"]),
            _verdict(ti["peak_holds"]), _fmt(sv["value"]), _verdict(sv["holds"]),
            _fmt(row["conventional"]["diverged"]),
        ])  # fmt: skip
    return _table(
        [
            "case",
            "RMS improvement",
            "≥ 10",
            "peak improvement",
            "≥ 5",
            "synthetic ratio",
            "< 0.75",
            "conventional diverged",
        ],
        out,
    )


def _fair_section(fair: dict[str, Any] | None) -> str:
    if fair is None:
        return "<p>Not run (quick mode).</p>"
    grid = "; ".join(f"<code>{k}</code> ∈ {v}" for k, v in fair["grid"].items())
    rows = []
    for variant in ("conventional", "notch"):
        f = fair[variant]
        best = (
            "none admissible"
            if f["best"] is None
            else ", ".join(f"{k.split('.')[-2]} {v:g} Hz" for k, v in f["best"].items())
        )
        edge = ", ".join(k.split(".")[-2] for k in f.get("best_on_grid_edge", [])) or "no"
        rows.append(
            [
                variant,
                best,
                edge,
                _fmt(f.get("tracking_error_rms"), 1e3),
                _fmt(f["ratio"]),
                str(f["admissible"]),
            ]
        )
    return (
        f"<p>Each baseline gets its own best gains and filter from the grid {grid}; the objective is the "
        "lowest worst-motor RMS tracking error among runs that neither diverge nor saturate (a run "
        "stops at its first clipped torque). Model "
        f"correction stays at its defaults (worst-motor RMS {_fmt(fair['model_correction_worst_rms'], 1e3)} "
        "mrad). Ratio = tuned baseline / model correction.</p>"
        + _table(
            [
                "baseline",
                "best grid point",
                "on the grid's edge",
                "tracking RMS [mrad]",
                "ratio to model correction",
                "admissible runs",
            ],
            rows,
        )
    )


def _scenario_table(scenario: dict[str, Any]) -> str:
    rows = []

    def walk(node: dict[str, Any], prefix: str) -> None:
        for k, v in node.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                rows.append([f"<code>{prefix}{k}</code>", html.escape(json.dumps(v))])

    walk(scenario, "")
    return _table(["key", "value"], rows)


def _image(folder: Path, name: str) -> str:
    data = base64.b64encode((folder / name).read_bytes()).decode()
    return f'<img alt="{name}" src="data:image/png;base64,{data}">'


def render(folder: Path) -> str:
    """The report's HTML for a reproduce folder (claims recomputed from its metrics.json)."""
    metrics = json.loads((folder / "metrics.json").read_text())
    variants = metrics["variants"]
    claims = evaluate_claims(variants["conventional"], variants["model-correction"], variants.get("raw"))
    fig = metrics["figures"]
    playback = (
        '<p>Watch the move: <a href="playback.html">playback.html</a> (model correction solid, conventional '
        "ghosted; Meshcat, plays offline).</p>"
        if (folder / "playback.html").is_file()
        else ""
    )
    scenario = read_scenario(folder / "model-correction")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>ddrobot: model correction control"
        f"</title><style>{CSS}</style></head><body>",
        "<h1>Model correction control of a direct-drive wafer handler</h1>",
        f"<p>Scenario <code>{html.escape(metrics['scenario'])}</code>: radial move 0.2 → 0.7 m, "
        f"{metrics['runs']} simulations in {metrics['wall_time_s']:.0f} s. Paper's protocol: the same gains "
        "and filter for both loops; the conventional loop is model correction with the observer disconnected "
        "(θ̇s = F·raw).</p>",
        playback,
        "<h2>Claims</h2>",
        _claim_lines(claims, metrics.get("loop_stability", {})),
        "<h2>Metrics per feedback variant</h2>",
        _variant_table(variants),
        "<h3>RMS velocity error [rad/s] of every estimate, against the true rotor velocity and its "
        "rigid-body part</h3>",
        _velocity_table(variants),
        "<h3>Linear stability at mid-stroke</h3><p>The loop linearized at rest at r = 0.45 m (flexible "
        "drive and viscous friction; Coulomb friction and ripple left out), discretized with its "
        "zero-order hold and closed by each variant's discrete controller (<code>ddrobot analyze</code>). "
        "A run of 1.5 s cannot show a mode that grows by a fraction of a percent per period; this can.</p>",
        _stability_table(metrics["loop_stability"]),
        "<h2>Velocity estimates (Figs. 4–5)</h2>",
        _image(folder, fig["velocity_motor1"]),
        _image(folder, fig["velocity_motor2"]),
        "<h2>Tracking error (Figs. 6–7)</h2>",
        _image(folder, fig["tracking_motor1"]),
        _image(folder, fig["tracking_motor2"]),
        _image(folder, fig["wafer_error"]),
        "<h2>Robustness</h2><p>The claims re-evaluated with a payload unknown to the controller, a "
        "different structural mode, and a rotational move; nothing is retuned per row.</p>",
        _robustness_table(metrics["robustness"]) if metrics["robustness"] else "<p>Not run (quick mode).</p>",
        "<h2>Fair comparison</h2>",
        _fair_section(metrics["fair_comparison"]),
        "<h2>Scenario</h2>",
        _scenario_table(scenario),
        "</body></html>",
    ]
    return "\n".join(parts)


def write_report(folder: Path) -> Path:
    """Write ``folder/report.html`` atomically; returns its path."""
    return atomic_write_text(folder / "report.html", render(folder))
