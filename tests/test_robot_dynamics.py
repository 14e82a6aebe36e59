"""The compiled rigid-body kernels (``kernels.mass_and_bias`` on ``fast_dynamics.tree_of``) against
Pinocchio on robots with revolute, prismatic and mimic joints, with and without gravity.

The reference is computed here from ``pin`` directly, not from ``RobotModel.dynamics``: Pinocchio's
own model of the same URDF text, evaluated in q = T θ (T the model's motor map, checked to be
[[1, 0], [−1, 1]] for the belt-driven arm) and mapped to motor coordinates,

    M_θ = Tᵀ M_q T + diag(J_rotor),   h_θ = Tᵀ nle_q,   g_θ = Tᵀ g_q,

with ``pin.crba`` (upper triangle, mirrored), ``pin.nonLinearEffects`` (Coriolis, centripetal and
gravity) and ``pin.computeGeneralizedGravity``. Units: rad, N m, kg m² at revolute joints; m, N,
kg at prismatic ones (kg m between the two kinds).
"""

from __future__ import annotations

import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from ci_tools import unavailable

from ddrobot import kernels
from ddrobot.errors import InputError
from ddrobot.fast_dynamics import UnsupportedModel, _check_against_pinocchio, tree_of
from ddrobot.model import RobotModel
from ddrobot.urdf_io import BUNDLED_URDF

ROBOTS = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
TOLERANCE = 1e-11  # relative to the scale of M (h: M (1 + |θ̇|²); g: M |gravity|)
G = 9.81  # m/s², Pinocchio's default gravity is (0, 0, −9.81)

UR5_ROTORS = (0.31, 0.29, 0.12, 0.021, 0.019, 0.017)  # kg m²
PANDA_ROTORS = (0.2, 0.2, 0.15, 0.15, 0.06, 0.06, 0.03)  # kg m², then the finger slide (kg)

# A vertical lift (prismatic z) carrying a two-link horizontal arm (revolute z), a slide along an
# unaligned axis (0.6, 0, 0.8) (its frame only turned about z, so that axis keeps 0.8 upwards) and
# a wrist about a horizontal axis, with off-centre masses and full inertia tensors.
M_CARRIAGE, M_LINK1, M_LINK2, M_SLIDER, M_HAND = 4.0, 2.5, 1.5, 0.8, 0.6  # kg
LIFT_URDF = f"""<?xml version="1.0"?>
<robot name="lift_arm">
  <link name="base"/>
  <link name="carriage">
    <inertial><origin xyz="0.02 -0.01 0.05"/><mass value="{M_CARRIAGE}"/>
      <inertia ixx="0.04" ixy="0.002" ixz="-0.001" iyy="0.05" iyz="0.003" izz="0.03"/></inertial>
  </link>
  <link name="link1">
    <inertial><origin xyz="0.2 0.01 0"/><mass value="{M_LINK1}"/>
      <inertia ixx="0.003" ixy="0.0004" ixz="0" iyy="0.03" iyz="0.0002" izz="0.031"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="0.15 0 0.02"/><mass value="{M_LINK2}"/>
      <inertia ixx="0.002" ixy="0" ixz="0.0003" iyy="0.012" iyz="0" izz="0.013"/></inertial>
  </link>
  <link name="slider">
    <inertial><origin xyz="0.01 0.02 -0.03"/><mass value="{M_SLIDER}"/>
      <inertia ixx="0.001" ixy="0.0001" ixz="0" iyy="0.0012" iyz="-0.0001" izz="0.0009"/></inertial>
  </link>
  <link name="hand">
    <inertial><origin xyz="0 0.04 0.06"/><mass value="{M_HAND}"/>
      <inertia ixx="0.0008" ixy="0" ixz="0.0001" iyy="0.0007" iyz="0" izz="0.0005"/></inertial>
  </link>
  <joint name="lift" type="prismatic">
    <parent link="base"/><child link="carriage"/><origin xyz="0.1 0.05 0.3"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="0.8" effort="500" velocity="1"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="carriage"/><child link="link1"/><origin xyz="0.05 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="3"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="0.4 0 0.02"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="3"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="link2"/><child link="slider"/><origin xyz="0.3 0.02 0" rpy="0 0 0.4"/>
    <axis xyz="0.6 0 0.8"/><limit lower="-0.2" upper="0.2" effort="100" velocity="1"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="slider"/><child link="hand"/><origin xyz="0.05 0 -0.02" rpy="0.3 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="20" velocity="3"/>
  </joint>
</robot>
"""
LIFT_ROTORS = (1.5, 0.05, 0.02, 0.4, 0.003)  # kg (lift), kg m², kg m², kg (slide), kg m²


