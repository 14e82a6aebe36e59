"""Step responses and tuning guidance (ddrobot.analysis): the step figures of a textbook second-order
response against their closed forms, the linearized reference step against the nonlinear simulation
of a small ``trajectory.kind = "step"``, and the guidance's bounds against the criteria themselves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddrobot import scenario as sc
from ddrobot.analysis import (
    linear_system,
    radial_step,
    reference_step,
    step_figures,
    tuning_guidance,
)


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_step_figures_of_a_second_order_response_match_closed_forms(zeta: float) -> None:
    wn = 2 * np.pi * 5.0
    t = np.linspace(0, 3.0, 300001)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    got = step_figures(y, t)
    assert got["overshoot_pct"] == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)),
                                                 abs=1e-3)  # fmt: skip
    # 2 % settling: the last crossing of the band lies under the envelope exp(-ζ ωn t)/sqrt(1-ζ²) = 0.02
    envelope = -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
    assert 0.75 * envelope <= 1e-3 * got["settling_time_ms"] <= envelope
    assert got["final"] == pytest.approx(1.0, abs=1e-9)


def test_step_figures_of_a_first_order_response() -> None:
    tau = 0.02
    t = np.linspace(0, 1.0, 100001)
    got = step_figures(1 - np.exp(-t / tau), t)
    assert got["overshoot_pct"] == 0.0
    assert got["rise_time_ms"] == pytest.approx(1e3 * tau * math.log(9), rel=1e-3)  # ln(0.9/0.1)
    assert got["settling_time_ms"] == pytest.approx(1e3 * tau * math.log(50), rel=1e-3)


@pytest.mark.parametrize("feedback", ["model-correction", "observer"])  # the others: linearly unstable
def test_reference_step_of_the_linear_loop_matches_the_simulation_at_small_amplitude(feedback: str) -> None:
    from ddrobot.simulation import simulate

    amplitude = 1e-5  # m: small, so the loop stays linear (Coulomb friction and ripple are off)
    step = {"trajectory.kind": "step", "trajectory.r_start": 0.45, "trajectory.r_end": 0.45 + amplitude,
            "trajectory.settle_s": 0.3, "plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0,
            "sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0,
            "controller.feedback": feedback}  # fmt: skip
    scenario = sc.resolve(sc.load(), step)
    linear = radial_step(linear_system(scenario), np.array([1.0, 0.0]), duration_s=0.3)
    run = simulate(scenario).timeseries
    simulated = (np.hypot(run["wafer_x"], run["wafer_y"]).to_numpy() - 0.45) / amplitude
    n = len(linear["radial"])
    np.testing.assert_allclose(simulated[:n], linear["radial"], rtol=0, atol=2e-3)
    assert linear["radial"][-1] == pytest.approx(1.0, abs=0.02)
    # the reference reaches the loop one period after t = 0, in both
    assert linear["radial"][1] == 0.0 and abs(simulated[1]) < 1e-6


def test_reference_step_per_motor_superposes_to_the_radial_step() -> None:
    loop = linear_system(sc.load())
    radial = radial_step(loop, np.array([1.0, 0.0]), duration_s=0.2)
    dtheta = np.linalg.solve(loop.jacobian, [1.0, 0.0])
    parts = [reference_step(loop, dtheta[m] * np.eye(2)[m], duration_s=0.2)["wafer"] for m in (0, 1)]
    np.testing.assert_allclose(parts[0] + parts[1], radial["wafer"], atol=1e-12)


def _evaluate(scenario: dict, key: str, value: float) -> tuple[bool, list[float | None], list[float]]:
    """The criteria evaluated from scratch by python-control and scipy, nothing of ddrobot's
    margins (loop_response, loop_margins, _feasible): the loop broken at each motor's torque command,
    the other closed, as a python-control state-space system L, negative feedback (1 + L = 0).

    Stable: the poles of python-control's unity feedback of L inside the unit circle. Phase margin
    (deg): 180° + ∠L at every gain crossover, each located on a grid of python-control's evaluation
    of L and refined by brentq on |L| = 1; the smallest counts (None: no crossover). Ms (dB): the
    peak of |1/(1 + L)|, refined by a bounded scalar minimization around the grid's maximum.
    Returns stable, [phase margin per motor], [Ms per motor]."""
    import control
    from scipy.optimize import brentq, minimize_scalar

    loop = linear_system(sc.resolve(scenario, {key: value}))
    f = np.logspace(-1, np.log10(0.49995 / loop.dt), 4000)  # Hz, up to just below Nyquist
    stable, phase_margins, peaks = True, [], []
    for m in (0, 1):
        other = [1 - m]
        closed_other = loop.a + loop.b[:, other] @ loop.c[other]
        broken = control.ss(closed_other, loop.b[:, [m]], -loop.c[[m]], 0, loop.dt)
        stable &= bool(np.abs(control.feedback(broken, 1, sign=-1).poles()).max() < 1)

        def at(hz, broken=broken):
            return np.asarray(broken(np.exp(2j * np.pi * np.asarray(hz) * loop.dt))).reshape(np.shape(hz))

        h = at(f)
        above = np.abs(h) > 1
        crossings = [brentq(lambda x: abs(at(x)) - 1, f[k], f[k + 1], xtol=1e-9 * f[k])
                     for k in np.flatnonzero(above[:-1] != above[1:])]  # fmt: skip
        # 180° + ∠L, in (-180°, 180°]
        phase_margins.append(min(np.degrees(np.angle(-at(x))) for x in crossings) if crossings else None)
        k = int(np.argmax(np.abs(1 / (1 + h))))
        around = (f[max(k - 1, 0)], f[min(k + 1, len(f) - 1)])
        peak = minimize_scalar(lambda x: -abs(1 / (1 + at(x))), bounds=around, method="bounded",
                               options={"xatol": 1e-9 * f[k]})  # fmt: skip
        peaks.append(float(20 * np.log10(max(-peak.fun, abs(1 / (1 + h[k]))))))
    return stable, phase_margins, peaks


def _holds(scenario: dict, key: str, value: float, criteria: dict) -> bool:
    """Stable, phase margin and Ms within the criteria at both motors (:func:`_evaluate`)."""
    stable, phase_margins, peaks = _evaluate(scenario, key, value)
    return stable and all(
        pm is not None and pm >= criteria["phase_margin_deg"] and ms <= criteria["sensitivity_peak_db"]
        for pm, ms in zip(phase_margins, peaks, strict=True)
    )


def test_guidance_bounds_are_where_the_criteria_stop_holding() -> None:
    scenario = sc.load()
    guide = tuning_guidance(scenario, points=9)
    criteria = guide["criteria"]
    assert guide["current"]["failed"] is None
    pd = scenario["controller"]["pd"]["bandwidth_hz"]
    stable, phase_margins, peaks = _evaluate(scenario, "controller.pd.bandwidth_hz", pd)  # as it is
    assert stable and guide["current"]["phase_deg"] == pytest.approx(min(phase_margins), abs=1e-3)
    assert guide["current"]["ms_db"] == pytest.approx(max(peaks), abs=1e-3)
    checked = 0
    for key, entry in guide["parameters"].items():
        assert _holds(scenario, key, entry["value"], criteria)
        for side, outward in (("low", 1 / 1.05), ("high", 1.05)):
            edge = entry.get(side)
            if edge is None:
                continue
            assert _holds(scenario, key, edge, criteria), (key, side, edge)
            assert not _holds(scenario, key, edge * outward, criteria), (key, side, edge)
            checked += 1
    assert checked >= 3
    # the notch's centre does not act on the model-correction loop, the observer's bandwidth does
    assert "controller.notch.center_hz" not in guide["parameters"]
    assert "controller.observer.bandwidth_hz" in guide["parameters"]
    assert len(guide["statements"]) == len(guide["parameters"])


def test_guidance_for_the_conventional_loop_leaves_out_the_observer() -> None:
    guide = tuning_guidance(sc.resolve(sc.load(), {"controller.feedback": "conventional"}), points=5)
    assert guide["current"]["failed"] == "unstable"
    assert guide["current"]["at_hz"] == pytest.approx(15.5, abs=0.2)  # the unstable mode
    assert "controller.observer.bandwidth_hz" not in guide["parameters"]
    assert all("feasible_ranges" in entry for entry in guide["parameters"].values())
    assert all("the loop is unstable (a pole at 15.5 Hz)" in line for line in guide["statements"])
    assert "(low-pass filter cutoff)" in " ".join(guide["statements"])  # not a corrector here


def test_guidance_scans_only_allowed_values() -> None:
    """A notch at 330 Hz × 8 would pass the Nyquist frequency (1 kHz): the scan stops inside."""
    guide = tuning_guidance(sc.resolve(sc.load(), {"controller.feedback": "notch"}), points=5)
    notch = guide["parameters"]["controller.notch.center_hz"]
    assert notch["scanned"][1] < 1000.0 and notch["scanned"][0] == pytest.approx(330 / 8)


def test_runs_groups_contiguous_feasible_values() -> None:
    from ddrobot.analysis import _runs

    assert _runs([1.0, 2.0, 3.0, 4.0, 5.0], [True, True, False, False, True]) == [(1.0, 2.0), (5.0, 5.0)]
    assert _runs([1.0, 2.0], [False, False]) == []
