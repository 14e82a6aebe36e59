"""Physics of the plant (docs/plant.md): energy, the flexible modes, disturbances, current-loop lag.

References are never produced by the code under test: energies are computed here from
``mass_matrix``; the link-side mass matrix at mid-stroke is rebuilt by hand from Table I (the same
closed form as tests/test_model_reference.py); the locked-rotor response is integrated with a
right-hand side written here; frequencies are read off FFTs; disturbance torques are evaluated
from their formulas.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp
from scipy.signal import find_peaks

from ddrobot import Payload, RobotModel
from ddrobot.flex import FlexibleDrive
from ddrobot.plant import Friction, LoadDisturbance, Plant, PlantParams, Ripple

HZ = 2 * np.pi
R_MID = 0.45  # m, mid-stroke where the 22 Hz mode is set (docs/plant.md)
F_LOCKED = 22.0  # Hz, Table I "lowest interfering natural frequency"

# Table I (docs/model.md), for the hand calculation of the link side
L1, L2, L3 = 0.25, 0.25, 0.36
M1, M2, M3 = 2.32, 1.69, 2.73
LC1, LC2, LC3 = 0.125, 0.125, 0.18
I1, I2, I3 = 3.45e-3, 2.25e-3, 1.99e-3
MP, IP = 0.058, 0.29e-3  # wafer
J_ROTOR = np.array([1.34e-3, 1.74e-3])

IVP = dict(method="DOP853", rtol=1e-12, atol=1e-12)


def _eperp(a: float) -> np.ndarray:
    return np.array([-np.sin(a), np.cos(a)])


def hand_link_mass(theta: np.ndarray) -> np.ndarray:
    """Link-side M(θ) (no rotors) of Table I with the wafer: Σ m JᵀJ + I JφᵀJφ, by hand."""
    t1, t2 = theta
    phi = 0.5 * (t1 + t2)
    m = np.zeros((2, 2))
    # (mass, A, B, C) for a point A e(θ1) + B e(θ2) + C e(φ); rotation rate Jφ per body
    points = [(M1, LC1, 0.0, 0.0), (M2, L1, LC2, 0.0), (M3, L1, L2, LC3), (MP, L1, L2, L3)]
    for mass, a, b, c in points:
        jac = np.column_stack(
            [a * _eperp(t1) + 0.5 * c * _eperp(phi), b * _eperp(t2) + 0.5 * c * _eperp(phi)]
        )
        m += mass * jac.T @ jac
    for inertia, jphi in ((I1, [1.0, 0.0]), (I2, [0.0, 1.0]), (I3, [0.5, 0.5]), (IP, [0.5, 0.5])):
        jphi = np.array(jphi)
        m += inertia * np.outer(jphi, jphi)
    return m


def hand_theta(r: float) -> np.ndarray:
    """Motor angles at radius r, direction 0: r = 2 L cos β + L3, θ = (β, −β)."""
    beta = np.arccos((r - L3) / (L1 + L2))
    return np.array([beta, -beta])


def fft_peaks(
    signal: np.ndarray, fs: float, count: int, pad: int = 16, separation: float = 10.0
) -> np.ndarray:
    """Frequencies (Hz, ascending) of the ``count`` largest spectral peaks at least ``separation`` Hz
    apart (Hann window, zero-padded ``pad`` times)."""
    x = (signal - signal.mean()) * np.hanning(len(signal))
    n = pad * len(x)
    spec = np.abs(np.fft.rfft(x, n))
    freq = np.fft.rfftfreq(n, 1 / fs)
    idx, _ = find_peaks(spec, distance=max(1, int(separation / (freq[1] - freq[0]))))
    top = idx[np.argsort(spec[idx])[::-1][:count]]
    return np.sort(freq[top])


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def arm() -> RobotModel:
    """The true rigid arm: Table I with the wafer, rotors included."""
    return RobotModel.from_urdf(payload=Payload(MP, IP))


@pytest.fixture(scope="module")
def link(arm) -> RobotModel:
    """The link side (rotors removed)."""
    return RobotModel.from_urdf(payload=Payload(MP, IP), rotor_inertia=(0.0, 0.0))


@pytest.fixture(scope="module")
def theta_mid(arm) -> np.ndarray:
    return arm.inverse_kinematics(R_MID, 0.0)


@pytest.fixture(scope="module")
def drive(link, theta_mid) -> FlexibleDrive:
    """The default augmentation: 22 Hz locked-rotor mode at r = 0.45 m, 2 % damping."""
    return FlexibleDrive.from_frequency(link, theta_mid, HZ * F_LOCKED, 0.02)


@pytest.fixture(scope="module")
def undamped(arm, drive) -> Plant:
    """Flexible plant with the same springs and no damping, no friction/ripple/load."""
    return Plant(arm, FlexibleDrive(drive.stiffness, np.zeros(2)))


# ---------------------------------------------------------------- energy
def test_rigid_kinetic_energy_conserved(arm, theta_mid):
    plant = Plant(arm)
    y0 = np.concatenate([theta_mid, [2.0, -3.0]])

    def energy(y):
        w = y[2:]
        return 0.5 * w @ arm.mass_matrix(y[:2]) @ w

    sol = solve_ivp(
        plant.rhs,
        (0.0, 1.0),
        y0,
        args=(np.zeros(2),),
        dense_output=False,
        t_eval=np.linspace(0, 1, 201),
        **IVP,
    )
    assert sol.success
    e = np.array([energy(y) for y in sol.y.T])
    drift = np.max(np.abs(e - e[0])) / e[0]
    assert drift < 1e-8, f"kinetic energy drift {drift:.3g} (E0 = {e[0]:.6g} J)"
    # the motion is not trivial: the arm swings through a range of configurations
    assert np.ptp(sol.y[0] - sol.y[1]) > 1.0
    # the plant's own energy() agrees with the one computed here
    assert plant.energy(sol.y[:, -1]) == pytest.approx(e[-1], rel=1e-12)


def test_flexible_energy_conserved_without_damping(undamped, link, theta_mid):
    plant = undamped
    k = plant.flex.stiffness
    y0 = np.concatenate([theta_mid + [1e-3, -2e-3], theta_mid, [1.0, -1.5], [1.02, -1.47]])

    def energy(y):
        tr, tl, wr, wl = y[:2], y[2:4], y[4:6], y[6:8]
        twist = tr - tl
        return 0.5 * (wl @ link.mass_matrix(tl) @ wl + J_ROTOR @ wr**2 + k @ twist**2)

    sol = solve_ivp(plant.rhs, (0.0, 1.0), y0, args=(np.zeros(2),), t_eval=np.linspace(0, 1, 2001), **IVP)
    assert sol.success
    e = np.array([energy(y) for y in sol.y.T])
    drift = np.max(np.abs(e - e[0])) / e[0]
    assert drift < 1e-8, f"kinetic + spring energy drift {drift:.3g} (E0 = {e[0]:.6g} J)"
    spring = np.array([0.5 * k @ (y[:2] - y[2:4]) ** 2 for y in sol.y.T])
    assert np.ptp(spring) > 1e-3 * e[0]  # energy really flows through the springs
    assert plant.energy(sol.y[:, -1]) == pytest.approx(e[-1], rel=1e-12)


def test_damped_flexible_energy_decreases(arm, drive, theta_mid):
    plant = Plant(arm, drive)
    y0 = np.concatenate([theta_mid + [1e-3, -1e-3], theta_mid, np.zeros(4)])
    sol = solve_ivp(plant.rhs, (0.0, 0.5), y0, args=(np.zeros(2),), t_eval=np.linspace(0, 0.5, 501), **IVP)
    e = np.array([plant.energy(y) for y in sol.y.T])
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < 0.5 * e[0]


# ---------------------------------------------------------------- stiffness regression (hand calc)
def test_hand_calc_link_mass_matches_model(link, theta_mid):
    assert np.allclose(theta_mid, hand_theta(R_MID), atol=1e-12)
    assert np.allclose(link.mass_matrix(theta_mid), hand_link_mass(theta_mid), rtol=1e-10, atol=1e-12)


def test_stiffness_and_modes_at_mid_stroke(drive):
    """docs/plant.md: K ≈ 1.08e4, 7.39e3 N m/rad; locked modes 22.0, 40.4 Hz; free ≈ 330, 455 Hz."""
    m = hand_link_mass(hand_theta(R_MID))
    unit = np.diag(m)
    lam_min = np.min(np.linalg.eigvals(np.linalg.solve(m, np.diag(unit))).real)
    kappa = (HZ * F_LOCKED) ** 2 / lam_min
    k = kappa * unit
    assert kappa / (HZ * F_LOCKED) ** 2 == pytest.approx(1.54, abs=0.01)
    assert k == pytest.approx([1.08e4, 7.39e3], rel=5e-3)
    assert drive.stiffness == pytest.approx(k, rel=1e-9)
    locked = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(m, np.diag(k))).real)) / HZ
    assert locked == pytest.approx([22.0, 40.4], abs=0.05)
    # free (motor-side) modes, hand-built: [diag J, 0; 0, M] ẍ + [K, −K; −K, K] x = 0
    mass = scipy.linalg.block_diag(np.diag(J_ROTOR), m)
    stiff = np.block([[np.diag(k), -np.diag(k)], [-np.diag(k), np.diag(k)]])
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(mass, stiff)).real)
    free = np.sqrt(w2[2:]) / HZ
    assert free == pytest.approx([330.0, 455.0], rel=0.01)
    # 2 % damping on the 22 Hz mode: c = (2ζ/ω) K
    assert drive.damping == pytest.approx(2 * 0.02 / (HZ * F_LOCKED) * k, rel=1e-9)


# ---------------------------------------------------------------- the 22 Hz mode, rotors clamped
def test_locked_rotor_eigenvalues(undamped, link, theta_mid):
    m_link = link.mass_matrix(theta_mid)
    k = np.diag(undamped.flex.stiffness)
    f = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(m_link, k)).real)) / HZ
    assert f[0] == pytest.approx(F_LOCKED, abs=0.5)
    assert f[0] == pytest.approx(F_LOCKED, abs=1e-6)  # it is set there exactly
    nf = undamped.natural_frequencies(theta_mid)
    assert nf["locked_rotor"] == pytest.approx(f, rel=1e-9)


@pytest.fixture(scope="module")
def locked_response(undamped, link, theta_mid):
    """Free link-side response with the rotors clamped at θ_mid, no damping: M θ̈ + h = −K (θ_l − θ_mid)."""
    k = undamped.flex.stiffness

    def rhs(t, y):
        theta, w = y[:2], y[2:]
        m, nle = link.dynamics(theta, w)
        return np.concatenate([w, np.linalg.solve(m, -k * (theta - theta_mid) - nle)])

    fs, duration = 1000.0, 4.0
    t = np.arange(0, duration, 1 / fs)
    y0 = np.concatenate([theta_mid + [1e-3, -1e-3], np.zeros(2)])
    sol = solve_ivp(rhs, (0, t[-1]), y0, t_eval=t, method="DOP853", rtol=1e-10, atol=1e-13)
    assert sol.success
    return fs, sol.y[:2] - theta_mid[:, None]


def test_locked_rotor_fft_peaks_at_22_hz(locked_response):
    fs, twist = locked_response
    for i in range(2):
        peaks = fft_peaks(twist[i], fs, 2)
        assert peaks[0] == pytest.approx(F_LOCKED, abs=0.5), f"link {i + 1}: peaks {peaks} Hz"
        assert peaks[1] == pytest.approx(40.4, abs=0.5), f"link {i + 1}: peaks {peaks} Hz"


# ---------------------------------------------------------------- free motor-side resonances
def test_free_modes_from_linearization(undamped, theta_mid):
    a = undamped.linearize(theta_mid).a
    eig = np.linalg.eigvals(a)
    assert np.max(np.abs(eig.real)) < 1e-3 * np.max(np.abs(eig.imag))  # undamped: on the axis
    w = np.sort(eig.imag[eig.imag > 1.0]) / HZ
    free = undamped.natural_frequencies(theta_mid)["free"]
    assert len(w) == 2
    assert w == pytest.approx(free, rel=0.01)
    assert free == pytest.approx([330.0, 455.0], rel=0.01)


def test_free_response_fft_shows_motor_side_resonances(undamped, theta_mid):
    plant = undamped
    fs, duration = 8000.0, 1.0
    t = np.arange(0, duration, 1 / fs)
    y0 = plant.initial_state(theta_mid)
    y0[:2] += [1e-4, -1e-4]  # rotors twisted against the link side, everything at rest
    sol = solve_ivp(
        plant.rhs, (0, t[-1]), y0, args=(np.zeros(2),), t_eval=t, method="DOP853", rtol=1e-10, atol=1e-14
    )
    assert sol.success
    free = plant.natural_frequencies(theta_mid)["free"]
    for i in range(2):
        peaks = fft_peaks(sol.y[i], fs, 2)
        assert peaks == pytest.approx(free, rel=0.01), f"rotor {i + 1}: peaks {peaks} Hz, modes {free}"


# ---------------------------------------------------------------- disturbances
@pytest.fixture(scope="module")
def disturbances():
    friction = Friction(np.array([0.3, 0.2]), np.array([0.05, 0.04]), 0.05)
    ripple = Ripple(np.array([0.05, 0.03]), 36.0)
    load = LoadDisturbance(np.array([0.1, -0.2]), start_s=0.01)
    return friction, ripple, load


def _friction(w):
    return np.array([0.3, 0.2]) * np.tanh(w / 0.05) + np.array([0.05, 0.04]) * w


def _ripple(theta):
    return np.array([0.05, 0.03]) * np.sin(36.0 * theta)


@pytest.mark.parametrize("w", [[0.0, 0.0], [0.02, -0.01], [1.5, -0.7]])
@pytest.mark.parametrize("t", [0.0, 0.02])
def test_rigid_rhs_with_disturbances(arm, theta_mid, disturbances, w, t):
    friction, ripple, load = disturbances
    plant = Plant(arm, params=PlantParams(friction=friction, ripple=ripple, load=load))
    w = np.array(w)
    theta = theta_mid + [0.013, -0.021]
    tau = np.array([1.2, -0.8])
    dy = plant.rhs(t, np.concatenate([theta, w]), tau)
    load_now = np.array([0.1, -0.2]) if t >= 0.01 else np.zeros(2)
    rhs = tau + _ripple(theta) - _friction(w) + load_now - arm.bias(theta, w)
    assert dy[:2] == pytest.approx(w, abs=0)
    assert dy[2:] == pytest.approx(np.linalg.solve(arm.mass_matrix(theta), rhs), rel=1e-10, abs=1e-12)


def test_flexible_rhs_with_disturbances(arm, link, drive, theta_mid, disturbances):
    friction, ripple, load = disturbances
    plant = Plant(arm, drive, PlantParams(friction=friction, ripple=ripple, load=load))
    tr, tl = theta_mid + [2e-3, -1e-3], theta_mid + [0.5e-3, 1e-3]
    wr, wl = np.array([0.8, -0.3]), np.array([0.78, -0.31])
    tau = np.array([0.9, 1.1])
    dy = plant.rhs(0.02, np.concatenate([tr, tl, wr, wl]), tau)
    spring = drive.stiffness * (tr - tl) + drive.damping * (wr - wl)
    rotor = (tau + _ripple(tr) - _friction(wr) - spring) / J_ROTOR
    links = np.linalg.solve(link.mass_matrix(tl), spring + np.array([0.1, -0.2]) - link.bias(tl, wl))
    assert dy[:2] == pytest.approx(wr, abs=0)
    assert dy[2:4] == pytest.approx(wl, abs=0)
    assert dy[4:6] == pytest.approx(rotor, rel=1e-10)
    assert dy[6:8] == pytest.approx(links, rel=1e-9, abs=1e-12)


def test_torque_limit_clips_command(arm):
    plant = Plant(arm, params=PlantParams(torque_limit=np.array([30.0, 20.0])))
    assert plant.limit(np.array([45.0, -25.0])) == pytest.approx([30.0, -20.0])
    assert plant.limit(np.array([3.0, -2.0])) == pytest.approx([3.0, -2.0])


def test_current_loop_lag_is_first_order(arm, theta_mid):
    lag = 2e-3
    plant = Plant(arm, params=PlantParams(current_lag_s=lag))
    assert plant.n_states == 6
    y0 = plant.initial_state(theta_mid)
    command = np.array([1.0, -0.5])
    assert plant.applied_torque(y0, command) == pytest.approx([0.0, 0.0], abs=0)
    assert plant.rhs(0.0, y0, command)[2:4] == pytest.approx([0.0, 0.0], abs=1e-15)  # nothing applied yet
    t = np.linspace(0, 5 * lag, 51)
    sol = solve_ivp(plant.rhs, (0, t[-1]), y0, args=(command,), t_eval=t, **IVP)
    applied = np.array([plant.applied_torque(y, command) for y in sol.y.T])
    expected = command * (1 - np.exp(-t / lag))[:, None]
    assert applied == pytest.approx(expected, abs=1e-10)
    # the rotor is accelerated by the lagged torque: θ̈ = M⁻¹ τ_applied (at rest, no h)
    dy = plant.rhs(t[10], sol.y[:, 10], command)
    m = arm.mass_matrix(sol.y[:2, 10])
    w = sol.y[2:4, 10]
    assert dy[2:4] == pytest.approx(np.linalg.solve(m, applied[10] - arm.bias(sol.y[:2, 10], w)), rel=1e-9)
