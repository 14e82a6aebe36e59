"""Generic-URDF checks: example-robot-data's double pendulum against the textbook closed form,
and UR5 structural checks.

The double pendulum's parameters are parsed from the URDF here with xml.etree; the closed form is
the textbook planar double pendulum (relative joint angles, gravity), generalised to CoMs and a
second joint that are not exactly on the link's axis (angle offsets α):

Both joints turn about x, so the motion lives in the (y, z) plane. Writing a point of that plane
as the complex number y + i z, a rotation by q about +x is multiplication by e^{iq}:

    link-1 CoM   c1 = s1 e^{i q1}                 s1 = lc1 e^{i α1}  (CoM of link 1, link-1 frame)
    joint 2      o2 = d  e^{i q1}                  d  = l1  e^{i αd}  (joint-2 origin, link-1 frame)
    link-2 CoM   c2 = o2 + s2 e^{i (q1+q2)}        s2 = lc2 e^{i α2}  (CoM of link 2, link-2 frame)

With φ = q2 + α2 − αd and I1, I2 the CoM inertias about x (ixx):

    M11 = I1 + m1 lc1² + I2 + m2 (l1² + lc2² + 2 l1 lc2 cos φ)
    M12 = I2 + m2 (lc2² + l1 lc2 cos φ),   M22 = I2 + m2 lc2²
    h1  = −m2 l1 lc2 sin φ (2 q̇1 q̇2 + q̇2²),  h2 = m2 l1 lc2 sin φ q̇1²
    V   = g0 [m1 lc1 sin(q1+α1) + m2 (l1 sin(q1+αd) + lc2 sin(q1+q2+α2))]   (gravity −g0 z)
    g1  = g0 [m1 lc1 cos(q1+α1) + m2 l1 cos(q1+αd) + m2 lc2 cos(q1+q2+α2)]
    g2  = g0 m2 lc2 cos(q1+q2+α2)
"""

import importlib.metadata
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ddrobot import RobotModel

G0 = 9.81  # Pinocchio's default gravity magnitude
TOL = dict(rtol=1e-9, atol=1e-9)


def _robots_dir() -> Path:
    return Path(
        str(
            importlib.metadata.distribution("example-robot-data").locate_file(
                "cmeel.prefix/share/example-robot-data/robots"
            )
        )
    )


ROBOTS = _robots_dir()
SHARE = ROBOTS.parent.parent  # <prefix>/share
DP_URDF = ROBOTS / "double_pendulum_description" / "urdf" / "double_pendulum.urdf"
UR5_URDF = ROBOTS / "ur_description" / "urdf" / "ur5_robot.urdf"


def _vec(text):
    return np.array([float(x) for x in text.split()])


def parse_double_pendulum(path):
    root = ET.parse(path).getroot()
    links = {ln.get("name"): ln for ln in root.findall("link")}
    joints = root.findall("joint")
    assert len(joints) == 2
    j1, j2 = joints
    if j1.find("parent").get("link") != "base_link":
        j1, j2 = j2, j1
    assert j1.find("parent").get("link") == "base_link"
    assert j2.find("parent").get("link") == j1.find("child").get("link")
    for j in (j1, j2):
        assert j.get("type") == "revolute"
        np.testing.assert_array_equal(_vec(j.find("axis").get("xyz")), [1, 0, 0])
        np.testing.assert_array_equal(_vec(j.find("origin").get("rpy")), [0, 0, 0])

    def inertial(link_name):
        ine = links[link_name].find("inertial")
        np.testing.assert_array_equal(_vec(ine.find("origin").get("rpy")), [0, 0, 0])
        com = _vec(ine.find("origin").get("xyz"))
        mass = float(ine.find("mass").get("value"))
        ixx = float(ine.find("inertia").get("ixx"))
        return mass, com, ixx

    m1, com1, i1 = inertial(j1.find("child").get("link"))
    m2, com2, i2 = inertial(j2.find("child").get("link"))
    d = _vec(j2.find("origin").get("xyz"))
    s1 = complex(com1[1], com1[2])
    s2 = complex(com2[1], com2[2])
    dd = complex(d[1], d[2])
    return dict(
        m1=m1,
        m2=m2,
        I1=i1,
        I2=i2,
        lc1=abs(s1),
        a1=np.angle(s1),
        l1=abs(dd),
        ad=np.angle(dd),
        lc2=abs(s2),
        a2=np.angle(s2),
    )


P = parse_double_pendulum(DP_URDF)


def ref_M(q, p=P):
    phi = q[1] + p["a2"] - p["ad"]
    c = np.cos(phi)
    m11 = (
        p["I1"]
        + p["m1"] * p["lc1"] ** 2
        + p["I2"]
        + p["m2"] * (p["l1"] ** 2 + p["lc2"] ** 2 + 2 * p["l1"] * p["lc2"] * c)
    )
    m12 = p["I2"] + p["m2"] * (p["lc2"] ** 2 + p["l1"] * p["lc2"] * c)
    m22 = p["I2"] + p["m2"] * p["lc2"] ** 2
    return np.array([[m11, m12], [m12, m22]])


def ref_h(q, dq, p=P):
    phi = q[1] + p["a2"] - p["ad"]
    k = p["m2"] * p["l1"] * p["lc2"] * np.sin(phi)
    return np.array([-k * (2 * dq[0] * dq[1] + dq[1] ** 2), k * dq[0] ** 2])


