"""Any robot from a URDF: scenario sizing, joint moves, the URDF's limits, gravity in the closed
loop against closed forms, and the compiled loop held to the readable one on several robots."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.examples import EXAMPLES, example
from ddrobot.model import RobotModel
from ddrobot.moves import build_robot_move, check_limits
from ddrobot.references import tool_positions
from ddrobot.simulation import build_plant, simulate

ROOT = Path(__file__).resolve().parent.parent
Z_LIFT = ROOT / "experiments" / "z_lift_move.toml"
UR5 = ROOT / "experiments" / "ur5_joint_move.toml"
PANDA = ROOT / "experiments" / "panda_cartesian_move.toml"
SHORT = {"trajectory.duration_s": 0.3, "trajectory.settle_s": 0.05}
IDEAL = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0}
G = 9.81  # m/s², Pinocchio's default gravity (the URDF default)


# ------------------------------------------------------------------------ scenario
def test_every_example_loads_with_its_tool_frame() -> None:
    for name, entry in EXAMPLES.items():
        path, _ = example(name)
        model = RobotModel.from_urdf(path, tool_frame=entry.tool_frame, locked_joints=entry.locked_joints)
        assert model.pin_model.existFrame(entry.tool_frame), name
        assert not set(entry.locked_joints) & set(model.motor_names), name  # locked: no motor


@pytest.mark.parametrize("name", [*EXAMPLES, "wafer_handler", "theta_r_z"])
def test_tool_positions_are_pinocchios_forward_kinematics(name: str) -> None:
    """The compiled forward kinematics of the tool frame against Pinocchio's
    framesForwardKinematics at random motor positions (revolute, prismatic and mimic joints)."""
    if name in ("wafer_handler", "theta_r_z"):
        robot = build_plant(sc.load() if name == "wafer_handler" else sc.load(Z_LIFT)).model
    else:
        path, entry = example(name)
        robot = RobotModel.from_urdf(path, tool_frame=entry.tool_frame, locked_joints=entry.locked_joints)
    theta = np.random.default_rng(3).uniform(-2.0, 2.0, (40, robot.nq))
    pm, data = robot.pin_model, robot.pin_model.createData()
    fid = pm.getFrameId(robot.spec.tool_frame)
    expected = []
    for q in theta @ robot.T.T:
        pin.framesForwardKinematics(pm, data, q)
        expected.append(data.oMf[fid].translation.copy())
    got = tool_positions(robot, theta)
    assert np.abs(got - np.array(expected)).max() < 1e-12
    assert np.ptp(got, axis=0).max() > 0.05  # the tool moves: the comparison is not of constants


def test_per_motor_keys_are_sized_to_the_robot() -> None:
    s = sc.load(UR5)
    assert len(s["robot"]["rotor_inertia"]) == 6 and len(s["plant"]["friction"]["coulomb"]) == 6
    # a default the motors share is broadcast; one number is one for all
    assert s["plant"]["ripple"]["amplitude"] == [0.05, 0.05, 0.05, 0.005, 0.005, 0.005]
    one = sc.resolve(s, {"plant.disturbance.load_torque": 2.0})
    assert one["plant"]["disturbance"]["load_torque"] == [2.0] * 6
    # the rotors: 1/270 of each joint's link-side inertia at the neutral configuration
    model = RobotModel.from_urdf(example("ur5")[0])
    expected = np.diag(model.mass_matrix(model.neutral())) / sc.ROTOR_RATIO
    np.testing.assert_allclose(s["robot"]["rotor_inertia"], expected, rtol=1e-12)
    # the torque limits default to the URDF's effort limits
    limits = sc.load(UR5, {"plant.torque_limit": sc.DEFAULTS["plant"]["torque_limit"]})["plant"]["torque_limit"]  # noqa: E501
    assert limits == [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
    # the paper's scenario is unchanged by the sizing
    paper = sc.load()
    assert paper["robot"]["rotor_inertia"] == [1.34e-3, 1.74e-3]
    assert paper["plant"]["payload"]["use_urdf"] is False


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"plant.friction.coulomb": [0.1, 0.2]}, "plant.friction.coulomb: [0.1, 0.2] has 2 values; the robot has 6 motors"),  # noqa: E501
        ({"robot.urdf": str(ROOT / "urdf" / "ddr_vacuum_robot.urdf")}, "robot.example: 'ur5' is not allowed with robot.urdf"),  # noqa: E501
        ({"robot.locked_joints": ["no_such_joint"]}, "robot.locked_joints: the URDF has no joint 'no_such_joint'"),  # noqa: E501
        ({"robot.tool_frame": "nowhere"}, "robot.tool_frame: the URDF has no frame 'nowhere'"),
        ({"robot.drive": "belt"}, "robot.drive: 'belt' is not allowed"),
        ({"trajectory.kind": "radial"}, "trajectory.kind: 'radial' is not allowed on this robot"),
        ({"trajectory.start": [0.0] * 5}, "trajectory.end: 6 values; trajectory.start has 5"),
    ],
)  # fmt: skip
def test_bad_robot_input_is_one_line_naming_the_key(overrides: dict, message: str) -> None:
    with pytest.raises(InputError) as err:
        sc.load(UR5, overrides)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_the_cli_refuses_a_wrong_length_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ddrobot.cli", "simulate", str(UR5), "--set", "plant.torque_limit=[1, 2]",
         "--out", str(tmp_path / "r")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "plant.torque_limit" in lines[0] and "6 motors" in lines[0], proc.stderr
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------------ moves
def test_a_joint_move_is_its_profile_on_every_motor() -> None:
    """θ(t) = θ0 + s(t)(θ1 − θ0) with s the minimum-jerk polynomial; θ̇, θ̈ its exact derivatives
    (central differences of the sampled reference agree to their truncation error)."""
    start, end, duration = (
        np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0]),
        np.array([0.6, -1.0, 1.2, -1.7, -1.2, 0.4]),
        1.0,
    )
    move = build_robot_move(
        {"kind": "joint", "start": start.tolist(), "end": end.tolist(), "duration_s": duration}
    )
    robot = RobotModel.from_urdf(example("ur5")[0])
    t = np.linspace(0.001, 1.2, 1200)  # central differences inside the move and after it
    t = t[np.abs(t - duration) > 1e-3]
    ref = move.sample(t, robot)
    tau = np.clip(t / duration, 0, 1)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    np.testing.assert_allclose(ref.theta, start + np.outer(s, end - start), rtol=0, atol=1e-14)
    h = 1e-5
    ahead, behind = move.sample(t + h, robot), move.sample(t - h, robot)
    np.testing.assert_allclose(ref.dtheta, (ahead.theta - behind.theta) / (2 * h), rtol=0, atol=1e-8)
    np.testing.assert_allclose(ref.ddtheta, (ahead.dtheta - behind.dtheta) / (2 * h), rtol=0, atol=1e-6)
    # the tool positions are Pinocchio's forward kinematics of the reference
    data = robot.pin_model.createData()
    pin.framesForwardKinematics(robot.pin_model, data, ref.theta[600])
    np.testing.assert_allclose(
        ref.tool_position[600], data.oMf[robot.pin_model.getFrameId("tool0")].translation
    )


def test_a_joint_sequence_holds_its_dwell() -> None:
    move = build_robot_move({"kind": "joint", "start": [0.0, 0.0], "duration_s": 0.5,
                             "sequence": [{"end": [0.3, -0.2]}, {"dwell_s": 0.2}, {"end": [0.0, 0.1], "duration_s": 0.4}]})  # fmt: skip  # noqa: E501
    robot = RobotModel.from_urdf(example("double_pendulum")[0])
    assert move.duration == pytest.approx(1.1)
    ref = move.sample(np.array([0.0, 0.5, 0.6, 0.7, 1.1, 2.0]), robot)
    np.testing.assert_allclose(ref.theta[[1, 2, 3]], [[0.3, -0.2]] * 3, atol=1e-15)
    np.testing.assert_allclose(ref.theta[[4, 5]], [[0.0, 0.1]] * 2, atol=1e-15)
    np.testing.assert_allclose(ref.dtheta[[0, 2, 4, 5]], 0.0, atol=1e-15)


@pytest.mark.parametrize(
    ("end", "duration", "message"),
    [
        ([0.0, -1.2, 3.5, -1.9, -1.57, 0.0], 1.0, "joint 'elbow_joint' goes above its upper position limit 3.14159 rad"),  # noqa: E501
        ([3.0, -1.2, 1.5, -1.9, -1.57, 0.0], 0.5, "joint 'shoulder_pan_joint' goes faster than its velocity limit 3.15 rad/s"),  # noqa: E501
        ([0.0, -1.0, 1.5, -1.9, -1.57, 0.0], 1.0, "joint 'shoulder_lift_joint' needs"),
    ],
)  # fmt: skip
def test_the_urdf_limits_are_checked_against_the_reference(end: list, duration: float, message: str) -> None:
    path = example("ur5")[0]
    text = path.read_text()
    if "needs" in message:  # a shoulder of 20 N m: the arm's weight alone exceeds it
        i = text.index('<joint name="shoulder_lift_joint"')
        text = text[:i] + text[i:].replace('effort="150.0"', 'effort="20.0"', 1)
    robot = RobotModel.from_urdf(path, urdf_xml=text)
    move = build_robot_move({"kind": "joint", "start": [0.0, -1.2, 1.5, -1.9, -1.57, 0.0], "end": end,
                             "duration_s": duration})  # fmt: skip
    ref = move.sample(np.linspace(0.0, duration, 2001), robot)
    with pytest.raises(InputError, match="^trajectory: ") as err:
        check_limits(ref, robot)
    assert message in str(err.value)
    if "needs" in message:  # at the start, at rest: the shoulder holds the arm's gravity torque
        q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
        g = pin.computeGeneralizedGravity(robot.pin_model, robot.pin_model.createData(), q0)[1]
        assert abs(g) > 20 and f"needs {g:.4g} N m at t = 0 s" in str(err.value)


# ------------------------------------------------------------------------ gravity, closed forms
def test_the_lift_holds_its_moving_mass_against_gravity() -> None:
    """The θ-R-Z handler at rest: the lift's force is (moving mass) × g (closed form) and the wafer
    stays put; the arm's motors carry no gravity (vertical axes)."""
    s = sc.load(Z_LIFT, {**IDEAL, "trajectory.z_end": 0.02, "trajectory.r_end": 0.2, "trajectory.duration_s": 0.2,  # noqa: E501
                         "trajectory.settle_s": 0.8, "plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0})  # fmt: skip  # noqa: E501
    run = simulate(s)
    robot = build_plant(s).model
    mass = robot.total_mass()  # the carriage, the arm and the wafer (payload)
    assert mass == pytest.approx(8.0 + 2.32 + 1.69 + 2.73 + 0.058, rel=1e-12)
    tail = run.timeseries["t"] > 0.8
    force = run.timeseries.loc[tail, "tau_applied.m1"]
    np.testing.assert_allclose(force, mass * G, rtol=2e-4)  # the DOB has removed the model's 15 % error
    for m in ("m2", "m3"):
        assert np.abs(run.timeseries.loc[tail, f"tau_applied.{m}"]).max() < 1e-6
    # the wafer sits below its reference by the lift spring's static sag m g / K, which the
    # lift's encoder (on the forcer) cannot see: the compliance of the drive, in closed form
    sag = mass * G / s["plant"]["flex"]["stiffness"][0]
    np.testing.assert_allclose(run.timeseries.loc[tail, "tool_error"], sag, rtol=1e-3)
    np.testing.assert_allclose(run.timeseries.loc[tail, "twist.m1"], sag, rtol=1e-3)


def test_the_z_lift_runs_every_variant_and_keeps_the_wafer_figures() -> None:
    s = sc.load(Z_LIFT, SHORT)
    run = simulate(s)
    m = run.metrics
    assert m["engine"] == "c" and not m["diverged"]
    assert len(m["tracking_error_rms"]) == 3
    assert {"wafer_error_rms_m", "wafer_slip", "tool_error_rms_m", "settling_time_s"} <= set(m)
    # the wafer is the tool: the planar wafer error and the 3-D tool error agree where z follows
    np.testing.assert_allclose(run.timeseries["wafer_x"], run.timeseries["tool_x"], rtol=0, atol=1e-12)


# ------------------------------------------------------------------------ compiled = readable
@pytest.mark.parametrize(
    "scenario",
    [
        (Z_LIFT, {}),
        (UR5, {"trajectory.duration_s": 1.0}),
        (PANDA, {"trajectory.displacement": [0.03, 0.02, -0.03]}),
    ],
    ids=["theta-r-z", "ur5", "panda"],
)  # fmt: skip
def test_compiled_loops_equal_readable_loop_on_other_robots(scenario: tuple) -> None:
    """Plant.rhs + ServoController.step under the same RK4 give the states of the generated C loop
    and of the numba kernels to 1e-12 (noise and quantized encoders on: the same counts)."""
    path, overrides = scenario
    s = sc.load(path, {**SHORT, **overrides})
    slow = simulate(sc.resolve(s, {"sim.engine": "python"}))
    for engine in ("c", "numba"):
        fast = simulate(sc.resolve(s, {"sim.engine": engine}))
        assert (fast.metrics["engine"], slow.metrics["engine"]) == (engine, "python")
        assert fast.metrics["substeps"]["substeps"] == slow.metrics["substeps"]["substeps"]
        n = len(fast.metrics["tracking_error_rms"])
        # the rotor velocities to 1e-11: a wrist's small rotor (6e-5 kg m² on UR5) turns the rounding
        # of the torque (two solvers of M θ̈ = f) into 1/J ≈ 2e4 times larger accelerations
        tolerances = {"theta_rotor": 1e-12, "theta_link": 1e-12, "dtheta_link": 1e-12, "dtheta_rotor": 1e-11}
        for name, tol in tolerances.items():
            for i in range(1, n + 1):
                a, b = fast.timeseries[f"{name}.m{i}"], slow.timeseries[f"{name}.m{i}"]
                scale = max(1.0, float(np.abs(b).max()))
                np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale, err_msg=f"{engine} {name}.m{i}")
            for i in range(1, n + 1):
                np.testing.assert_array_equal(
                    fast.timeseries[f"theta_encoder.m{i}"], slow.timeseries[f"theta_encoder.m{i}"]
                )


def test_a_prismatic_encoder_counts_in_metres() -> None:
    s = sc.load(Z_LIFT, {**SHORT, "sensor.noise_counts": 0.0})
    run = simulate(s)
    z = run.timeseries["theta_encoder.m1"].to_numpy()
    counts = z * s["sensor"]["counts_per_m"]
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)  # whole counts of 0.1 µm
    arm = run.timeseries["theta_encoder.m2"].to_numpy() * s["sensor"]["counts_per_rev"] / (2 * np.pi)
    np.testing.assert_allclose(arm, np.round(arm), rtol=0, atol=1e-6)


def test_simulate_prints_the_tool_figures_for_a_robot_without_a_wafer(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ddrobot.cli", "simulate", str(UR5), "--set", "trajectory.settle_s=0.1",
         "--out", str(tmp_path / "ur5"), "--json"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert "wafer_error_rms_m" not in metrics and metrics["tool_error_rms_m"] > 0
    assert len(metrics["peak_torque"]) == 6 and not metrics["diverged"]
