"""controller.filter.on_reference (issue 31): the conventional loop's rotor error against the linear
formula of the F mismatch in its D term, with and without the reference velocity filtered."""

from __future__ import annotations

import numpy as np
from scipy import signal

from ddrobot import scenario as sc
from ddrobot.simulation import reference_velocity, simulate

HZ = 2 * np.pi
# a rigid, exactly modelled plant read by an ideal encoder, disturbance observer off: what is left of
# the rotor error is the D term's mismatch Kd (θ̇r − F θ̇) (docs/controller.md, "The reference velocity")
RIGID = {
    "plant.flex.enabled": False, "plant.friction.coulomb": 0.0, "plant.friction.viscous": 0.0,
    "plant.ripple.amplitude": 0.0, "sensor.noise_counts": 0.0, "sensor.counts_per_rev": 2**40,
    "controller.model.mass_scale": 1.0, "controller.model.payload_mass": 0.058,
    "controller.model.payload_inertia": 0.29e-3, "controller.dob.bandwidth_hz": 0.0,
    "controller.feedback": "conventional",
}  # fmt: skip


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=0))


def _run(filtered: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    s = sc.resolve(sc.load(sc.PAPER_SCENARIO), {**RIGID, "controller.filter.on_reference": filtered})
    ts = simulate(s).timeseries
    error = np.column_stack([ts[f"theta_ref_rotor.m{i}"] - ts[f"theta_rotor.m{i}"] for i in (1, 2)])
    return ts["t"].to_numpy(), ts[["dtheta_ref.m1", "dtheta_ref.m2"]].to_numpy(), error, s


def _mismatch_formula(s: dict, t: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """e = −Kd (1 − F) / (s² + Kd F s + Kp) · θ̇r, F(s) = ωc²/(s² + 2ζc ωc s + ωc²), continuous time
    (scipy's lsim): the unit-inertia loop ë = −Kp e − Kd F ė − Kd (1 − F) θ̇r."""
    c = s["controller"]
    wn, wc, zc = HZ * c["pd"]["bandwidth_hz"], HZ * c["filter"]["cutoff_hz"], c["filter"]["damping"]
    kp, kd = wn**2, 2 * c["pd"]["damping"] * wn
    fd = np.array([1.0, 2 * zc * wc, wc**2])  # (1 − F) = (s² + 2ζc ωc s)/fd
    den = np.polyadd(np.polymul([1.0, 0.0, 0.0], fd), np.polyadd([kd * wc**2, 0.0], kp * fd))
    system = signal.lti(-kd * np.array([1.0, 2 * zc * wc, 0.0]), den)
    return np.column_stack([signal.lsim(system, dtheta[:, i], t)[1] for i in range(dtheta.shape[1])])


def test_filtered_reference_removes_the_d_term_mismatch_the_formula_predicts() -> None:
    t, dtheta, error, s = _run(False)
    predicted = _rms(_mismatch_formula(s, t, dtheta))  # ≈ 1513 µrad on both motors
    assert np.all(predicted > 1.4e-3)
    # the unfiltered loop: the mismatch is the error, within 5 %. What the formula leaves out (43 µrad
    # here, 2.8 %): the backward difference's half-period lag (Kd T/2 θ̈r through the loop) and the
    # Coriolis terms of ĥ(θ, θ̇s) evaluated at the filtered velocity
    assert np.allclose(_rms(error), predicted, rtol=0.05)
    residual = _rms(error - _mismatch_formula(s, t, dtheta))
    # on_reference: Kd (Fθ̇r − Fθ̇) = Kd F ė, so ë + Kd F ė + Kp e = 0: the formula predicts no error,
    # and what remains is the same residual as above (within 30 %), under 5 % of the mismatch
    _, _, error_f, s_f = _run(True)
    assert np.all(_rms(error_f) < 0.05 * predicted)
    assert np.allclose(_rms(error_f), residual, rtol=0.3)


def test_reference_velocity_is_scipys_bilinear_f_only_on_filtered_loops() -> None:
    s = sc.resolve(sc.load(sc.PAPER_SCENARIO), {"controller.feedback": "conventional",
                                                "controller.filter.on_reference": True})  # fmt: skip
    dt = 1 / s["controller"]["rate_hz"]
    u = np.column_stack([np.sin(np.linspace(0, 6, 800)), np.linspace(1, 2, 800)])
    wc, zc = HZ * 20.0, 0.7
    b, a = signal.bilinear([wc**2], [1.0, 2 * zc * wc, wc**2], fs=1 / dt)
    zi = signal.lfilter_zi(b, a)  # at rest at u[0]
    expected = np.column_stack([signal.lfilter(b, a, u[:, i], zi=zi * u[0, i])[0] for i in range(2)])
    got = reference_velocity(s, u)
    assert np.allclose(got, expected, atol=1e-12)
    assert np.abs(got - u).max() > 0.01  # it acts
    for fb in ("model-correction", "observer", "raw"):  # a no-op for the loops without F
        assert reference_velocity(sc.resolve(s, {"controller.feedback": fb}), u) is u
    assert reference_velocity(sc.resolve(s, {"controller.filter.on_reference": False}), u) is u
