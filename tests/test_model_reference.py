"""Independent closed-form reference for the ddrobot arm (docs/model.md).

Everything below is derived by hand from Table I and the kinematic layout; nothing is computed
with the code under test except the quantities being checked.

Layout (motor coordinates θ = (θ1, θ2), absolute angles, e(a) = (cos a, sin a),
e⊥(a) = (−sin a, cos a) = de/da, φ3 = (θ1+θ2)/2, δ = θ1 − θ2):

    link 1 CG      c1 = l1c e(θ1)
    link 2 CG      c2 = L1 e(θ1) + l2c e(θ2)
    link 3 CG      c3 = L1 e(θ1) + L2 e(θ2) + l3c e(φ3)
    payload CG     cp = L1 e(θ1) + L2 e(θ2) + lp e(φ3),   lp = L3 + offset
    angles         link 1: θ1, link 2: θ2, link 3 and payload: φ3

A point p = A e(θ1) + B e(θ2) + C e(φ3) has J = [A e⊥(θ1) + C/2 e⊥(φ3), B e⊥(θ2) + C/2 e⊥(φ3)];
with e⊥(a)·e⊥(b) = cos(a−b), θ1−θ2 = δ, θ1−φ3 = δ/2, θ2−φ3 = −δ/2:

    (JᵀJ)11 = A² + C²/4 + A C cos(δ/2)
    (JᵀJ)22 = B² + C²/4 + B C cos(δ/2)
    (JᵀJ)12 = A B cos δ + (A + B) C/2 cos(δ/2) + C²/4

Summing m_k JᵀJ + I_k J_φᵀJ_φ (J_φ = [1,0], [0,1], [½,½], [½,½]) plus diag(J1, J2):

    M11 = a11 + (m3 l3c + mp lp) L1 cos(δ/2)
    M22 = a22 + (m3 l3c + mp lp) L2 cos(δ/2)
    M12 = (m2 l2c + (m3+mp) L2) L1 cos δ + (m3 l3c + mp lp)(L1+L2)/2 cos(δ/2) + c12
    a11 = m1 l1c² + I1 + (m2+m3+mp) L1² + q + J1
    a22 = m2 l2c² + I2 + (m3+mp) L2² + q + J2
    c12 = q,    q = (m3 l3c² + mp lp² + I3 + Ip)/4
"""

import numpy as np
import pytest

from ddrobot import Payload, RobotModel
from ddrobot.errors import InputError

# ---------------------------------------------------------------- Table I (docs/model.md)
L1, L2, L3 = 0.25, 0.25, 0.36
M1, M2, M3 = 2.32, 1.69, 2.73
LC1, LC2, LC3 = 0.125, 0.125, 0.18
I1, I2, I3 = 3.45e-3, 2.25e-3, 1.99e-3
J_ROTOR = (1.34e-3, 1.74e-3)
WAFER = (0.058, 0.29e-3, 0.0)  # mass, CG inertia, offset

PAYLOADS = {
    "default": WAFER,
    "none": (0.0, 0.0, 0.0),
    "heavy": (0.5, 1e-3, 0.02),
}

