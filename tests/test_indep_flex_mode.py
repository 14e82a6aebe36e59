"""The default plant's 22 Hz flexible mode, measured without the eigh call that set the stiffness.

Two independent measurements of the lowest locked-rotor natural frequency at mid-stroke
(r = 0.45 m), rotors clamped at the rest angles:

1. a numerical Jacobian of ``Plant.rhs`` (own central differences), rotor rows and columns
   removed, general eigenvalues (numpy.linalg.eigvals): |λ| of the slow pair is ωn, and with
   stiffness-proportional damping c = (2ζ/ω)K that mode's damping ratio is exactly ζ;
2. free vibration of the undamped link side (scipy solve_ivp on the nonlinear rhs), the frequency
   read from the peak of a zero-padded, Hann-windowed FFT of the response.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ddrobot import scenario as sc
from ddrobot.kinematics import MID_STROKE_RADIUS
from ddrobot.simulation import build_plant

F_MODE = 22.0  # Hz, plant.flex.frequency_hz default (docs/plant.md)
ZETA = 0.02  # plant.flex.damping default


def clamped(plant, theta0: np.ndarray):
    """Link-side dynamics q = [θ_link, θ̇_link] with the rotors held at θ0, no torque."""
    n = plant.n
    zero = np.zeros(n)

    def f(t, q):
        y = np.concatenate([theta0, q[:n], zero, q[n:]])  # [θr, θl, θ̇r, θ̇l]
        dy = plant.rhs(t, y, zero)
        return np.concatenate([dy[n : 2 * n], dy[3 * n : 4 * n]])

    return f


def mid_stroke(plant) -> np.ndarray:
    theta0 = plant.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    assert plant.model.arm.radial(theta0)[0] == pytest.approx(MID_STROKE_RADIUS, abs=1e-12)
    return theta0


def test_default_scenario_has_the_22_hz_mode():
    s = sc.resolve()
    assert s["plant"]["flex"]["enabled"] and s["plant"]["flex"]["frequency_hz"] == F_MODE
    assert s["plant"]["flex"]["damping"] == ZETA and not s["plant"]["flex"]["stiffness"]


def test_locked_rotor_mode_from_a_numerical_jacobian_of_rhs():
    plant = build_plant(sc.resolve())
    theta0 = mid_stroke(plant)
    f = clamped(plant, theta0)
    q0 = np.concatenate([theta0, np.zeros(plant.n)])
    m = len(q0)
    jac = np.empty((m, m))
    for j in range(m):
        h = 1e-7 if j < plant.n else 1e-5
        e = np.zeros(m)
        e[j] = h
        jac[:, j] = (f(0.0, q0 + e) - f(0.0, q0 - e)) / (2 * h)
    assert np.allclose(f(0.0, q0), 0.0, atol=1e-9)  # at rest with relaxed springs: an equilibrium
    lam = np.linalg.eigvals(jac)
    lam = lam[lam.imag > 0]
    order = np.argsort(np.abs(lam))
    wn = np.abs(lam[order])
    assert wn[0] / (2 * np.pi) == pytest.approx(F_MODE, rel=5e-3)
    assert wn[0] / (2 * np.pi) == pytest.approx(F_MODE, rel=1e-5)  # finite differences are this good
    zeta = -lam[order].real / wn
    assert zeta[0] == pytest.approx(ZETA, rel=1e-4)
    # stiffness-proportional damping: ζ_i = ζ ω_i / ω_1 for the second mode too
    assert zeta[1] == pytest.approx(ZETA * wn[1] / wn[0], rel=1e-4)
    # the code's own figure agrees (it is the one the tests above do not use)
    assert plant.natural_frequencies(theta0)["locked_rotor"][0] == pytest.approx(F_MODE, rel=1e-9)
    assert plant.natural_frequencies(theta0)["locked_rotor"][1] == pytest.approx(
        wn[1] / (2 * np.pi), rel=1e-5
    )


def test_locked_rotor_mode_from_free_vibration():
    plant = build_plant(sc.resolve(None, {"plant.flex.damping": 0.0}))
    theta0 = mid_stroke(plant)
    f = clamped(plant, theta0)
    fs, duration = 400.0, 2.0
    t = np.arange(int(duration * fs)) / fs
    q0 = np.concatenate([theta0 + np.array([2e-4, -1e-4]), np.zeros(plant.n)])  # small: linear
    sol = solve_ivp(f, (0, t[-1]), q0, method="DOP853", t_eval=t, rtol=1e-8, atol=1e-13)
    assert sol.success
    x = sol.y[0] - theta0[0]
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)), n=64 * len(x)))
    freq = np.fft.rfftfreq(64 * len(x), 1 / fs)
    band = (freq > 5) & (freq < 30)  # the lowest mode (the next one is near 40 Hz)
    k = np.flatnonzero(band)[np.argmax(spec[band])]
    a, b, c = np.log(spec[k - 1 : k + 2])
    peak = freq[k] + 0.5 * (a - c) / (a - 2 * b + c) * (freq[1] - freq[0])  # parabolic refinement
    assert peak == pytest.approx(F_MODE, rel=5e-3)
    # undamped and clamped, the link side conserves energy (springs + link kinetic energy)
    n = plant.n
    state = lambda q: np.concatenate([theta0, q[:n], np.zeros(n), q[n:]])  # noqa: E731
    e0, e1 = plant.energy(state(sol.y[:, 0])), plant.energy(state(sol.y[:, -1]))
    assert e0 > 0 and e1 == pytest.approx(e0, rel=1e-4)


def test_mode_moves_with_the_requested_frequency():
    # the frequency is a setting, not a constant: 30 Hz asked → 30 Hz measured
    plant = build_plant(sc.resolve(None, {"plant.flex.frequency_hz": 30.0}))
    theta0 = mid_stroke(plant)
    f = clamped(plant, theta0)
    q0 = np.concatenate([theta0, np.zeros(plant.n)])
    jac = np.column_stack([(f(0.0, q0 + 1e-6 * e) - f(0.0, q0 - 1e-6 * e)) / 2e-6 for e in np.eye(len(q0))])
    wn = np.sort(np.abs(np.linalg.eigvals(jac)))
    assert wn[0] / (2 * np.pi) == pytest.approx(30.0, rel=5e-3)
