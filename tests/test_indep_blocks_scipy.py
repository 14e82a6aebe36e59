"""Controller blocks against scipy: ``run`` vs lfilter/dlsim on the block's own coefficients, and
the coefficients vs ``scipy.signal.cont2discrete(..., method="bilinear")`` of the continuous
systems written out by hand from the docstrings.

Pre-warping at w is the bilinear transform with the period replaced by T' = 2 tan(w T/2)/w
(s = (2/T')(z-1)/(z+1)), so cont2discrete with dt = T' gives the pre-warped coefficients.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controllers import DisturbanceObserver, LowPassFilter, NotchFilter, StateObserver

DT = 1 / 2000
HZ = 2 * np.pi
N = 1500


def rng_input(seed: int, n: int = 2) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((N, n))


def warped(w: float) -> float:
    return 2 * np.tan(w * DT / 2) / w


def c2d_tf(num, den, dt: float) -> tuple[np.ndarray, np.ndarray]:
    b, a, _ = signal.cont2discrete((num, den), dt, method="bilinear")
    b = np.atleast_2d(b)[0]
    return b / a[0], a / a[0]


def assert_tf_equal(block_b, block_a, ref_b, ref_a):
    """Equal polynomials in z⁻¹; numerators to 1e-9 relative or 1e-14 of the denominator's scale
    (ss2tf forms b from differences of characteristic polynomials: round-off ~1e-16 absolute)."""
    width = max(len(block_b), len(ref_b))
    pad = lambda c: np.pad(np.asarray(c, float), (0, width - len(c)))  # noqa: E731
    np.testing.assert_allclose(block_a, ref_a, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(pad(block_b), pad(ref_b), rtol=1e-9, atol=1e-14)


# ---------------------------------------------------------------- low-pass filter F(s), eq. 11

LP_W, LP_Z = np.array([HZ * 20, HZ * 55]), np.array([0.7, 0.35])


@pytest.mark.parametrize("prewarp", [False, True])
def test_lowpass_coefficients_are_scipy_bilinear_of_eq11(prewarp):
    lp = LowPassFilter(LP_W, LP_Z, DT, prewarp=prewarp)
    for c, (wc, zc) in enumerate(zip(LP_W, LP_Z, strict=True)):
        b, a = c2d_tf([wc**2], [1.0, 2 * zc * wc, wc**2], warped(wc) if prewarp else DT)
        assert_tf_equal(lp.discrete.b[c, 0, 0], lp.discrete.a[c], b, a)


def test_lowpass_run_matches_lfilter_from_rest_and_from_equilibrium():
    lp = LowPassFilter(LP_W, LP_Z, DT)
    u = rng_input(1) + 3.0  # an offset makes the equilibrium start matter
    y0 = lp.run(u, lp.reset(np.zeros(2)))
    y = lp.run(u)  # default: at rest under u[0]
    for c in range(2):
        b, a = lp.discrete.b[c, 0, 0], lp.discrete.a[c]
        np.testing.assert_allclose(y0[:, c], signal.lfilter(b, a, u[:, c]), rtol=1e-10, atol=1e-10)
        zi = signal.lfilter_zi(b, a) * u[0, c]
        np.testing.assert_allclose(y[:, c], signal.lfilter(b, a, u[:, c], zi=zi)[0], rtol=1e-10, atol=1e-10)
    # step by step equals run
    state = lp.reset(np.zeros(2))
    stepped = np.array([lp.step(state, row) for row in u])
    np.testing.assert_allclose(stepped, y0, rtol=1e-13, atol=1e-13)


# ---------------------------------------------------------------- notch N(s)

NW, NB = np.array([HZ * 330, HZ * 180]), np.array([HZ * 150, HZ * 40])


@pytest.mark.parametrize("prewarp", [True, False])
def test_notch_coefficients_are_scipy_bilinear(prewarp):
    notch = NotchFilter(NW, NB, DT, prewarp=prewarp)
    for c, (wn, w) in enumerate(zip(NW, NB, strict=True)):
        b, a = c2d_tf([1.0, 0.0, wn**2], [1.0, w, wn**2], warped(wn) if prewarp else DT)
        assert_tf_equal(notch.discrete.b[c, 0, 0], notch.discrete.a[c], b, a)
    # scipy.signal.freqz of the block's coefficients: a zero exactly at wn when pre-warped
    for c, wn in enumerate(NW):
        _, h = signal.freqz(notch.discrete.b[c, 0, 0], notch.discrete.a[c], worN=[wn * DT])
        if prewarp:
            assert abs(h[0]) < 1e-9
        else:
            assert abs(h[0]) > 1e-3  # the plain transform moves the notch below wn


def test_notch_run_matches_lfilter():
    notch = NotchFilter(NW, NB, DT)
    u = rng_input(2) - 1.5
    y0 = notch.run(u, notch.reset(np.zeros(2)))
    y = notch.run(u)
    for c in range(2):
        b, a = notch.discrete.b[c, 0, 0], notch.discrete.a[c]
        np.testing.assert_allclose(y0[:, c], signal.lfilter(b, a, u[:, c]), rtol=1e-10, atol=1e-10)
        zi = signal.lfilter_zi(b, a) * u[0, c]
        np.testing.assert_allclose(y[:, c], signal.lfilter(b, a, u[:, c], zi=zi)[0], rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- state observer, eq. 10

OW, OZ = np.array([HZ * 40, HZ * 25]), np.array([0.7, 1.1])


def observer_ss(wo: float, zo: float):
    """x1' = -2 zo wo x1 + x2 + 2 zo wo θ;  x2' = -wo² x1 + wo² θ + v;  y = [x1, x2]."""
    a = np.array([[-2 * zo * wo, 1.0], [-(wo**2), 0.0]])
    b = np.array([[2 * zo * wo, 0.0], [wo**2, 1.0]])
    return a, b, np.eye(2), np.zeros((2, 2))


def test_observer_matrices_are_scipy_bilinear_of_eq10():
    obs = StateObserver(OW, OZ, DT)
    for c, (wo, zo) in enumerate(zip(OW, OZ, strict=True)):
        ad, bd, cd, dd, _ = signal.cont2discrete(observer_ss(wo, zo), DT, method="bilinear")
        d = obs.discrete
        for mine, ref in ((d.Ad[c], ad), (d.Bd[c], bd), (d.Cd[c], cd), (d.Dd[c], dd)):
            np.testing.assert_allclose(mine, ref, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(ref).max()))
        # and its b/a are the discretized transfer functions of eq. 10, solved by hand:
        # Δ = s² + 2 zo wo s + wo²;  x1 = ((2 zo wo s + wo²) θ + v)/Δ;  x2 = (wo² s θ + (s + 2 zo wo) v)/Δ
        den = [1.0, 2 * zo * wo, wo**2]
        nums = {(0, 0): [2 * zo * wo, wo**2], (0, 1): [1.0], (1, 0): [wo**2, 0.0], (1, 1): [1.0, 2 * zo * wo]}
        for (i, j), num in nums.items():
            b, a = c2d_tf(num, den, DT)
            assert_tf_equal(d.b[c, i, j], d.a[c], b, a)


def test_observer_run_matches_dlsim_and_lfilter():
    obs = StateObserver(OW, OZ, DT)
    theta = np.cumsum(rng_input(3), axis=0) * 1e-3 + 0.4
    v = rng_input(4) * 50.0
    out = obs.run(theta, v, obs.reset(np.zeros(2)))  # from the zero state
    out_eq = obs.run(theta, v)  # default: x1 = θ[0], x2 = 0
    d = obs.discrete
    for c in range(2):
        u = np.column_stack([theta[:, c], v[:, c]])
        _, y, _ = signal.dlsim((d.Ad[c], d.Bd[c], d.Cd[c], d.Dd[c], DT), u)
        np.testing.assert_allclose(out.angle[:, c], y[:, 0], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(out.velocity[:, c], y[:, 1], rtol=1e-10, atol=1e-10)
        for i, series in enumerate((out.angle[:, c], out.velocity[:, c])):
            ref = sum(signal.lfilter(d.b[c, i, j], d.a[c], u[:, j]) for j in range(2))
            np.testing.assert_allclose(series, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        # the equilibrium start: x = (I - Ad)⁻¹ Bd [θ0, 0], computed here
        x0 = np.linalg.solve(np.eye(2) - d.Ad[c], d.Bd[c] @ [theta[0, c], 0.0])
        _, y, _ = signal.dlsim((d.Ad[c], d.Bd[c], d.Cd[c], d.Dd[c], DT), u, x0=x0)
        np.testing.assert_allclose(out_eq.angle[:, c], y[:, 0], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(out_eq.velocity[:, c], y[:, 1], rtol=1e-10, atol=1e-10)
    # at rest under a constant angle the observer outputs x1 = θ0, x2 = 0 (eq. 10 at steady state)
    still = obs.run(np.full((5, 2), 0.4), np.zeros((5, 2)))
    np.testing.assert_allclose(still.angle, 0.4, rtol=1e-12)
    np.testing.assert_allclose(still.velocity, 0.0, atol=1e-10)


# ---------------------------------------------------------------- disturbance observer

WQ = np.array([HZ * 5, HZ * 12])


def test_dob_coefficients_are_scipy_bilinear_of_its_two_transfer_functions():
    dob = DisturbanceObserver(WQ, DT)
    d = dob.discrete
    for c, wq in enumerate(WQ):
        # d_hat = Q(s)(s θ̇s - v_prev), Q = wq/(s + wq): θ̇s → wq s/(s + wq), v_prev → -wq/(s + wq)
        b, a = c2d_tf([wq, 0.0], [1.0, wq], DT)
        assert_tf_equal(d.b[c, 0, 0], d.a[c], b, a)
        b, a = c2d_tf([-wq], [1.0, wq], DT)
        assert_tf_equal(d.b[c, 0, 1], d.a[c], b, a)
        # the loop-free state-space form z' = v + d_hat, d_hat = wq(θ̇s - z)
        ss = (np.array([[-wq]]), np.array([[wq, 1.0]]), np.array([[-wq]]), np.array([[wq, 0.0]]))
        ad, bd, cd, dd, _ = signal.cont2discrete(ss, DT, method="bilinear")
        for mine, ref in ((d.Ad[c], ad), (d.Bd[c], bd), (d.Cd[c], cd), (d.Dd[c], dd)):
            np.testing.assert_allclose(mine, ref, rtol=1e-10, atol=1e-12)


def test_dob_run_matches_dlsim_and_lfilter():
    dob = DisturbanceObserver(WQ, DT)
    d = dob.discrete
    vel = np.cumsum(rng_input(5), axis=0) * 0.01 + 2.0
    v_prev = rng_input(6) * 20.0
    out0 = dob.run(vel, v_prev, dob.reset(np.zeros(2)))
    out = dob.run(vel, v_prev)  # d_hat = 0 for a constant velocity vel[0]
    for c in range(2):
        u = np.column_stack([vel[:, c], v_prev[:, c]])
        _, y, _ = signal.dlsim((d.Ad[c], d.Bd[c], d.Cd[c], d.Dd[c], DT), u)
        np.testing.assert_allclose(out0[:, c], y[:, 0], rtol=1e-10, atol=1e-10)
        ref = sum(signal.lfilter(d.b[c, 0, j], d.a[c], u[:, j]) for j in range(2))
        np.testing.assert_allclose(out0[:, c], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        x0 = np.linalg.solve(np.eye(1) - d.Ad[c], d.Bd[c] @ [vel[0, c], 0.0])
        _, y, _ = signal.dlsim((d.Ad[c], d.Bd[c], d.Cd[c], d.Dd[c], DT), u, x0=x0)
        np.testing.assert_allclose(out[:, c], y[:, 0], rtol=1e-10, atol=1e-10)
    steady = dob.run(np.full((5, 2), 2.0), np.zeros((5, 2)))
    np.testing.assert_allclose(steady, 0.0, atol=1e-12)
    # bandwidth 0 disables it: d_hat exactly 0 whatever the input
    np.testing.assert_array_equal(DisturbanceObserver(0.0, DT).run(vel, v_prev), 0.0)