N_CONFIGS = 20
TOL = dict(rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- closed-form reference
def _consts(payload):
    mp, ip, off = payload
    lp = L3 + off
    q = (M3 * LC3**2 + mp * lp**2 + I3 + ip) / 4.0
    a11 = M1 * LC1**2 + I1 + (M2 + M3 + mp) * L1**2 + q + J_ROTOR[0]
    a22 = M2 * LC2**2 + I2 + (M3 + mp) * L2**2 + q + J_ROTOR[1]
    k = M3 * LC3 + mp * lp  # coefficient of the cos(δ/2) terms
    b = (M2 * LC2 + (M3 + mp) * L2) * L1  # coefficient of cos δ
    return a11, a22, q, k, b


def ref_mass_matrix(theta, payload):
    a11, a22, q, k, b = _consts(payload)
    d = theta[0] - theta[1]
    c, ch = np.cos(d), np.cos(d / 2)
    m11 = a11 + k * L1 * ch
    m22 = a22 + k * L2 * ch
    m12 = b * c + k * (L1 + L2) / 2 * ch + q
    return np.array([[m11, m12], [m12, m22]])


def ref_dM_ddelta(theta, payload):
    _, _, _, k, b = _consts(payload)
    d = theta[0] - theta[1]
    s, sh = np.sin(d), np.sin(d / 2)
    d11 = -k * L1 * sh / 2
    d22 = -k * L2 * sh / 2
    d12 = -b * s - k * (L1 + L2) / 4 * sh
    return np.array([[d11, d12], [d12, d22]])


def ref_christoffel(theta, payload):
    """G[i, j, k] = ½(∂M_ij/∂θk + ∂M_ik/∂θj − ∂M_jk/∂θi), ∂/∂θ1 = d/dδ, ∂/∂θ2 = −d/dδ."""
    dm = ref_dM_ddelta(theta, payload)
    sgn = np.array([1.0, -1.0])
    dM = np.einsum("ij,k->ijk", dm, sgn)  # dM[i, j, k] = ∂M_ij/∂θk
    return 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 0, 1))


def ref_bias(theta, dtheta, payload):
    return np.einsum("ijk,j,k->i", ref_christoffel(theta, payload), dtheta, dtheta)


def ref_coefficients(theta, payload):
    G = ref_christoffel(theta, payload)
    M = ref_mass_matrix(theta, payload)
    return {
        "M11": M[0, 0],
        "M12": M[0, 1],
        "M21": M[1, 0],
        "M22": M[1, 1],
        "D111": G[0, 0, 0],
        "D122": G[0, 1, 1],
        "D112": 2 * G[0, 0, 1],
        "D211": G[1, 0, 0],
        "D222": G[1, 1, 1],
        "D212": 2 * G[1, 0, 1],
    }


def _e(a):
    return np.array([np.cos(a), np.sin(a)])


def _eperp(a):
    return np.array([-np.sin(a), np.cos(a)])


def ref_wafer_position(theta):
    t1, t2 = theta
    return L1 * _e(t1) + L2 * _e(t2) + L3 * _e((t1 + t2) / 2)


def ref_jacobian(theta):
    t1, t2 = theta
    p3 = (t1 + t2) / 2
    return np.column_stack([L1 * _eperp(t1) + L3 / 2 * _eperp(p3), L2 * _eperp(t2) + L3 / 2 * _eperp(p3)])


def _numeric_sum_mass_matrix(theta, payload):
    """Σ m JᵀJ + I J_φᵀJ_φ + rotors with the Jacobians as explicit vectors (checks the algebra)."""
    mp, ip, off = payload
    t1, t2 = theta
    p3 = (t1 + t2) / 2
    bodies = [  # (mass, A, B, C, inertia, J_φ)
        (M1, LC1, 0.0, 0.0, I1, (1.0, 0.0)),
        (M2, L1, LC2, 0.0, I2, (0.0, 1.0)),
        (M3, L1, L2, LC3, I3, (0.5, 0.5)),
        (mp, L1, L2, L3 + off, ip, (0.5, 0.5)),
    ]
    M = np.diag(J_ROTOR).astype(float)
    for m, A, B, C, inertia, jphi in bodies:
        J = np.column_stack([A * _eperp(t1) + C / 2 * _eperp(p3), B * _eperp(t2) + C / 2 * _eperp(p3)])
        jp = np.array(jphi)[None, :]
        M += m * J.T @ J + inertia * jp.T @ jp
    return M


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def models():
    out = {}
    for name, (mass, inertia, offset) in PAYLOADS.items():
        if name == "default":
            out[name] = RobotModel.from_urdf()
        else:
            out[name] = RobotModel.from_urdf(payload=Payload(mass=mass, inertia=inertia, offset=offset))
    return out


