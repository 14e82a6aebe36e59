"""Cartesian moves (ddrobot.cartesian) against references the code did not produce: plain
Pinocchio forward kinematics and Jacobians of the sampled θ, the closed-form minimum-jerk profile,
central finite differences on a fine grid, and a Gauss–Newton inverse kinematics written here."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from ddrobot.cartesian import IK_TOLERANCE, SINGULAR_THRESHOLD, CartesianMove, cartesian_move
from ddrobot.errors import InputError
from ddrobot.examples import example
from ddrobot.model import RobotModel
from ddrobot.trajectory import MinimumJerk, SCurve

DURATION = 1.5  # s
T_2KHZ = np.arange(3001) / 2000.0  # s: the move sampled at 2 kHz
UR5_START = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])  # rad
PANDA_START = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])  # rad
CASES = {
    "ur5": (UR5_START, np.array([0.1, 0.1, -0.05])),  # m
    "panda": (PANDA_START, np.array([0.1, -0.1, 0.1])),
}


def robot_of(name: str) -> RobotModel:
    path, entry = example(name)
    return RobotModel.from_urdf(path, locked_joints=entry.locked_joints, tool_frame=entry.tool_frame)


def min_jerk(t: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ṡ, s̈ of 10τ³ − 15τ⁴ + 6τ⁵ (written out here, not taken from ddrobot)."""
    tau = np.clip(t / T, 0.0, 1.0)
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5, (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T,
            (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2)  # fmt: skip


class Kin:
    """Forward kinematics and Jacobians of a robot in motor coordinates, straight from Pinocchio."""

    def __init__(self, robot: RobotModel) -> None:
        self.robot, self.model = robot, robot.pin_model
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(robot.spec.tool_frame)

    def pose(self, theta: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, self.robot.T @ theta)
        return self.data.oMf[self.frame].copy()

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        q = self.robot.T @ theta
        j = pin.computeFrameJacobian(self.model, self.data, q, self.frame, pin.LOCAL_WORLD_ALIGNED)
        return j @ self.robot.T

    def djacobian(self, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        q, v = self.robot.T @ theta, self.robot.T @ dtheta
        pin.computeJointJacobiansTimeVariation(self.model, self.data, q, v)
        dj = pin.getFrameJacobianTimeVariation(self.model, self.data, self.frame, pin.LOCAL_WORLD_ALIGNED)
        return dj @ self.robot.T

    def ik(self, p: np.ndarray, R: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Gauss–Newton on position and orientation (least squares), to 1e-13."""
        for _ in range(100):
            M = self.pose(theta)
            e = np.concatenate([p - M.translation, pin.log3(R @ M.rotation.T)])
            if np.linalg.norm(e) < 1e-13:
                return theta
            theta = theta + np.linalg.lstsq(self.jacobian(theta), e, rcond=None)[0]
        raise AssertionError("test IK did not converge")


def one_line_error(call) -> str:
    with pytest.raises(InputError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.fixture(scope="module", params=list(CASES))
def sampled(request):
    name = request.param
    robot = robot_of(name)
    start, delta = CASES[name]
    move = CartesianMove(start, delta, MinimumJerk(DURATION))
    return name, robot, move, move.sample(T_2KHZ, robot)


# ----------------------------------------------------------------------------- the path
def test_tool_on_the_line_with_orientation_held(sampled):
    name, robot, move, ref = sampled
    kin = Kin(robot)
    start, delta = CASES[name]
    M0 = kin.pose(start)
    s = min_jerk(T_2KHZ, DURATION)[0]
    assert ref.theta.shape == (len(T_2KHZ), robot.nq) and ref.tool_position.shape == (len(T_2KHZ), 3)
    for k in range(len(T_2KHZ)):
        M = kin.pose(ref.theta[k])
        assert np.linalg.norm(M.translation - (M0.translation + s[k] * delta)) <= IK_TOLERANCE
        assert np.linalg.norm(pin.log3(M0.rotation @ M.rotation.T)) <= IK_TOLERANCE
        assert np.allclose(ref.tool_position[k], M.translation, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(ref.theta[0], start)
    assert np.linalg.norm(kin.pose(ref.theta[-1]).translation - (M0.translation + delta)) <= IK_TOLERANCE
    assert np.all(ref.dtheta[[0, -1]] == 0) and np.all(ref.ddtheta[[0, -1]] == 0)


def test_tool_velocity_and_acceleration_follow_the_profile(sampled):
    """J θ̇ = [ṡ Δ; 0] and J θ̈ + J̇ θ̇ = [s̈ Δ; 0] (Pinocchio's J̇), along the whole move."""
    name, robot, move, ref = sampled
    kin = Kin(robot)
    delta = CASES[name][1]
    _, ds, dds = min_jerk(T_2KHZ, DURATION)
    for k in range(0, len(T_2KHZ), 10):
        jac = kin.jacobian(ref.theta[k])
        twist = jac @ ref.dtheta[k]
        np.testing.assert_allclose(twist[:3], ds[k] * delta, rtol=0, atol=1e-10)
        np.testing.assert_allclose(twist[3:], 0.0, rtol=0, atol=1e-10)
        accel = jac @ ref.ddtheta[k] + kin.djacobian(ref.theta[k], ref.dtheta[k]) @ ref.dtheta[k]
        np.testing.assert_allclose(accel[:3], dds[k] * delta, rtol=0, atol=1e-9)
        np.testing.assert_allclose(accel[3:], 0.0, rtol=0, atol=1e-9)


def _central(move: CartesianMove, robot: RobotModel, times: np.ndarray, h: float):
    """Central differences of θ and θ̇ at ``times`` with step h (s), and the analytic values."""
    n = len(times)
    ref = move.sample(np.concatenate([times - h, times, times + h]), robot)
    d1 = (ref.theta[2 * n:] - ref.theta[:n]) / (2 * h)
    d2 = (ref.dtheta[2 * n:] - ref.dtheta[:n]) / (2 * h)
    return d1, d2, ref.dtheta[n:2 * n], ref.ddtheta[n:2 * n]


def test_rates_are_the_derivatives_of_the_positions(sampled):
    """θ̇ and θ̈ against central differences of θ and θ̇ (h = 1e-4 s). The differences' truncation
    error is O(h²): with 2h it is 4× larger, so |D_h − D_2h| / 3 measures it and Richardson's
    (4 D_h − D_2h) / 3 is good to O(h⁴) (~1e-12 here) — the analytic rates must match that."""
    name, robot, move, _ = sampled
    times = np.linspace(0.05, DURATION - 0.05, 29)
    h = 1e-4
    fd1, fd2, dtheta, ddtheta = _central(move, robot, times, h)
    fd1_2h, fd2_2h, _, _ = _central(move, robot, times, 2 * h)
    truncation1, truncation2 = np.abs(fd1_2h - fd1) / 3, np.abs(fd2_2h - fd2) / 3
    assert np.max(truncation1) < 1e-7 and np.max(truncation2) < 1e-6  # the FD is fine enough to judge
    assert np.all(np.abs(fd1 - dtheta) <= 2 * truncation1 + 1e-10)
    assert np.all(np.abs(fd2 - ddtheta) <= 2 * truncation2 + 1e-9)
    np.testing.assert_allclose((4 * fd1 - fd1_2h) / 3, dtheta, rtol=0, atol=1e-9)
    np.testing.assert_allclose((4 * fd2 - fd2_2h) / 3, ddtheta, rtol=0, atol=5e-9)


def test_redundant_acceleration_is_not_just_the_minimum_norm_one():
    """On the Panda (7 motors, 6-D task) J⁺(ẍ − J̇θ̇) is not the derivative of the minimum-norm θ̇;
    the sampled θ̈ is (the FD test above), and the two differ by far more than its tolerance."""
    robot = robot_of("panda")
    start, delta = CASES["panda"]
    move = CartesianMove(start, delta, MinimumJerk(DURATION))
    kin = Kin(robot)
    times = np.array([0.4, 0.75, 1.1])
    fd1, fd2, dtheta, ddtheta = _central(move, robot, times, 1e-4)
    _, _, dds = min_jerk(times, DURATION)
    for k, _ in enumerate(times):
        ref = move.sample(times[k:k + 1], robot)
        jac = kin.jacobian(ref.theta[0])
        xdd = np.concatenate([dds[k] * delta, np.zeros(3)])
        bias = kin.djacobian(ref.theta[0], ref.dtheta[0]) @ ref.dtheta[0]  # J̇ θ̇
        minimum_norm = np.linalg.pinv(jac) @ (xdd - bias)
        assert np.max(np.abs(minimum_norm - fd2[k])) > 1e-4
        assert np.max(np.abs(ddtheta[k] - fd2[k])) < 1e-6


def test_reference_does_not_depend_on_the_sampling():
    """The same times sampled at 2 kHz, at 1 kHz, alone and shuffled give the same θ, θ̇, θ̈ (Panda:
    the null-space motion too), and the move is at rest before 0 and after its end."""
    robot = robot_of("panda")
    start, delta = CASES["panda"]
    move = CartesianMove(start, delta, MinimumJerk(DURATION))
    coarse = move.sample(T_2KHZ, robot)
    half = move.sample(T_2KHZ[::2], robot)
    alone = move.sample(T_2KHZ[2400:2401], robot)
    for other, rows in ((half, slice(None, None, 2)), (alone, slice(2400, 2401))):
        for name in ("theta", "dtheta", "ddtheta"):
            a, b = getattr(coarse, name)[rows], getattr(other, name)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    order = np.random.default_rng(1).permutation(len(T_2KHZ))
    shuffled = move.sample(T_2KHZ[order], robot)
    np.testing.assert_allclose(shuffled.theta, coarse.theta[order], rtol=0, atol=1e-12)
    outside = move.sample(np.array([-1.0, 0.0, DURATION, DURATION + 2.0]), robot)
    np.testing.assert_array_equal(outside.theta[0], start)
    np.testing.assert_allclose(outside.theta[3], coarse.theta[-1], rtol=0, atol=1e-12)
    assert np.all(outside.dtheta == 0) and np.all(outside.ddtheta == 0)


# ----------------------------------------------------------------------------- fewer motors
def _planar_arm() -> RobotModel:
    """The double pendulum with a tip 0.1 m beyond joint 2 (its ``link2`` frame is on joint 2's axis)."""
    path, _ = example("double_pendulum")
    tip = ('<link name="tip"/><joint name="tip_joint" type="fixed"><parent link="link2"/>'
           '<child link="tip"/><origin xyz="0 0 0.1" rpy="0 0 0"/></joint></robot>')  # fmt: skip
    return RobotModel.from_urdf(path, urdf_xml=path.read_text().replace("</robot>", tip), tool_frame="tip")


def test_planar_arm_follows_a_line_in_its_plane():
    """Two motors: position only. The arm's joints turn about x, so lines in the y-z plane are
    followable; the tool stays on one and θ̇ gives its velocity."""
    robot = _planar_arm()
    kin = Kin(robot)
    start, delta = np.array([0.5, -1.0]), np.array([0.0, 0.03, -0.02])
    ref = CartesianMove(start, delta, MinimumJerk(DURATION)).sample(T_2KHZ, robot)
    p0 = kin.pose(start).translation
    s, ds, _ = min_jerk(T_2KHZ, DURATION)
    for k in range(0, len(T_2KHZ), 5):
        assert np.linalg.norm(kin.pose(ref.theta[k]).translation - (p0 + s[k] * delta)) <= IK_TOLERANCE
        np.testing.assert_allclose(kin.jacobian(ref.theta[k])[:3] @ ref.dtheta[k], ds[k] * delta, atol=1e-10)
    message = one_line_error(
        lambda: CartesianMove(start, np.array([0.01, 0.03, 0.0]), MinimumJerk(DURATION)).check(robot, T_2KHZ)
    )
    assert message.startswith("trajectory: the path leaves the reachable workspace at t = ")
    assert "orientation" not in message


def test_planar_arm_tool_on_a_joint_axis_is_singular():
    """The example's own tool frame (link2) sits on joint 2's axis: the position Jacobian has rank 1."""
    robot = robot_of("double_pendulum")
    move = CartesianMove(np.array([0.5, -1.0]), np.array([0.0, 0.02, 0.0]), MinimumJerk(1.0))
    message = one_line_error(lambda: move.check(robot, T_2KHZ))
    assert "singular" in message and "3-D task Jacobian" in message and "t = 0 s" in message


def test_wafer_handler_absolute_drive():
    """Motor coordinates θ with q = T θ (T ≠ I): the wafer goes on a horizontal line (an s-curve)."""
    robot = RobotModel.from_urdf()
    assert not np.allclose(robot.T, np.eye(robot.nq))
    kin = Kin(robot)
    delta = np.array([0.05, 0.08, 0.0])
    profile = SCurve(float(np.linalg.norm(delta)), 0.3, 1.5, 20.0)
    ref = CartesianMove(None, delta, profile).sample(np.linspace(0, profile.duration, 801), robot)
    p0 = kin.pose(robot.neutral()).translation
    sample = profile.evaluate(ref.t)
    for k in range(0, len(ref.t), 4):
        assert np.linalg.norm(kin.pose(ref.theta[k]).translation - (p0 + sample.position[k] * delta)) <= 1e-10
        velocity = kin.jacobian(ref.theta[k])[:3] @ ref.dtheta[k]
        np.testing.assert_allclose(velocity, sample.velocity[k] * delta, rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------- errors
def test_unreachable_displacement():
    robot = robot_of("ur5")
    move = CartesianMove(UR5_START, np.array([5.0, 0.0, 0.0]), MinimumJerk(DURATION))
    message = one_line_error(lambda: move.check(robot, T_2KHZ))
    found = re.match(
        r"trajectory: the path leaves the reachable workspace at t = ([0-9.e-]+) s \(s = ([0-9.e-]+)\): the "
        r"tool position \(([-0-9.e]+), ([-0-9.e]+), ([-0-9.e]+)\) m, orientation held, is not reached to "
        r"1e-10 m / rad",
        message,
    )
    assert found, message
    t, s = float(found[1]), float(found[2])
    assert 0 < t < DURATION and 0 < s < 1
    np.testing.assert_allclose(s, min_jerk(np.array([t]), DURATION)[0][0], rtol=1e-5)
    p0 = Kin(robot).pose(UR5_START).translation
    tool = [float(found[i]) for i in (3, 4, 5)]
    np.testing.assert_allclose(tool, p0 + s * np.array([5.0, 0, 0]), atol=1e-5)
    with pytest.raises(InputError, match="reachable workspace"):
        move.sample(T_2KHZ, robot)  # sample runs the same checks


def test_joint_limit_crossed_on_the_joint_limited_ur5():
    """Shoulder pan at 3.0 rad, the tool 0.2 m along the tangent of its circle: the pan passes π."""
    path, _ = example("ur5")
    robot = RobotModel.from_urdf(path.parent / "ur5_joint_limited_robot.urdf", tool_frame="tool0")
    start = UR5_START.copy()
    start[0] = 3.0
    tangent = Kin(robot).jacobian(start)[:3, 0]
    move = CartesianMove(start, 0.2 * tangent / np.linalg.norm(tangent), MinimumJerk(DURATION))
    message = one_line_error(lambda: move.check(robot, T_2KHZ))
    assert message.startswith("trajectory: joint 'shoulder_pan_joint' goes above its upper limit at t = ")
    assert "allowed [-3.14159, 3.14159] rad" in message and "q = 3.1416" in message
    # the same move on the UR5 without the tight limits is fine
    CartesianMove(start, 0.2 * tangent / np.linalg.norm(tangent), MinimumJerk(DURATION)).check(
        robot_of("ur5"), T_2KHZ
    )


def test_joint_limit_crossed_on_the_panda_joint_4():
    robot = robot_of("panda")
    start = np.array([0.0, -0.5, 0.0, -0.3, 0.0, 1.6, 0.8])  # joint 4 near its upper limit -0.0698 rad
    move = CartesianMove(start, np.array([0.15, 0.0, 0.0]), MinimumJerk(DURATION))
    message = one_line_error(lambda: move.check(robot, T_2KHZ))
    assert message.startswith("trajectory: joint 'panda_joint4' goes above its upper limit at t = ")
    assert "allowed [-3.0718, -0.0698] rad" in message


def test_singularity_of_the_stretched_ur5():
    """From a bent arm, the tool moves outward along the arm to where the elbow is at 3e-4 rad
    (reachable, but σ_min of the 6-D Jacobian there is ~5e-5): a singularity on the way."""
    robot = robot_of("ur5")
    kin = Kin(robot)
    end = np.array([0.3, -1.0, 3e-4, -1.0, 1.2, 0.4])
    M = kin.pose(end)
    model, data = robot.pin_model, kin.data
    shoulder = data.oMi[model.getJointId("shoulder_lift_joint")].translation
    wrist = data.oMi[model.getJointId("wrist_1_joint")].translation
    outward = (wrist - shoulder) / np.linalg.norm(wrist - shoulder)
    assert np.linalg.svd(kin.jacobian(end), compute_uv=False)[-1] < SINGULAR_THRESHOLD
    bent = end.copy()
    bent[2] = 0.6
    start = kin.ik(M.translation - 0.1 * outward, M.rotation, bent)
    assert start[2] > 0.5 and np.linalg.svd(kin.jacobian(start), compute_uv=False)[-1] > 0.1
    move = CartesianMove(start, 0.1 * outward, MinimumJerk(DURATION))
    message = one_line_error(lambda: move.check(robot, T_2KHZ))
    found = re.match(
        r"trajectory: the path passes a singularity at t = ([0-9.e-]+) s \(s = ([0-9.e-]+), tool at .* m\): "
        r"the smallest singular value of the 6-D task Jacobian is ([0-9.e-]+), allowed ≥ 0.001",
        message,
    )
    assert found, message
    assert 1.0 < float(found[1]) <= DURATION and float(found[3]) < SINGULAR_THRESHOLD


def test_neutral_start_of_the_ur5_is_singular():
    """start omitted: robot.neutral() (all zero on the UR5: stretched out, wrist aligned)."""
    move = CartesianMove(None, np.array([0.0, 0.0, -0.1]), MinimumJerk(1.0))
    message = one_line_error(lambda: move.check(robot_of("ur5"), T_2KHZ))
    assert message.startswith("trajectory: the path passes a singularity at t = 0 s (s = 0,")


def test_wrong_length_start():
    move = CartesianMove(np.zeros(5), np.array([0.1, 0.0, 0.0]), MinimumJerk(1.0))
    message = one_line_error(lambda: move.check(robot_of("ur5"), T_2KHZ))
    assert message.startswith(
        "trajectory.start: [0.0, 0.0, 0.0, 0.0, 0.0] has 5 values; the robot has 6 motors (shoulder_pan_joint"
    )


# ----------------------------------------------------------------------------- the table
def test_table_minimum_jerk_and_defaults():
    move = cartesian_move({"kind": "cartesian", "displacement": [0.1, 0.0, -0.05], "settle_s": 0.5})
    assert move.kind == "cartesian" and move.start is None and move.duration == 1.0
    np.testing.assert_array_equal(move.displacement, [0.1, 0.0, -0.05])
    move = cartesian_move({"start": list(UR5_START), "displacement": [0, 0, 0.1], "duration_s": 2.5})
    np.testing.assert_array_equal(move.start, UR5_START)
    assert isinstance(move.profile, MinimumJerk) and move.duration == 2.5


def test_table_s_curve_along_the_path():
    move = cartesian_move({"displacement": [0.3, 0.4, 0.0], "profile": "s-curve", "v_max": 0.25,
                           "a_max": 1.0, "j_max": 10.0})  # fmt: skip
    assert isinstance(move.profile, SCurve) and move.profile.distance == pytest.approx(0.5)
    assert move.duration == pytest.approx(SCurve(0.5, 0.25, 1.0, 10.0).duration)


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ({"displacement": [0.1, 0, 0], "speed": 1.0},
         r"^trajectory\.speed: unknown key .*allowed: kind, start, displacement, profile"),
        ({"start": [0.0] * 6}, r"^trajectory\.displacement: missing"),
        ({"displacement": [0.1, 0.0]},
         r"^trajectory\.displacement: \[0\.1, 0\.0\] is not allowed; 3 numbers"),
        ({"displacement": [0.1, "a", 0]}, r"^trajectory\.displacement\[1\]: 'a' is not allowed"),
        ({"displacement": [0.1, 0, 0], "start": 3}, r"^trajectory\.start: 3 is not allowed"),
        ({"displacement": [0.1, 0, 0], "kind": "joint"}, r"^trajectory\.kind: 'joint' is not allowed"),
        ({"displacement": [0.1, 0, 0], "profile": "trapezoid"},
         r"^trajectory\.profile: 'trapezoid' is not allowed"),
        ({"displacement": [0.1, 0, 0], "duration_s": -1}, r"^trajectory\.duration_s: -1 s is not allowed"),
        ({"displacement": [0, 0, 0], "profile": "s-curve", "v_max": 1, "a_max": 1, "j_max": 1},
         r"^trajectory: an s-curve needs a move of non-zero length"),
    ],
)
def test_table_errors(table, expected):
    message = one_line_error(lambda: cartesian_move(table))
    assert re.search(expected, message), message