class PinOnly:
    """What tree_of reads of a RobotModel (``pin_model``, ``T``, ``rotor_inertia``, ``nq`` and
    ``dynamics`` for its check), around a Pinocchio model that RobotModel refuses: joints the
    kernels do not implement, and prismatic joints where this checkout's RobotModel does not
    load them yet (the kernels are tested all the same)."""

    def __init__(
        self, pm: pin.Model, drive: str = "relative", rotors: tuple[float, ...] | None = None
    ) -> None:
        n = pm.nv
        self.pin_model, self.nq, self._data = pm, n, pm.createData()
        self.T = np.eye(n) - np.eye(n, k=-1) if drive == "absolute" else np.eye(n)
        self.rotor_inertia = np.zeros(n) if rotors is None else np.array(rotors, dtype=float)

    def dynamics(self, theta: np.ndarray, dtheta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(θ) with rotors and h(θ, θ̇) + g(θ), as RobotModel.dynamics."""
        q, v = self.T @ theta, self.T @ dtheta
        mq = pin.crba(self.pin_model, self._data, q).copy()
        mq = np.triu(mq) + np.triu(mq, 1).T
        nle = pin.nonLinearEffects(self.pin_model, self._data, q, v)
        return self.T.T @ mq @ self.T + np.diag(self.rotor_inertia), self.T.T @ nle


def _load(xml: str, path: Path | str, drive: str, rotors: tuple[float, ...]) -> RobotModel | PinOnly:
    try:
        return RobotModel.from_urdf(path, urdf_xml=xml, drive=drive, rotor_inertia=rotors)  # type: ignore[arg-type]
    except InputError as refused:
        if "prismatic" not in str(refused):
            raise
        return PinOnly(pin.buildModelFromXML(xml, mimic=True), drive, rotors)


def _lift_model() -> RobotModel | PinOnly:
    return _load(LIFT_URDF, "lift_arm.urdf", "relative", LIFT_ROTORS)


def _robot_file(relative: str) -> Path:
    path = ROBOTS / relative
    if not path.exists():
        unavailable(f"example-robot-data ships no {relative} under {ROBOTS}")
    return path


def _panda_locked(path: Path) -> str:
    """Panda's URDF text with both finger joints fixed (7 motors, no mimic joint left moving)."""
    root = ET.fromstring(path.read_text())
    for joint in root.iter("joint"):
        if joint.get("name") in ("panda_finger_joint1", "panda_finger_joint2"):
            joint.set("type", "fixed")
    return ET.tostring(root, encoding="unicode")


class Case:
    """A robot as the code under test loads it, and its reference built from the URDF text alone."""

    def __init__(self, name: str, xml: str, path: Path, drive: str, rotors: tuple[float, ...]) -> None:
        self.name = name
        self.model = _load(xml, path, drive, rotors)
        self.pin_model = pin.buildModelFromXML(xml, mimic=True)
        self.data = self.pin_model.createData()
        n = self.pin_model.nv
        self.T = np.array(self.model.T, dtype=float)
        assert self.T.shape == (n, n) and (drive == "absolute" or np.array_equal(self.T, np.eye(n)))
        self.rotors = np.diag(rotors)
        prismatic = np.zeros(n, bool)
        for joint in self.pin_model.joints[1:]:
            if joint.nv == 1 and joint.shortname() in (
                "JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"
            ):  # fmt: skip
                prismatic[joint.idx_v] = True
        self.prismatic = prismatic  # in q; θ of the same index has the same range

    def reference(self, theta: np.ndarray, dtheta: np.ndarray) -> tuple[np.ndarray, ...]:
        """M_θ (with rotors), h_θ with gravity, h_θ without, g_θ."""
        pm, data, T = self.pin_model, self.data, self.T
        q, v = T @ theta, T @ dtheta
        mq = pin.crba(pm, data, q).copy()
        mq = np.triu(mq) + np.triu(mq, 1).T
        nle = pin.nonLinearEffects(pm, data, q, v).copy()
        g = pin.computeGeneralizedGravity(pm, data, q).copy()
        return T.T @ mq @ T + self.rotors, T.T @ nle, T.T @ (nle - g), T.T @ g

    def configurations(self, count: int, seed: int = 11) -> list[tuple[np.ndarray, np.ndarray]]:
        """θ within ±π rad (revolute) or ±0.5 m (prismatic), θ̇ within ±4 rad/s or ±1 m/s."""
        rng = np.random.default_rng(seed)
        reach = np.where(self.prismatic, 0.5, np.pi)
        rate = np.where(self.prismatic, 1.0, 4.0)
        return [(rng.uniform(-reach, reach), rng.uniform(-rate, rate)) for _ in range(count)]


def _cases() -> dict[str, tuple[str, Path, str, tuple[float, ...]]]:
    """name: (URDF text, path, drive, rotor inertias); the example-robot-data ones if installed."""
    cases: dict[str, tuple[str, Path, str, tuple[float, ...]]] = {
        "bundled arm (absolute, mimic)": (
            BUNDLED_URDF.read_text(),
            BUNDLED_URDF,
            "absolute",
            (1.34e-3, 1.74e-3),
        ),
        "lift and arm (prismatic)": (LIFT_URDF, Path("lift_arm.urdf"), "relative", LIFT_ROTORS),
    }
    files = {
        "ur5": "ur_description/urdf/ur5_robot.urdf",
        "panda": "panda_description/urdf/panda.urdf",
        "double pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
    }
    available = {name: ROBOTS / rel for name, rel in files.items() if (ROBOTS / rel).exists()}
    if "ur5" in available:
        cases["ur5"] = (available["ur5"].read_text(), available["ur5"], "relative", UR5_ROTORS)
    if "panda" in available:
        path = available["panda"]
        fingers = (*PANDA_ROTORS, 0.5)
        cases["panda (prismatic, mimic fingers)"] = (path.read_text(), path, "relative", fingers)
        # T ≠ I with a prismatic axis in the tree
        cases["panda (absolute drive)"] = (path.read_text(), path, "absolute", fingers)
        cases["panda (fingers locked)"] = (_panda_locked(path), path, "relative", PANDA_ROTORS)
    if "double pendulum" in available:
        path = available["double pendulum"]
        cases["double pendulum"] = (path.read_text(), path, "relative", (0.0, 0.0))
    return cases


CASES = _cases()


@pytest.fixture(scope="module", params=list(CASES), ids=list(CASES))
def case(request: pytest.FixtureRequest) -> Case:
    return Case(request.param, *CASES[request.param])


def _compiled(
    tree: kernels.Tree, theta: np.ndarray, dtheta: np.ndarray, gravity: bool
) -> tuple[np.ndarray, ...]:
    n = tree.motor.shape[0]
    m, h = np.empty((n, n)), np.empty(n)
    kernels.mass_and_bias(tree, theta, dtheta, gravity, m, h, kernels.workspace(tree))
    return m, h


def _assert_matches(case: Case, tree: kernels.Tree, count: int = 6) -> float:
    """The compiled M, h + g, h and g (at zero velocity) equal Pinocchio's; returns the worst
    relative error seen."""
    worst = 0.0
    for theta, dtheta in case.configurations(count):
        m_ref, h_ref, bias_ref, g_ref = case.reference(theta, dtheta)
        scale = np.abs(m_ref).max()
        velocity_scale = scale * (1 + np.abs(dtheta).max() ** 2)
        m, h = _compiled(tree, theta, dtheta, True)
        m_bias, bias = _compiled(tree, theta, dtheta, False)
        _, g = _compiled(tree, theta, np.zeros_like(dtheta), True)
        _, g_off = _compiled(tree, theta, np.zeros_like(dtheta), False)
        errors = {
            "M": (np.abs(m - m_ref).max(), scale),
            "M (gravity off)": (np.abs(m_bias - m_ref).max(), scale),
            "h + g": (np.abs(h - h_ref).max(), velocity_scale),
            "h": (np.abs(bias - bias_ref).max(), velocity_scale),
            "g": (np.abs(g - g_ref).max(), scale * G),
            "g off": (np.abs(g_off).max(), scale * G),
        }
        for what, (err, of) in errors.items():
            assert err <= TOLERANCE * of, (
                f"{case.name}: {what} differs by {err:.3g} ({err / of:.3g} relative)"
            )
            worst = max(worst, err / of)
        assert np.abs(m - m.T).max() <= TOLERANCE * scale  # symmetric (to rounding when T ≠ I)
    return worst


def test_compiled_dynamics_equal_pinocchio(case: Case) -> None:
    tree = tree_of(case.model)
    worst = _assert_matches(case, tree)
    assert worst < TOLERANCE
    if case.prismatic.any():
        assert (tree.bodies[:, kernels._KIND] == kernels._PRISMATIC).any()


def test_the_reference_has_the_features_it_claims() -> None:
    """The cases exercise what they are named after: Panda's finger_joint2 a prismatic mimic along
    −y of finger_joint1 (+y), T ≠ I, gravity loads, locked fingers gone."""
    if "panda (prismatic, mimic fingers)" not in CASES:
        unavailable("example-robot-data ships no Panda")
    panda = Case("panda", *CASES["panda (prismatic, mimic fingers)"])
    assert panda.model.nq == 8 and panda.prismatic.tolist() == [False] * 7 + [True]
    tree = tree_of(panda.model)
    fingers = tree.bodies[-2:]
    np.testing.assert_array_equal(fingers[:, kernels._KIND], [kernels._PRISMATIC] * 2)
    np.testing.assert_array_equal(fingers[:, kernels._AXIS : kernels._AXIS + 3], [[0, 1, 0], [0, -1, 0]])
    np.testing.assert_array_equal(tree.links[-2:, 1], [7, 7])  # both driven by the finger motor
    theta = np.array([0.3, -0.5, 0.2, -1.8, 0.1, 1.4, 0.6, 0.02])
    m, h = _compiled(tree, theta, np.zeros(8), True)
    assert np.abs(h[:7]).max() > 1.0  # N m: the arm holds itself up
    # the fingers slide in opposite directions: their weights along the slide cancel, their
    # masses add (plus the finger motor's 0.5 kg)
    finger_masses = sum(panda.pin_model.inertias[j].mass for j in (8, 9))
    assert m[7, 7] == pytest.approx(finger_masses + 0.5, rel=1e-12)  # kg
    assert panda.pin_model.inertias[8].mass == panda.pin_model.inertias[9].mass
    assert abs(h[7]) < 1e-12 and abs(_compiled(tree, theta, np.zeros(8), False)[1]).max() == 0.0  # N
    locked = Case("locked", *CASES["panda (fingers locked)"])
    assert locked.model.nq == 7 and not locked.pin_model.mimicking_joints.tolist()
    bundled = Case("bundled", *CASES["bundled arm (absolute, mimic)"])
    np.testing.assert_array_equal(bundled.T, [[1, 0], [-1, 1]])
    assert len(bundled.pin_model.mimicking_joints) == 1
    assert not np.array_equal(Case("panda", *CASES["panda (absolute drive)"]).T, np.eye(8))


def test_a_lift_holds_the_weight_of_all_it_carries() -> None:
    """Closed forms of the lift: g_lift = m_total · 9.81 N and M_lift,lift = m_total + J_lift (kg)
    in every pose; the slide along (0.6, 0, 0.8) holds 0.8 of what it carries; the revolute z
    joints hold nothing."""
    model = _lift_model()
    tree = tree_of(model)
    np.testing.assert_array_equal(tree.bodies[:, kernels._KIND], [1, 0, 0, 1, 0])
    np.testing.assert_allclose(tree.bodies[3, kernels._AXIS : kernels._AXIS + 3], [0.6, 0, 0.8], atol=1e-15)
    total = M_CARRIAGE + M_LINK1 + M_LINK2 + M_SLIDER + M_HAND
    rng = np.random.default_rng(5)
    for _ in range(5):
        theta = np.array(
            [rng.uniform(-0.5, 0.5), *rng.uniform(-3, 3, 2), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)]
        )
        m, g = _compiled(tree, theta, np.zeros(5), True)
        assert g[0] == pytest.approx(total * G, rel=1e-13)  # N
        assert g[3] == pytest.approx(0.8 * (M_SLIDER + M_HAND) * G, rel=1e-13)  # N
        np.testing.assert_allclose(g[1:3], 0.0, atol=1e-12)  # N m
        assert abs(g[4]) > 0.01  # the wrist's horizontal axis does carry the hand's weight
        assert m[0, 0] == pytest.approx(total + LIFT_ROTORS[0], rel=1e-13)  # kg
        _, h = _compiled(tree, theta, np.zeros(5), False)
        np.testing.assert_array_equal(h, 0.0)
    assert sum(inertia.mass for inertia in model.pin_model.inertias) == pytest.approx(total)


