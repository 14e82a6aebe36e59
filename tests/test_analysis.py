"""The linear analysis against continuous closed forms and against the nonlinear simulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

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


def _bilinear(num, den, warp_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """num(s)/den(s) discretized by scipy's bilinear transform at the 2 kHz period (pre-warped at
    ``warp_hz``: the period 2 tan(wT/2)/w): b, a in powers of z⁻¹, a[0] = 1."""
    period = DT if warp_hz is None else np.tan(np.pi * warp_hz * DT) / (np.pi * warp_hz)
    b, a, _ = scipy.signal.cont2discrete((num, den), period, method="bilinear")
    return np.atleast_2d(b)[0] / a[0], a / a[0]


def _poly(*factors) -> np.ndarray:
    """The product of polynomials in z⁻¹ (coefficients from the power 0 up)."""
    out = np.ones(1)
    for factor in factors:
        out = np.convolve(out, factor)
    return out


def _plus(p, q) -> np.ndarray:
    n = max(len(p), len(q))
    return np.pad(p, (0, n - len(p))) + np.pad(q, (0, n - len(q)))


def _at(poly: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    return np.polynomial.polynomial.polyval(np.exp(-2j * np.pi * f_hz * DT), poly)


def _state_space_response(coefficients: dict, f_hz: np.ndarray) -> np.ndarray:
    """Cd (zI - Ad)⁻¹ Bd + Dd of exported coefficients at f_hz, shape (ny, nu, f)."""
    ad, bd, cd, dd = (np.asarray(coefficients[k], float)[0] for k in ("Ad", "Bd", "Cd", "Dd"))
    z = np.exp(2j * np.pi * f_hz * coefficients["dt"])
    return np.stack([cd @ np.linalg.solve(zk * np.eye(len(ad)) - ad, bd) + dd for zk in z], axis=-1)


def _assert_firmware_is_the_design(firmware: dict, c: dict) -> None:
    """The firmware export against the continuous designs of the scenario's controller ``c``,
    discretized by scipy: raw = (1 - z⁻¹)/T, F of eq. (11), x2 of eq. (10), the notch pre-warped
    at its centre, the disturbance observer. Ad..Dd by their frequency response; b/a coefficient by
    coefficient against the blocks' polynomials multiplied out here (a = the product of the
    blocks' denominators), since evaluating an order-10 polynomial pair near z = 1 loses digits."""
    wo, zo = 2 * np.pi * c["observer"]["bandwidth_hz"], c["observer"]["damping"]
    wc, zc = 2 * np.pi * c["filter"]["cutoff_hz"], c["filter"]["damping"]
    wn, width = 2 * np.pi * c["notch"]["center_hz"], 2 * np.pi * c["notch"]["width_hz"]
    wq, wp, zp = 2 * np.pi * c["dob"]["bandwidth_hz"], 2 * np.pi * c["pd"]["bandwidth_hz"], c["pd"]["damping"]
    d = np.array([1.0, -1.0]) / DT  # the backward difference
    bf, af = _bilinear([wc**2], [1, 2 * zc * wc, wc**2])
    observer = [1, 2 * zo * wo, wo**2]  # x2 = (ω² s θ + (s + 2ζω) v) / (s² + 2ζω s + ω²)
    (bo_theta, ao), (bo_v, _) = _bilinear([wo**2, 0], observer), _bilinear([1, 2 * zo * wo], observer)
    bn, an = _bilinear([1, 0, wn**2], [1, width, wn**2], warp_hz=c["notch"]["center_hz"])
    zero = np.zeros(1)
    a = _poly(af, af, af, ao, an)  # F on raw, on raw - x2 and after the notch; observer; notch
    numerators = {  # output: (from θ, from v_prev), over the common denominator a
        "raw": (_poly(d, a), zero),
        "filtered": (_poly(bf, d, af, af, ao, an), zero),
        "observed": (_poly(bo_theta, af, af, af, an), _poly(bo_v, af, af, af, an)),
        "synthetic": (  # x2 + F (raw - x2)
            _poly(_plus(_poly(bo_theta, af), _poly(bf, _plus(_poly(d, ao), -bo_theta))), af, af, an),
            _poly(bo_v, _plus(af, -bf), af, af, an),
        ),
        "notch": (_poly(bf, bn, d, af, af, ao), zero),
    }
    assert firmware["dt_s"] == DT and firmware["estimator"]["dt"] == DT
    assert firmware["estimator_outputs"] == list(numerators)
    estimator = firmware["estimator"]
    got_a = np.asarray(estimator["a"][0])
    np.testing.assert_allclose(got_a, np.pad(a, (0, len(got_a) - len(a))), atol=1e-12 * np.abs(a).max())
    for i, (name, pair) in enumerate(numerators.items()):
        for j, b in enumerate(pair):
            got = np.asarray(estimator["b"][0][i][j])
            scale = max(np.abs(b).max(), 1.0)
            np.testing.assert_allclose(got, np.pad(b, (0, len(got) - len(b))), rtol=1e-9, atol=1e-9 * scale,
                                       err_msg=f"b, {name}, {j}")  # fmt: skip
    # the responses, from each block's own (second-order) response
    f = np.array([0.5, 3.0, 12.0, 20.0, 55.0, 150.0, 330.0, 900.0])
    raw, lowpass, notch = _at(d, f), _at(bf, f) / _at(af, f), _at(bn, f) / _at(an, f)
    x2 = _at(bo_theta, f) / _at(ao, f), _at(bo_v, f) / _at(ao, f)
    responses = {
        "raw": (raw, 0 * raw),
        "filtered": (lowpass * raw, 0 * raw),
        "observed": x2,
        "synthetic": (x2[0] + lowpass * (raw - x2[0]), x2[1] - lowpass * x2[1]),
        "notch": (lowpass * notch * raw, 0 * raw),
    }
    exported = _state_space_response(estimator, f)
    for i, (name, pair) in enumerate(responses.items()):
        for j, want in enumerate(pair):
            np.testing.assert_allclose(exported[i, j], want, rtol=1e-9, atol=1e-12 * np.abs(raw).max(),
                                       err_msg=f"Ad..Dd, {name}, {j}")  # fmt: skip
    # d̂ = Q (s θ̇s - v_prev), Q = wq / (s + wq)
    dob = firmware["disturbance_observer"]
    (b_vel, a_q), (b_v, _) = _bilinear([wq, 0], [1, wq]), _bilinear([-wq], [1, wq])
    np.testing.assert_allclose(dob["a"][0], a_q, rtol=1e-12)
    exported = _state_space_response(dob, f)
    for j, b in enumerate((b_vel, b_v)):
        np.testing.assert_allclose(dob["b"][0][0][j], b, rtol=1e-12, atol=1e-12 * wq, err_msg=f"DOB b, {j}")
        np.testing.assert_allclose(exported[0, j], _at(b, f) / _at(a_q, f), rtol=1e-9, err_msg=f"DOB, {j}")
    np.testing.assert_allclose(firmware["kp"], [wp**2] * 2, rtol=1e-12)
    np.testing.assert_allclose(firmware["kd"], [2 * zp * wp] * 2, rtol=1e-12)