def ref_g(q, p=P):
    g2 = G0 * p["m2"] * p["lc2"] * np.cos(q[0] + q[1] + p["a2"])
    g1 = G0 * (p["m1"] * p["lc1"] * np.cos(q[0] + p["a1"]) + p["m2"] * p["l1"] * np.cos(q[0] + p["ad"])) + g2
    return np.array([g1, g2])


@pytest.fixture(scope="module")
def dp():
    return RobotModel.from_urdf(str(DP_URDF), drive="relative", package_dirs=[str(SHARE)])


@pytest.fixture(scope="module")
def samples():
    rng = np.random.default_rng(424242)
    n = 20
    return (rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-4, 4, (n, 2)), rng.uniform(-30, 30, (n, 2)))


def test_parsed_parameters_plausible():
    # guards the parser: the file's numbers, read by eye
    assert P["m1"] == pytest.approx(0.26703)
    assert P["m2"] == pytest.approx(0.33238)
    assert P["l1"] == pytest.approx(0.1)
    assert P["lc2"] == pytest.approx(0.10088, rel=1e-6)
    assert P["I1"] == pytest.approx(0.00040827)


def test_reference_self_consistent(samples):
    """The textbook h equals Christoffel symbols of the textbook M (finite differences)."""
    eps = 1e-6
    for q, dq in zip(samples[0], samples[1], strict=True):
        dM = np.stack(
            [(ref_M(q + eps * e) - ref_M(q - eps * e)) / (2 * eps) for e in np.eye(2)], axis=2
        )  # dM[i, j, k] = ∂M_ij/∂q_k
        G = 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 0, 1))
        np.testing.assert_allclose(ref_h(q, dq), np.einsum("ijk,j,k->i", G, dq, dq), atol=1e-8)


def test_double_pendulum_mass_matrix(dp, samples):
    for q in samples[0]:
        M = np.asarray(dp.mass_matrix(q))
        assert M.shape == (2, 2)
        np.testing.assert_allclose(M, ref_M(q), **TOL, err_msg=f"q={q}")


def test_double_pendulum_bias(dp, samples):
    for q, dq in zip(samples[0], samples[1], strict=True):
        np.testing.assert_allclose(np.asarray(dp.bias(q, dq)), ref_h(q, dq), **TOL, err_msg=f"q={q} dq={dq}")


def test_double_pendulum_gravity(dp, samples):
    for q in samples[0]:
        np.testing.assert_allclose(np.asarray(dp.gravity(q)), ref_g(q), **TOL, err_msg=f"q={q}")


def test_double_pendulum_inverse_forward(dp, samples):
    for q, dq, ddq in zip(*samples, strict=True):
        tau = np.asarray(dp.inverse_dynamics(q, dq, ddq))
        np.testing.assert_allclose(tau, ref_M(q) @ ddq + ref_h(q, dq) + ref_g(q), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(dp.forward_dynamics(q, dq, tau)), ddq, rtol=1e-9, atol=1e-8)


def test_double_pendulum_rotor_inertia_on_joint_diagonal(samples):
    rot = [0.01, 0.02]
    m = RobotModel.from_urdf(str(DP_URDF), drive="relative", package_dirs=[str(SHARE)], rotor_inertia=rot)
    for q, dq in zip(samples[0][:5], samples[1][:5], strict=True):
        np.testing.assert_allclose(np.asarray(m.mass_matrix(q)), ref_M(q) + np.diag(rot), **TOL)
        np.testing.assert_allclose(np.asarray(m.bias(q, dq)), ref_h(q, dq), **TOL)


# ---------------------------------------------------------------- UR5
@pytest.fixture(scope="module")
def ur5():
    assert UR5_URDF.exists()
    return RobotModel.from_urdf(str(UR5_URDF), drive="relative", package_dirs=[str(SHARE)])


@pytest.fixture(scope="module")
def ur5_pin():
    model = pin.buildModelFromUrdf(str(UR5_URDF))
    return model, model.createData()


def test_ur5_dimensions(ur5):
    nq = getattr(ur5, "nq", None)
    if nq is None and hasattr(ur5, "model"):
        nq = ur5.model.nq
    assert nq == 6
    assert np.asarray(ur5.mass_matrix(np.zeros(6))).shape == (6, 6)


def test_ur5_mass_matrix_spd_and_dynamics(ur5, ur5_pin):
    model, data = ur5_pin
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        dq = rng.uniform(-2, 2, 6)
        ddq = rng.uniform(-5, 5, 6)
        M = np.asarray(ur5.mass_matrix(q))
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0
        tau = np.asarray(ur5.inverse_dynamics(q, dq, ddq))
        np.testing.assert_allclose(np.asarray(ur5.forward_dynamics(q, dq, tau)), ddq, rtol=1e-8, atol=1e-8)
        # against Pinocchio called directly (independent of ddrobot's wiring)
        Mp = pin.crba(model, data, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        np.testing.assert_allclose(M, Mp, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tau, pin.rnea(model, data, q, dq, ddq), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(
            np.asarray(ur5.gravity(q)), pin.computeGeneralizedGravity(model, data, q), rtol=1e-9, atol=1e-9
        )
        np.testing.assert_allclose(
            np.asarray(ur5.bias(q, dq)),
            pin.nonLinearEffects(model, data, q, dq) - pin.computeGeneralizedGravity(model, data, q),
            rtol=1e-9,
            atol=1e-9,
        )
