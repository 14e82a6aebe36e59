"""ddrobot.claims on hand-made metrics: the three places, stability, vibration, load, slip, the
headline; the fair comparison's stability filter and best-vs-best; no import cycle."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ddrobot.claims import THRESHOLDS, evaluate_claims, headline


def run(scale: float = 1.0, **changes: object) -> dict:
    """Metrics of one run; ``scale`` multiplies every error (conventional = 10 × model correction)."""
    vel = {"filtered": [0.04, 0.04], "observed": [0.01, 0.01], "synthetic": [0.007, 0.007]}
    m = {
        "tracking_error_rms": [1e-4 * scale, 2e-4 * scale],
        "tracking_error_peak": [3e-4 * scale, 4e-4 * scale],
        "link_tracking_error_rms": [1.5e-4 * scale, 2.5e-4 * scale],
        "link_tracking_error_peak": [5e-4 * scale, 6e-4 * scale],
        "wafer_error_rms_m": 1e-4 * scale,
        "wafer_error_peak_m": 2e-4 * scale,
        "diverged": False,
        "velocity_error_rms": vel,
        "velocity_error_rms_rigid": vel,
        "post_move_wafer_distance_rms_m": 1e-5 * scale,
        "post_move_wafer_distance_peak_m": 3e-5 * scale,
        "settling_time_s": 0.0 if scale == 1.0 else 0.035,
        "residual_vibration_m": 2e-5 * scale,
        "wafer_acceleration_limit": 2.942,
        "peak_wafer_acceleration": 2.9,
        "slip_margin_mps2": 0.042,
        "slip_margin_ratio": 0.042 / 2.942,
        "wafer_slip": False,
    }
    m.update(changes)
    return m


def test_tracking_claim_at_three_places_with_the_same_thresholds() -> None:
    conventional = run(12.0, link_tracking_error_rms=[9.2 * 1.5e-4, 5.8 * 2.5e-4], wafer_error_rms_m=6.7e-4)
    claims = evaluate_claims(conventional, run())
    rotor, link, wafer = (claims[k] for k in ("tracking_improvement", "tracking_improvement_link",
                                               "tracking_improvement_wafer"))  # fmt: skip
    assert rotor["holds"] and rotor["peak_holds"] and rotor["rms"] == pytest.approx([12.0, 12.0])
    assert not link["holds"] and link["peak_holds"] and link["rms"] == pytest.approx([9.2, 5.8])
    assert not wafer["holds"] and wafer["rms"] == pytest.approx(6.7) and wafer["peak"] == pytest.approx(12.0)
    for c in (rotor, link, wafer):
        assert (c["rms_threshold"], c["peak_threshold"]) == (
            THRESHOLDS["tracking_rms"],
            THRESHOLDS["tracking_peak"],
        )
    text = headline(claims)[0]
    assert "holds at the rotor but not at the link side or at the wafer" in text, text
    assert "at the link side RMS 9.2×, 5.8×" in text and "at the wafer RMS 6.7×" in text
    everywhere = headline(evaluate_claims(run(12.0), run()))[0]
    assert "holds at every place measured" in everywhere
    # an older metrics.json without the link-side metrics: that claim is left out, not failed
    old = {k: v for k, v in run().items() if not k.startswith("link_")}
    assert "tracking_improvement_link" not in evaluate_claims(old, old)


def test_stability_claim_uses_the_linear_loop() -> None:
    unstable = {"stable": False, "spectral_radius": 1.00012,
                "least_damped": [{"frequency_hz": 15.5, "damping": -0.0025}]}  # fmt: skip
    claims = evaluate_claims(run(12.0), run(), loop=unstable)
    stab = claims["conventional_stable"]
    assert stab["simulated_stable"] and stab["linear_stable"] is False and not stab["holds"]
    lines = headline(claims)
    assert "unstable" in lines[1] and "1.00012" in lines[1] and "15.5 Hz" in lines[1]
    assert evaluate_claims(run(12.0), run(), loop={**unstable, "stable": True})["conventional_stable"][
        "holds"
    ]
    assert evaluate_claims(run(12.0), run())["conventional_stable"][
        "holds"
    ]  # no linear view: the run decides
    assert len(headline(evaluate_claims(run(12.0), run()))) == 1  # nothing to warn about


def test_vibration_load_and_slip_claims() -> None:
    claims = evaluate_claims(run(12.0), run())
    vib = claims["vibration_suppression"]
    assert vib["holds"] and vib["post_move_rms_ratio"] == pytest.approx(12.0) and vib["threshold_assumed"]
    slower = evaluate_claims(run(12.0, settling_time_s=0.0), run(settling_time_s=0.01))
    assert not slower["vibration_suppression"]["holds"]  # settles later than conventional

    def exp(conv: float, mc: float) -> dict:
        return {"variants": {
            "conventional": {"peak_deviation_m": conv, "diverged": False},
            "model-correction": {"peak_deviation_m": mc, "diverged": False},
        }}  # fmt: skip

    load = evaluate_claims(run(12.0), run(), load={"step": exp(2e-3, 1e-3), "sine": exp(1e-3, 1e-3)})
    assert load["load_disturbance"]["holds"]  # no worse anywhere
    load = evaluate_claims(run(12.0), run(), load={"step": exp(2e-3, 1e-3), "sine": exp(0.8e-3, 1e-3)})
    ld = load["load_disturbance"]
    assert not ld["holds"] and ld["peak_deviation_ratio"]["sine"] == pytest.approx(0.8)
    slip = evaluate_claims(run(12.0, wafer_slip=True, slip_margin_mps2=-0.02), run())["no_slip"]
    assert not slip["holds"] and slip["margin_mps2"]["conventional"] == -0.02


def test_fair_comparison_excludes_linearly_unstable_points_and_compares_best_vs_best() -> None:
    from ddrobot.reproduce import FAIR_GRID, FAIR_GRID_MODEL_CORRECTION, fair_comparison

    def m(rms: float, wafer: float) -> dict:
        return {
            "tracking_error_rms": [rms, rms],
            "diverged": False,
            "saturated": False,
            "wafer_error_rms_m": wafer,
        }

    def name(variant: str, grid: dict, i: int) -> str:
        return f"{variant}|" + ",".join(f"{v[i % len(v)]:g}" for v in grid.values())

    best_unstable, best_stable = name("conventional", FAIR_GRID, 0), name("conventional", FAIR_GRID, 1)
    mc = name("model-correction", FAIR_GRID_MODEL_CORRECTION, 1)
    results = {best_unstable: m(1e-5, 1e-5), best_stable: m(3e-4, 2e-5), mc: m(1e-4, 4e-5)}
    linear = {best_unstable: {"stable": False, "spectral_radius": 1.001},
              best_stable: {"stable": True, "spectral_radius": 0.99},
              mc: {"stable": True, "spectral_radius": 0.98}}  # fmt: skip
    fair = fair_comparison(results, m(2e-4, 5e-5), linear, protocol=m(2.4e-3, 6e-4))
    conv = fair["conventional"]
    assert conv["linearly_unstable"] == 1 and conv["admissible"] == 1 and conv["spectral_radius"] == 0.99
    assert conv["ratio"] == pytest.approx(1.5) and conv["ratio_best_vs_best"] == pytest.approx(3.0)
    assert conv["wafer_ratio_best_vs_best"] == pytest.approx(0.5)
    assert fair["protocol_ratio"] == pytest.approx(12.0)
    lines = headline(evaluate_claims(run(12.0), run()), fair)
    assert "3× (worst-motor rotor RMS), against 12× under the shared-gain protocol" in lines[-1], lines[-1]


def test_report_does_not_import_reproduce() -> None:
    code = "import sys, ddrobot.report; print('ddrobot.reproduce' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
