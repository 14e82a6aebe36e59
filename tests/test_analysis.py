"""The linear analysis against continuous closed forms and against the nonlinear simulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ddrobot import scenario as sc
from ddrobot.analysis import closed_loop_poles, estimator_response, pole_summary
from ddrobot.simulation import simulate

DT = 5e-4
F_HZ = np.array([1.0, 3.0, 5.0, 10.0])


def _continuous(scenario: dict, rho: float) -> dict[str, np.ndarray]:
    """Each estimate / true velocity from the continuous designs (eqs. 10, 11) and a half-sample delay."""
    c = scenario["controller"]
    s = 2j * np.pi * F_HZ
    wo, zo = 2 * np.pi * c["observer"]["bandwidth_hz"], c["observer"]["damping"]
    wc, zc = 2 * np.pi * c["filter"]["cutoff_hz"], c["filter"]["damping"]
    l1, l2 = 2 * zo * wo, wo**2
    lowpass = wc**2 / (s**2 + 2 * zc * wc * s + wc**2)
    raw = np.exp(-s * DT / 2)  # backward difference = derivative delayed by half a sample
    # observer x2 / true velocity, driven by v = rho * true acceleration of the previous tick:
    # (rho' s² + rho' l1 s + l2) / (s² + l1 s + l2) with rho' = rho e^{-s dt}
    rho_d = rho * np.exp(-s * DT)
    observed = (rho_d * s**2 + rho_d * l1 * s + l2) / (s**2 + l1 * s + l2)
    return {"raw": raw, "filtered": lowpass * raw, "observed": observed,
            "synthetic": lowpass * raw + (1 - lowpass) * observed}  # fmt: skip


@pytest.mark.parametrize("case", ["exact", "model_error"])
def test_estimator_response_matches_continuous_design(case: str) -> None:
    scenario = sc.load()
    resp = estimator_response(scenario, F_HZ)
    for motor in range(2):
        rho = 1.0 if case == "exact" else resp["model_ratio"][motor]
        ref = _continuous(scenario, rho)
        for name in ("raw", "filtered", "observed", "synthetic"):
            got = resp[case][name][motor]
            np.testing.assert_allclose(np.abs(got), np.abs(ref[name]), rtol=3e-3, err_msg=name)
            np.testing.assert_allclose(np.degrees(np.angle(got)), np.degrees(np.angle(ref[name])), atol=0.3,
                                       err_msg=name)  # fmt: skip
    if case == "model_error":  # the paper's picture: filtered lags, observed leads, synthetic is flat
        at5 = {k: np.degrees(np.angle(v[0, 2])) for k, v in resp[case].items()}
        assert at5["filtered"] < -15 and at5["observed"] > 1 and abs(at5["synthetic"]) < 0.5


def _perturbed_rest(overrides: dict) -> dict:
    base = {
        "trajectory.r_start": 0.45, "trajectory.r_end": 0.450001, "trajectory.duration_s": 0.05,
        "trajectory.settle_s": 1.2, "plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0,
        "sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0,
    }  # fmt: skip
    return sc.resolve({}, {**base, **overrides})


def test_unstable_linear_mode_grows_in_the_simulation() -> None:
    """Conventional loop, perfect model, rigid plant: the analysis finds a growing mode; so does the ODE."""
    scenario = _perturbed_rest({
        "controller.feedback": "conventional", "plant.flex.enabled": False,
        "controller.model.mass_scale": 1.0, "controller.model.payload_mass": 0.058,
        "controller.model.payload_inertia": 0.29e-3,
    })  # fmt: skip
    summary = pole_summary(closed_loop_poles(scenario), DT)
    assert not summary["stable"]
    mode = summary["least_damped"][0]
    assert mode["damping"] < 0
    frame = simulate(scenario).timeseries
    t = frame["t"].to_numpy()
    err = (frame["theta_ref.m1"] - frame["theta_rotor.m1"]).to_numpy()
    late = (t > 0.2) & (t < 0.7)
    spectrum = np.abs(np.fft.rfft((err[late] - err[late].mean()) * np.hanning(late.sum())))
    freqs = np.fft.rfftfreq(late.sum(), DT)
    assert abs(freqs[np.argmax(spectrum)] - mode["frequency_hz"]) < 1.5
    # envelope growth rate: peaks of |err| in two windows
    omega = 2 * np.pi * mode["frequency_hz"]
    assert not frame["saturated.m1"][t < 0.7].any()  # still linear
    w1, w2 = (t > 0.1) & (t < 0.3), (t > 0.5) & (t < 0.7)
    rate = np.log(np.abs(err[w2]).max() / np.abs(err[w1]).max()) / 0.4
    assert rate == pytest.approx(-mode["damping"] * omega, rel=0.1)  # measured: 10.3 vs 9.97 1/s


def test_stable_loop_settles_in_the_simulation() -> None:
    scenario = _perturbed_rest({"controller.feedback": "model-correction"})
    assert pole_summary(closed_loop_poles(scenario), DT)["stable"]
    frame = simulate(scenario).timeseries
    err = np.abs((frame["theta_ref.m1"] - frame["theta_rotor.m1"]).to_numpy())
    assert err[-200:].max() < 1e-3 * err.max()


def test_analyze_cli_writes_results(cli, tmp_path: Path) -> None:
    out = cli("analyze", "--out", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary == json.loads((tmp_path / "analysis.json").read_text())
    assert summary["loop"]["model-correction"]["stable"] and not summary["loop"]["raw"]["stable"]
    coeffs = summary["firmware"]["estimator"]
    assert coeffs and summary["firmware"]["kp"][0] == pytest.approx((2 * np.pi * 8) ** 2)
    for name in ("estimators.png", "poles.png", "loop.png", "sensitivity.png", "compliance.png", "steps.png"):
        assert (tmp_path / name).stat().st_size > 1000
    step = summary["reference_step"]["model-correction"]
    assert not step["unstable"] and 0 < step["radial"]["settling_time_ms"] < 500
    assert summary["reference_step"]["conventional"]["unstable"]
    guide = summary["guidance"]
    assert guide["variant"] == "model-correction" and guide["statements"]
    assert guide["parameters"]["controller.dob.bandwidth_hz"]["high"] > 5.0  # the scenario's 5 Hz holds
    bad = cli("analyze", "--out", str(tmp_path), "--set", "controller.observer.bandwidth_hz=-1")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    for flag, value in (("--radius", "0.9"), ("--phase-margin", "120"), ("--max-ms", "-1")):
        bad = cli("analyze", "--out", str(tmp_path / "x"), flag, value)
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and flag in bad.stderr, bad.stderr
        assert not (tmp_path / "x").exists()


def test_the_configuration_moves_the_linearization() -> None:
    from ddrobot.analysis import linear_system
    from ddrobot.simulation import build_plant

    scenario = sc.load()
    plant = build_plant(scenario)
    # the springs are set for the 22 Hz mode at mid-stroke; closer in, the inertia and the modes change
    near, mid = (plant.model.inverse_kinematics(r, 0.0) for r in (0.3, 0.45))
    modes = [plant.natural_frequencies(theta)["locked_rotor"][0] for theta in (near, mid)]
    assert modes[1] == pytest.approx(22.0, rel=1e-6) and modes[0] != pytest.approx(22.0, rel=1e-3)
    at_mid, at_near = linear_system(scenario), linear_system(scenario, radius=0.3)
    assert not np.allclose(at_mid.closed, at_near.closed)
    np.testing.assert_allclose(at_near.jacobian, plant.model.jacobian(near))
    # the arm's dynamics do not depend on its direction (a horizontal arm)
    np.testing.assert_allclose(linear_system(scenario, direction=1.0).closed, at_mid.closed, atol=1e-9)
    ratio_near = estimator_response(scenario, np.array([5.0]), radius=0.3)["model_ratio"]
    ratio_mid = estimator_response(scenario, np.array([5.0]))["model_ratio"]
    assert not np.allclose(ratio_near, ratio_mid)