def test_continuous_joints_are_refused_clearly() -> None:
    """Pinocchio's continuous joint (JointModelRUB*: nq = 2, nv = 1) is not in the kernels: tree_of
    names the joint type. RobotModel either refuses the URDF in one line or loads the joints as
    revolute ones, which the kernels then reproduce."""
    path = _robot_file("double_pendulum_description/urdf/double_pendulum_continuous.urdf")
    try:
        model = RobotModel.from_urdf(path, rotor_inertia=(0.0, 0.0), drive="relative")
    except InputError as refused:
        assert "\n" not in str(refused)
    else:
        assert model.nq == 2 and tree_of(model).links.shape == (2, 2)  # tree_of checks it
    pm = pin.buildModelFromUrdf(str(path), mimic=True)
    with pytest.raises(UnsupportedModel, match=r"JointModelRUB[XYZ] \(a continuous joint") as refused:
        tree_of(PinOnly(pm))
    assert "\n" not in str(refused.value)


def _one_joint_urdf(kind: str) -> str:
    return f"""<robot name="one"><link name="base"/>
      <link name="body"><inertial><mass value="1"/>
        <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
      <joint name="odd" type="{kind}"><parent link="base"/><child link="body"/>
        <axis xyz="0 0 1"/></joint></robot>"""


