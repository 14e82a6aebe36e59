"""The paper's claims evaluated from run metrics (docs/experiment.md).

One function, :func:`evaluate_claims`, used by ``ddrobot reproduce`` on the fresh runs and by the
report on ``metrics.json``, so the report can never disagree with the data. Every claim carries
its verdict against the thresholds in :data:`THRESHOLDS`; :func:`headline` puts the verdicts into
the sentences the report opens with.

The tracking claim is evaluated at three places along the drive: the rotor (θref − θrotor, the
angle the encoder reads: the paper's "motor tracking error"), the link side (θref − θlink, after
the flexible drive) and the wafer (its distance to the reference), against the same thresholds.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ASSUMED_THRESHOLDS",
    "PLACES",
    "PLACE_KEYS",
    "PLACE_LABELS",
    "THRESHOLDS",
    "evaluate_claims",
    "headline",
    "study_headline",
    "tracking_claim",
]

# The paper's claims as thresholds: "an order of magnitude" read as ≥ 10× RMS and ≥ 5× peak; the
# synthetic velocity "smallest error" as < 0.75× the better of filtered and observed. The paper
# gives no number for vibration or load disturbances: those thresholds (no worse than the
# conventional loop) are assumed and say so where they are shown.
THRESHOLDS = {
    "tracking_rms": 10.0,
    "tracking_peak": 5.0,
    "synthetic_ratio": 0.75,
    "raw_vibration": 10.0,
    "vibration_ratio": 1.0,
    "load_ratio": 1.0,
}
ASSUMED_THRESHOLDS = ("vibration_ratio", "load_ratio")
# place → (RMS metric, peak metric, what is measured)
PLACES = {
    "rotor": ("tracking_error_rms", "tracking_error_peak", "θref − θrotor, the encoder's angle"),
    "link": ("link_tracking_error_rms", "link_tracking_error_peak", "θref − θlink, after the flexible drive"),
    "wafer": ("wafer_error_rms_m", "wafer_error_peak_m", "distance of the wafer to its reference"),
}
PLACE_KEYS = {
    "rotor": "tracking_improvement",
    "link": "tracking_improvement_link",
    "wafer": "tracking_improvement_wafer",
}
PLACE_LABELS = {"rotor": "at the rotor", "link": "at the link side", "wafer": "at the wafer"}


def _ratio(num: list[float], den: list[float]) -> list[float | None]:
    return [n / d if d > 0 else None for n, d in zip(num, den, strict=True)]


def _holds(values: list[float | None], threshold: float, above: bool) -> bool:
    return all(v is not None and (v >= threshold if above else v < threshold) for v in values)


def _as_list(value: Any) -> list[float]:
    return list(value) if isinstance(value, list | tuple) else [value]


def _synthetic_ratio(errors: dict[str, list[float]]) -> list[float | None]:
    best_other = [min(f, o) for f, o in zip(errors["filtered"], errors["observed"], strict=True)]
    return _ratio(errors["synthetic"], best_other)


def tracking_claim(
    conventional: dict[str, Any], correction: dict[str, Any], place: str
) -> dict[str, Any] | None:
    """Conventional / model-correction RMS and peak tracking error at one place (None if not logged)."""
    rms_key, peak_key, measured = PLACES[place]
    if rms_key not in conventional or rms_key not in correction:
        return None
    rms = _ratio(_as_list(conventional[rms_key]), _as_list(correction[rms_key]))
    peak = _ratio(_as_list(conventional[peak_key]), _as_list(correction[peak_key]))
    stable = not (conventional["diverged"] or correction["diverged"])
    scalar = not isinstance(conventional[rms_key], list)
    return {
        "place": place,
        "measured": measured,
        "rms": rms[0] if scalar else rms,
        "peak": peak[0] if scalar else peak,
        "rms_threshold": THRESHOLDS["tracking_rms"],
        "peak_threshold": THRESHOLDS["tracking_peak"],
        "holds": stable and _holds(rms, THRESHOLDS["tracking_rms"], True),
        "peak_holds": stable and _holds(peak, THRESHOLDS["tracking_peak"], True),
    }


def _stability(conventional: dict[str, Any], loop: dict[str, Any] | None) -> dict[str, Any]:
    simulated = not conventional["diverged"]
    out: dict[str, Any] = {"simulated_stable": simulated, "linear_stable": None, "holds": simulated}
    if loop is not None:
        out.update(
            linear_stable=loop["stable"],
            spectral_radius=loop["spectral_radius"],
            least_damped=loop["least_damped"][0] if loop["least_damped"] else None,
            holds=simulated and loop["stable"],
        )
    return out


def _vibration(conventional: dict[str, Any], correction: dict[str, Any]) -> dict[str, Any] | None:
    key = "post_move_wafer_distance_rms_m"
    if key not in conventional or key not in correction:
        return None
    c, m = conventional[key], correction[key]
    ratio = None if c is None or m is None or m <= 0 else c / m
    peak_c, peak_m = (
        conventional["post_move_wafer_distance_peak_m"],
        correction["post_move_wafer_distance_peak_m"],
    )
    peak_ratio = None if peak_c is None or peak_m is None or peak_m <= 0 else peak_c / peak_m
    settle_c, settle_m = conventional["settling_time_s"], correction["settling_time_s"]
    settles_no_later = settle_m is not None and (settle_c is None or settle_m <= settle_c)
    threshold = THRESHOLDS["vibration_ratio"]
    return {
        "post_move_rms_ratio": ratio,
        "post_move_peak_ratio": peak_ratio,
        "settling_time_s": {"conventional": settle_c, "model-correction": settle_m},
        "residual_vibration_m": {
            "conventional": conventional["residual_vibration_m"],
            "model-correction": correction["residual_vibration_m"],
        },
        "threshold": threshold,
        "threshold_assumed": True,
        "holds": not correction["diverged"] and _holds([ratio], threshold, True) and settles_no_later,
    }


def _load(load: dict[str, Any]) -> dict[str, Any]:
    threshold = THRESHOLDS["load_ratio"]
    ratios: dict[str, float | None] = {}
    for name, experiment in load.items():
        runs = experiment["variants"]
        c, m = runs["conventional"], runs["model-correction"]
        num, den = c["peak_deviation_m"], m["peak_deviation_m"]
        usable = not (c["diverged"] or m["diverged"]) and num is not None and den is not None and den > 0
        ratios[name] = num / den if usable else None
    return {
        "peak_deviation_ratio": ratios,
        "threshold": threshold,
        "threshold_assumed": True,
        "holds": _holds(list(ratios.values()), threshold, True),
    }


def _slip(conventional: dict[str, Any], correction: dict[str, Any]) -> dict[str, Any] | None:
    if "slip_margin_mps2" not in correction or "slip_margin_mps2" not in conventional:
        return None
    runs = {"model-correction": correction, "conventional": conventional}
    return {
        "limit_mps2": correction["wafer_acceleration_limit"],
        "reference_peak_mps2": correction.get("reference_wafer_acceleration_peak"),
        "margin_mps2": {k: m["slip_margin_mps2"] for k, m in runs.items()},
        "margin_ratio": {k: m["slip_margin_ratio"] for k, m in runs.items()},
        "holds": all(not m["wafer_slip"] for m in runs.values()),
    }


def evaluate_claims(
    conventional: dict[str, Any],
    correction: dict[str, Any],
    raw: dict[str, Any] | None = None,
    *,
    loop: dict[str, Any] | None = None,
    load: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The paper's claims from two (or three) runs' metrics.

    ``tracking_improvement`` (rotor), ``tracking_improvement_link``, ``tracking_improvement_wafer``:
    conventional / model-correction RMS and peak tracking error (per motor; the wafer's is one
    number), ≥ 10 and ≥ 5. ``synthetic_vs_best_other``: synthetic RMS velocity error over the
    smaller of the filtered and observed ones, in the model-correction run (< 0.75), against the
    true rotor velocity and (``_rigid``) against its rigid-body part. ``conventional_stable``: the
    run does not diverge and (with ``loop``, the conventional loop's :func:`~ddrobot.analysis.pole_summary`)
    its linearized closed loop is stable. With ``raw``: raw velocity feedback vibrates (RMS tracking
    error ≥ 10× model correction) or diverges. ``vibration_suppression``: no more wafer motion after
    the move (RMS distance to the target) and settling into the 0.1 mm band (``settling_time_s``) no
    later than conventional. With ``load`` (the reproduce job's
    ``load_disturbance.experiments``): model correction's peak deviation is no larger than
    conventional's in every experiment. ``no_slip``: neither run's wafer acceleration exceeds μg.
    Claims whose metrics are missing (an older metrics.json) are left out.
    """
    synthetic, synthetic_rigid = (
        _synthetic_ratio(correction[key]) for key in ("velocity_error_rms", "velocity_error_rms_rigid")
    )
    claims: dict[str, Any] = {}
    for place, key in PLACE_KEYS.items():
        claim = tracking_claim(conventional, correction, place)
        if claim is not None:
            claims[key] = claim
    claims["synthetic_vs_best_other"] = {
        "value": synthetic,
        "threshold": THRESHOLDS["synthetic_ratio"],
        "holds": not correction["diverged"] and _holds(synthetic, THRESHOLDS["synthetic_ratio"], False),
    }
    claims["synthetic_vs_best_other_rigid"] = {
        "value": synthetic_rigid,
        "threshold": THRESHOLDS["synthetic_ratio"],
        "reference": "rotor velocity low-passed at 100 Hz (zero phase): the rigid-body part",
        "holds": not correction["diverged"] and _holds(synthetic_rigid, THRESHOLDS["synthetic_ratio"], False),
    }
    claims["conventional_stable"] = _stability(conventional, loop)
    if raw is not None:
        vib = _ratio(raw["tracking_error_rms"], correction["tracking_error_rms"])
        claims["raw_vibrates"] = {
            "diverged": raw["diverged"],
            "rms_vs_model_correction": vib,
            "threshold": THRESHOLDS["raw_vibration"],
            "holds": raw["diverged"] or _holds(vib, THRESHOLDS["raw_vibration"], True),
        }
    for key, value in (
        ("vibration_suppression", _vibration(conventional, correction)),
        ("load_disturbance", _load(load) if load else None),
        ("no_slip", _slip(conventional, correction)),
    ):
        if value is not None:
            claims[key] = value
    return claims