@pytest.fixture(scope="module")
def samples():
    rng = np.random.default_rng(20240917)
    th = rng.uniform(-np.pi, np.pi, size=(N_CONFIGS, 2))
    dth = rng.uniform(-3.0, 3.0, size=(N_CONFIGS, 2))
    ddth = rng.uniform(-20.0, 20.0, size=(N_CONFIGS, 2))
    return th, dth, ddth


# ---------------------------------------------------------------- self-checks of the reference
@pytest.mark.parametrize("name", list(PAYLOADS))
def test_reference_self_consistent(name, samples):
    """The hand-expanded M equals the explicit Jacobian sum; dM/dδ equals its finite difference."""
    pl = PAYLOADS[name]
    eps = 1e-6
    for th in samples[0]:
        np.testing.assert_allclose(
            ref_mass_matrix(th, pl), _numeric_sum_mass_matrix(th, pl), rtol=1e-13, atol=1e-14
        )
        # θ ± (ε/2, −ε/2) moves δ by ±ε
        dp = (
            ref_mass_matrix(th + [eps / 2, -eps / 2], pl) - ref_mass_matrix(th - [eps / 2, -eps / 2], pl)
        ) / (2 * eps)
        np.testing.assert_allclose(ref_dM_ddelta(th, pl), dp, atol=1e-8)