@pytest.mark.parametrize(
    "kind,shortname", [("planar", "JointModelPlanar"), ("floating", "JointModelFreeFlyer")]
)
def test_urdf_joints_beyond_revolute_and_prismatic_are_refused(kind: str, shortname: str) -> None:
    pm = pin.buildModelFromXML(_one_joint_urdf(kind), mimic=True)
    with pytest.raises(InputError):
        RobotModel.from_urdf("one.urdf", urdf_xml=_one_joint_urdf(kind), rotor_inertia=(0.0,) * pm.nv)
    with pytest.raises(UnsupportedModel) as refused:
        tree_of(PinOnly(pm))
    message = str(refused.value)
    assert "\n" not in message and f"'odd' is of type {shortname}" in message
    assert 'sim.engine = "python"' in message


@pytest.mark.parametrize(
    "joint",
    [
        pin.JointModelSpherical(),
        pin.JointModelHZ(0.01),
        pin.JointModelTranslation(),
        pin.JointModelUniversal(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])),
    ],
    ids=lambda j: j.shortname(),
)
def test_other_joints_with_nq_equal_nv_are_refused(joint: pin.JointModel) -> None:
    """Joints RobotModel would let through (nq = nv) but the kernels do not implement."""
    pm = pin.Model()
    j = pm.addJoint(0, joint, pin.SE3.Identity(), "odd")
    pm.appendBodyToJoint(j, pin.Inertia.FromBox(1.0, 0.1, 0.2, 0.3), pin.SE3.Identity())
    with pytest.raises(UnsupportedModel, match=f"'odd' is of type {joint.shortname()},") as refused:
        tree_of(PinOnly(pm))
    assert "\n" not in str(refused.value)