def _x(values: Any) -> str:
    return ", ".join("—" if v is None else f"{v:.2g}×" if v < 10 else f"{v:.0f}×" for v in _as_list(values))


def _quantity(metric: str, value: float) -> str:
    """A metric's value in the unit its name ends with (m as mm, s as ms)."""
    if metric.endswith("_m"):
        return f"{1e3 * value:.3g} mm"
    if metric.endswith("_s"):
        return f"{1e3 * value:.3g} ms"
    return f"{value:.3g}"


def headline(
    claims: dict[str, Any], fair: dict[str, Any] | None = None, robust: dict[str, Any] | None = None
) -> list[str]:
    """The report's opening sentences (plain text): where the tracking claim holds, and whether
    the shared-gain baseline is stable, with the best-vs-best ratio beside the protocol's and, with
    ``robust`` (:func:`ddrobot.reproduce.robust_tuning_summary`), the robustly tuned comparison."""
    places = [(p, claims[k]) for p, k in PLACE_KEYS.items() if k in claims]
    holds = [p for p, c in places if c["holds"] and c["peak_holds"]]
    fails = [p for p, c in places if p not in holds]
    rotor = claims.get("tracking_improvement")
    thresholds = f"≥ {THRESHOLDS['tracking_rms']:g}× RMS and ≥ {THRESHOLDS['tracking_peak']:g}× peak"
    detail = "; ".join(f"{PLACE_LABELS[p]} RMS {_x(c['rms'])}, peak {_x(c['peak'])}" for p, c in places)
    if not fails:
        where = "holds at every place measured"
    elif not holds:
        where = "fails at every place measured"
    else:
        where = (
            f"holds {' and '.join(PLACE_LABELS[p] for p in holds)} but not "
            f"{' or '.join(PLACE_LABELS[p] for p in fails)}"
        )
    lines = [
        f"The paper's order-of-magnitude tracking improvement ({thresholds}, conventional / model "
        f"correction, on both motors) {where}: {detail}."
    ]
    stab = claims.get("conventional_stable", {})
    if stab.get("linear_stable") is False:
        mode = stab.get("least_damped")
        where_mode = (
            ""
            if mode is None
            else f": a {mode['frequency_hz']:.1f} Hz mode with damping ratio {mode['damping']:.4f}"
        )
        lines.append(
            "The shared-gain baseline is unstable: the conventional loop, linearized at mid-stroke, has a "
            f"pole outside the unit circle (max |z| = {stab['spectral_radius']:.5f}{where_mode})"
            + (
                ", which grows too slowly to make the simulated move diverge."
                if stab.get("simulated_stable")
                else "; the simulated move diverges."
            )
        )
    if fair is not None and rotor is not None:
        protocol = fair.get("protocol_ratio")
        conv = fair.get("conventional", {})
        mc = fair.get("model-correction", {})
        if conv.get("best") is not None and protocol is not None:
            text = (
                f"Each loop at its own best stable tuning, conventional / model correction is "
                f"{_x(conv.get('ratio_best_vs_best') or conv['ratio'])} (worst-motor rotor RMS), against "
                f"{_x(protocol)} under the shared-gain protocol"
            )
            if mc.get("best") is not None and conv.get("wafer_ratio_best_vs_best") is not None:
                text += f"; the same tunings give {_x(conv['wafer_ratio_best_vs_best'])} at the wafer (RMS)"
                if conv.get("wafer_ratio_best_for_wafer") is not None:
                    text += (
                        f", and {_x(conv['wafer_ratio_best_for_wafer'])} with each loop tuned for the wafer"
                    )
            lines.append(text + ".")
    if robust is not None and robust.get("ratio") is not None:
        mc, other = robust["variants"]["model-correction"], robust["variants"][robust["best_other"]]
        which = "worst-case" if robust["aggregate"] == "worst" else robust["aggregate"]
        lines.append(
            f"Each loop robustly tuned for {robust['cases']} plant cases ({robust['case_spans']}) with "
            f"{robust['constraint_text']} in every case, the {which} {robust['metric']} is "
            f"{_quantity(robust['metric'], mc['objective'])} with model correction against "
            f"{_quantity(robust['metric'], other['objective'])} with the best other loop "
            f"({robust['best_other']}): {robust['best_other']} / model correction = {robust['ratio']:.2g}×."
        )
    return lines