# ---------------------------------------------------------------- dynamics vs reference
@pytest.mark.parametrize("name", list(PAYLOADS))
def test_mass_matrix_matches_closed_form(name, models, samples):
    m, pl = models[name], PAYLOADS[name]
    for th in samples[0]:
        M = np.asarray(m.mass_matrix(th))
        assert M.shape == (2, 2)
        np.testing.assert_allclose(M, ref_mass_matrix(th, pl), **TOL, err_msg=f"payload={name} theta={th}")


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_bias_matches_closed_form(name, models, samples):
    m, pl = models[name], PAYLOADS[name]
    for th, dth in zip(samples[0], samples[1], strict=True):
        h = np.asarray(m.bias(th, dth))
        assert h.shape == (2,)
        np.testing.assert_allclose(
            h, ref_bias(th, dth, pl), **TOL, err_msg=f"payload={name} theta={th} dtheta={dth}"
        )


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_coefficients_match_closed_form(name, models, samples):
    m, pl = models[name], PAYLOADS[name]
    for th in samples[0]:
        got = m.coefficients(th)
        ref = ref_coefficients(th, pl)
        assert set(ref) <= set(got), f"missing keys {set(ref) - set(got)}"
        for key, val in ref.items():
            np.testing.assert_allclose(got[key], val, **TOL, err_msg=f"{key} payload={name} theta={th}")


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_gravity_is_zero(name, models, samples):
    for th in samples[0][:5]:
        np.testing.assert_allclose(np.asarray(models[name].gravity(th)), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_inverse_dynamics_matches_closed_form(name, models, samples):
    m, pl = models[name], PAYLOADS[name]
    for th, dth, ddth in zip(*samples, strict=True):
        tau = np.asarray(m.inverse_dynamics(th, dth, ddth))
        ref = ref_mass_matrix(th, pl) @ ddth + ref_bias(th, dth, pl)
        np.testing.assert_allclose(tau, ref, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_forward_inverse_dynamics_identity(name, models, samples):
    m = models[name]
    for th, dth, ddth in zip(*samples, strict=True):
        tau = m.inverse_dynamics(th, dth, ddth)
        back = np.asarray(m.forward_dynamics(th, dth, tau))
        np.testing.assert_allclose(back, ddth, rtol=1e-9, atol=1e-9)


def test_forward_dynamics_matches_closed_form(models, samples):
    m, pl = models["default"], PAYLOADS["default"]
    rng = np.random.default_rng(7)
    for th, dth in zip(samples[0], samples[1], strict=True):
        tau = rng.uniform(-5, 5, size=2)
        ref = np.linalg.solve(ref_mass_matrix(th, pl), tau - ref_bias(th, dth, pl))
        np.testing.assert_allclose(np.asarray(m.forward_dynamics(th, dth, tau)), ref, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- structural properties
@pytest.mark.parametrize("name", list(PAYLOADS))
def test_mass_matrix_depends_on_difference_only(name, models, samples):
    m = models[name]
    rng = np.random.default_rng(11)
    for th in samples[0]:
        shift = rng.uniform(-4.0, 4.0)
        np.testing.assert_allclose(
            np.asarray(m.mass_matrix(th + shift)), np.asarray(m.mass_matrix(th)), rtol=0, atol=1e-12
        )
        # and it does change with θ1 − θ2 (guards against a constant M)
    M_a = np.asarray(m.mass_matrix(np.array([0.3, -0.3])))
    M_b = np.asarray(m.mass_matrix(np.array([1.5, -1.5])))
    assert abs(M_a[0, 1] - M_b[0, 1]) > 1e-2


def _christoffel_from_coefficients(c):
    G = np.zeros((2, 2, 2))
    for i in (1, 2):
        G[i - 1, 0, 0] = c[f"D{i}11"]
        G[i - 1, 1, 1] = c[f"D{i}22"]
        G[i - 1, 0, 1] = G[i - 1, 1, 0] = c[f"D{i}12"] / 2
    return G


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_Mdot_minus_2C_skew_symmetric(name, models, samples):
    m = models[name]
    eps = 1e-6
    for th, dth in zip(samples[0], samples[1], strict=True):
        Mdot = (np.asarray(m.mass_matrix(th + eps * dth)) - np.asarray(m.mass_matrix(th - eps * dth))) / (
            2 * eps
        )
        G = _christoffel_from_coefficients(m.coefficients(th))
        C = np.einsum("ijk,k->ij", G, dth)
        N = Mdot - 2 * C
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-6, err_msg=f"theta={th}")
        # C q̇ must reproduce the bias vector
        np.testing.assert_allclose(C @ dth, np.asarray(m.bias(th, dth)), rtol=1e-9, atol=1e-9)


def test_rotors_on_motor_diagonal(models):
    """The payload-free M minus its link part leaves exactly diag(J1, J2) (checks placement in
    motor coordinates: rotor 2 on θ2, not on the relative q2)."""
    th = np.array([0.9, -1.1])
    M = np.asarray(models["none"].mass_matrix(th))
    link = _numeric_sum_mass_matrix(th, (0.0, 0.0, 0.0)) - np.diag(J_ROTOR)
    np.testing.assert_allclose(M - link, np.diag(J_ROTOR), atol=1e-12)


# ---------------------------------------------------------------- kinematics
def test_wafer_position_closed_form(models, samples):
    m = models["default"]
    for th in samples[0]:
        np.testing.assert_allclose(
            np.asarray(m.wafer_position(th)), ref_wafer_position(th), rtol=0, atol=1e-12
        )


def test_radial_position_closed_form(models, samples):
    m = models["default"]
    for th in samples[0]:
        r, direction = m.radial_position(th)
        beta = (th[0] - th[1]) / 2
        assert r == pytest.approx(2 * 0.25 * np.cos(beta) + 0.36, abs=1e-12)
        assert direction == pytest.approx((th[0] + th[1]) / 2, abs=1e-12)
        # r is the distance of the wafer from the base axis (signed along the direction)
        p = ref_wafer_position(th)
        np.testing.assert_allclose(p, r * _e(direction), atol=1e-12)


DIRECTIONS = [-2.5, -1.0, 0.0, 0.4, 1.7, 3.0]


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_inverse_kinematics_round_trip_whole_stroke(models, direction):
    m = models["default"]
    prev_q2 = None
    for r in np.linspace(0.2, 0.7, 50):
        th = np.asarray(m.inverse_kinematics(r, direction), dtype=float)
        beta = np.arccos((r - 0.36) / 0.5)
        np.testing.assert_allclose(
            th,
            [direction + beta, direction - beta],
            rtol=0,
            atol=1e-10,
            err_msg=f"r={r} direction={direction}",
        )
        b = (th[0] - th[1]) / 2
        assert 0.0 < b < np.pi
        r_back, d_back = m.radial_position(th)
        assert r_back == pytest.approx(r, abs=1e-10)
        assert d_back == pytest.approx(direction, abs=1e-10)
        np.testing.assert_allclose(np.asarray(m.wafer_position(th)), r * _e(direction), atol=1e-10)
        q2 = th[1] - th[0]  # relative elbow angle, never wrapped
        assert -2 * np.pi < q2 < 0
        if prev_q2 is not None:
            assert q2 > prev_q2  # extending the arm opens the elbow monotonically
        prev_q2 = q2


def test_inverse_kinematics_across_elbow_pi_crossing(models):
    m = models["default"]
    d = 0.3
    q2 = {}
    for r in (0.36 - 1e-4, 0.36, 0.36 + 1e-4):
        th = np.asarray(m.inverse_kinematics(r, d), dtype=float)
        q2[r] = th[1] - th[0]
        r_back, d_back = m.radial_position(th)
        assert r_back == pytest.approx(r, abs=1e-12)
        assert d_back == pytest.approx(d, abs=1e-12)
    assert q2[0.36] == pytest.approx(-np.pi, abs=1e-10)
    assert q2[0.36 - 1e-4] < -np.pi < q2[0.36 + 1e-4]
    # continuity: 1e-4 m of stroke moves the elbow by ~4e-4 rad, not by 2π
    assert abs(q2[0.36 - 1e-4] - q2[0.36 + 1e-4]) < 1e-3
    # the paper's extremes: r = 0.2 m -> β ≈ 1.90 rad, q2 ≈ -3.79 rad
    th = np.asarray(m.inverse_kinematics(0.2, 0.0), dtype=float)
    assert (th[0] - th[1]) / 2 == pytest.approx(np.arccos(-0.32), abs=1e-10)
    assert th[1] - th[0] == pytest.approx(-3.7931, abs=1e-3)


def test_inverse_kinematics_mid_stroke_paper_value(models):
    th = np.asarray(models["default"].inverse_kinematics(0.45, 0.0), dtype=float)
    np.testing.assert_allclose(th, [1.390, -1.390], atol=5e-4)
    np.testing.assert_allclose(th, [np.arccos(0.18), -np.arccos(0.18)], atol=1e-12)


@pytest.mark.parametrize("r", [0.9, -0.2])
def test_inverse_kinematics_outside_workspace_raises(models, r):
    assert issubclass(InputError, ValueError)
    with pytest.raises(InputError):
        models["default"].inverse_kinematics(r, 0.0)


def test_jacobian(models, samples):
    m = models["default"]
    eps = 1e-6
    for th in samples[0]:
        J = np.asarray(m.jacobian(th))
        assert J.shape == (2, 2)
        fd = np.column_stack(
            [
                (ref_wafer_position(th + eps * e) - ref_wafer_position(th - eps * e)) / (2 * eps)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(J, fd, atol=1e-8)
        fd_code = np.column_stack(
            [
                (np.asarray(m.wafer_position(th + eps * e)) - np.asarray(m.wafer_position(th - eps * e)))
                / (2 * eps)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(J, fd_code, atol=1e-8)
        np.testing.assert_allclose(J, ref_jacobian(th), atol=1e-12)


def test_urdf_rpy_is_scipys_extrinsic_xyz_rotation() -> None:
    """A link's ``rpy`` as the URDF spec reads it (fixed-axis roll, pitch, yaw) equals scipy's
    ``Rotation.from_euler("xyz", rpy)``: 200 random angles, including gimbal-lock pitches."""
    from scipy.spatial.transform import Rotation

    from ddrobot.urdf_io import rpy_matrix

    rng = np.random.default_rng(7)
    locked = [[0.3, np.pi / 2, -1.1], [2.0, -np.pi / 2, 0.4]]
    angles = np.vstack([rng.uniform(-np.pi, np.pi, (200, 3)), locked])
    for rpy in angles:
        np.testing.assert_allclose(rpy_matrix(rpy), Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-15)