@pytest.mark.parametrize(
    "perturb",
    ["mass", "prismatic as revolute", "axis", "origin"],
)
def test_a_perturbed_tree_is_refused(perturb: str) -> None:
    """The tolerance can fail: a slightly wrong tree of the lift fails both the check tree_of runs
    and this file's comparison."""
    model = _lift_model()
    tree = tree_of(model, check=False)
    _check_against_pinocchio(model, tree)  # the tree as built passes
    bodies = tree.bodies.copy()
    if perturb == "mass":
        bodies[3, kernels._MASS] *= 1 + 1e-8
    elif perturb == "prismatic as revolute":
        bodies[3, kernels._KIND] = kernels._REVOLUTE
    elif perturb == "axis":
        bodies[0, kernels._AXIS : kernels._AXIS + 3] = [0.0, np.sin(1e-7), np.cos(1e-7)]
    else:
        bodies[4, kernels._POS] += 1e-8  # m
    wrong = tree._replace(bodies=bodies)
    with pytest.raises(UnsupportedModel, match="differ from Pinocchio"):
        _check_against_pinocchio(model, wrong)
    case = Case("lift", LIFT_URDF, Path("lift_arm.urdf"), "relative", LIFT_ROTORS)
    _assert_matches(case, tree)
    with pytest.raises(AssertionError, match="differs by"):
        _assert_matches(case, wrong)