def _drawn(png: Path) -> tuple[tuple[int, ...], float, int]:
    """A PNG's size, the share of its pixels in strong colour (curves, not axes, text or grid) and
    the number of distinct hues among them (twelfths of the colour circle holding ≥ 2 % of them)."""
    import colorsys

    import matplotlib.image

    image = matplotlib.image.imread(png)[..., :3]
    chroma = image.max(axis=-1) - image.min(axis=-1)
    coloured = image[chroma > 0.3]
    hues = [colorsys.rgb_to_hsv(*c)[0] for c in coloured[:: max(1, len(coloured) // 4000)]]
    counts = np.histogram(hues, bins=12, range=(0.0, 1.0))[0]
    return image.shape, float(np.mean(chroma > 0.3)), int(np.sum(counts > 0.02 * max(len(hues), 1)))


def test_analyze_cli_writes_results(cli, tmp_path: Path) -> None:
    out = cli("analyze", "--out", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary == json.loads((tmp_path / "analysis.json").read_text())
    assert summary["loop"]["model-correction"]["stable"] and not summary["loop"]["raw"]["stable"]
    _assert_firmware_is_the_design(summary["firmware"], sc.load()["controller"])
    # the figures: PNGs with curves drawn in several colours, not only axes and text
    for name in ("estimators.png", "poles.png", "loop.png", "sensitivity.png", "compliance.png", "steps.png"):
        shape, coloured, hues = _drawn(tmp_path / name)
        assert shape[0] >= 400 and shape[1] >= 800, (name, shape)
        assert coloured > 2e-3 and hues >= 2, (name, coloured, hues)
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