def _join(names: list[str]) -> str:
    if not names:
        return "none of them"
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def study_headline(studies: dict[str, Any]) -> list[str]:
    """The sentences on what survives the review: the tracking claim at each place, best vs best
    and robustly tuned, under every protocol × reading of the interfering mode
    (:func:`ddrobot.reproduce.study_summary`)."""
    if not studies:
        return []
    lines = []
    held = {
        place: [k for k, s in studies.items() if s["claims"].get(key, {}).get("holds")
                and s["claims"].get(key, {}).get("peak_holds")]
        for place, key in PLACE_KEYS.items()
    }  # fmt: skip
    filtered = any(s.get("reference_filtered") for s in studies.values())
    lines.append(
        f"Under {len(studies)} combinations of protocol (paper / engineer: compliance feedforward for every "
        "loop), reading of the 22 Hz mode (drive / distal)"
        + (" and reference velocity (unfiltered, the paper's; filtered-reference: through the same F as the "
           "measured velocity in the conventional and notch loops)" if filtered else "")
        + ", the order-of-magnitude claim holds "
        + "; ".join(f"{PLACE_LABELS[p]} under {_join(k)}" for p, k in held.items())
        + "."
    )  # fmt: skip
    rotor = {
        k: s["claims"]["tracking_improvement"]["rms"]
        for k, s in studies.items() if s.get("reference_filtered") and "tracking_improvement" in s["claims"]
    }  # fmt: skip
    if rotor:
        lines.append(
            "With the reference velocity filtered like the measured one (a drive engineer's conventional "
            "loop, controller.filter.on_reference), shared gains, rotor RMS conventional / model correction "
            "(motor 1, 2): "
            + ", ".join(f"{k.removesuffix('/filtered-reference')} {_x(v)}" for k, v in rotor.items())
            + "."
        )  # fmt: skip
    wafer = {
        k: s["claims"]["tracking_improvement_wafer"]["rms"]
        for k, s in studies.items() if "tracking_improvement_wafer" in s["claims"]
    }  # fmt: skip
    if wafer:
        lines.append(
            "Shared gains, wafer RMS conventional / model correction: "
            + ", ".join(f"{k} {_x(v)}" for k, v in wafer.items())
            + "."
        )
    best = {}
    for k, s in studies.items():
        conv = (s.get("fair_comparison") or {}).get("conventional") or {}
        if conv.get("wafer_ratio_best_vs_best") is not None:
            best[k] = conv["wafer_ratio_best_vs_best"]
    if best:
        lines.append(
            "Each loop at its own best stable tuning, wafer RMS conventional / model correction: "
            + ", ".join(f"{k} {_x(v)}" for k, v in best.items())
            + "."
        )
    robust = []
    for k, s in studies.items():
        r = s.get("robust_tuning")
        if r is None or r.get("ratio") is None:
            continue
        verdict = "better" if r["ratio"] > 1 else "worse"
        factor = r["ratio"] if r["ratio"] > 1 else 1 / r["ratio"]
        wins = sum(
            1 for row in s.get("robust_cases", [])
            if row.get("model-correction") is not None
            and all(row.get(v) is None or row["model-correction"] <= row[v] for v in r["variants"])
        )  # fmt: skip
        borrowed = [n for n, v in r["variants"].items() if v.get("from_paper_tuning")]
        note = f" ({', '.join(borrowed)}: the paper protocol's tuning, C = 0, beat its own search)"
        note = note if borrowed else ""
        robust.append(
            f"{k}: model correction {factor:.2g}× {verdict} than {r['best_other']} in the worst case, "
            f"lowest in {wins} of {len(s.get('robust_cases', []))} cases{note}"
        )
    if robust:
        lines.append("Robustly tuned (worst-case wafer RMS over the plant cases): " + "; ".join(robust) + ".")
    return lines
