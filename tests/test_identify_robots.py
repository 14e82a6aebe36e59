"""ddrobot excite / identify on the other robots: the θ-R-Z handler (a prismatic Z lift under
gravity) and UR5 (six motors, gravity), against the plant's own model (docs/identification.md)."""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from ddrobot import scenario as sc
from ddrobot.excite import design_excitation, joint_bounds, write_excitation
from ddrobot.identify import identify
from ddrobot.regressor import MotorRegressor, base_parameters
from ddrobot.simulation import build_robot, simulate

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
IDEAL = ["sensor.counts_per_rev=0", "sensor.noise_counts=0"]


def _run(source: Path, out: Path, **design: object) -> dict:
    """excite → simulate (ideal encoder) → identify, in process; the result and its truth."""
    start = time.perf_counter()
    scenario = sc.load(source)
    exc = design_excitation(scenario, **design)
    paths = write_excitation(exc, scenario, str(source), out, [])
    plant = sc.load(paths["scenario"], IDEAL)
    run = simulate(plant)
    result = identify(run.timeseries, plant, "tau_applied")
    truth = build_robot(plant, controller=False)  # the plant's own model
    reg = MotorRegressor(truth)
    base = base_parameters(reg)
    assert base.names == result.base.names
    fr = plant["plant"]["friction"]
    want = base.of(reg.parameters(truth, fr["coulomb"], fr["viscous"]))
    # each base parameter's share of the torque: its column's RMS at random states times the error,
    # relative to the RMS torque (near-zero parameters, e.g. an off-diagonal inertia, have no scale)
    y = reg(*reg.random_states(300, seed=5)).reshape(-1, reg.size)[:, base.independent]
    column = np.sqrt(np.mean(y**2, axis=0))
    torque = float(np.sqrt(np.mean((y @ want) ** 2)))
    return {
        "design": exc,
        "scenario": plant,
        "truth": truth,
        "result": result,
        "want": want,
        "torque_share": np.abs(result.base_ls - want) * column / torque,
        "torque_error": float(np.sqrt(np.mean((y @ (result.base_ls - want)) ** 2)) / torque),
        "seconds": time.perf_counter() - start,
        "excitation": paths["scenario"],
    }


# ----------------------------------------------------------------------------- θ-R-Z handler
@pytest.fixture(scope="module")
def zlift(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return _run(
        EXPERIMENTS / "z_lift_move.toml",
        tmp_path_factory.mktemp("zlift"),
        harmonics=4,
        frequency_hz=0.25,
        periods=3,
        maxiter=15,
        grid=80,
    )


def test_zlift_excitation_moves_the_lift_within_its_travel_and_speed(zlift: dict) -> None:
    robot = zlift["truth"]
    assert robot.joint_kinds[0] == "prismatic" and robot.units[0] == "m"
    lo, hi, vmax, _ = joint_bounds(robot, 0.6, 2.0)
    lower, upper, vlim, _ = robot.joint_limits()
    assert (lo[0], hi[0]) == pytest.approx((lower[0] + 1e-3, upper[0] - 1e-3))  # the whole 0.1 m travel
    assert vmax[0] == pytest.approx(vlim[0])  # the URDF's 0.5 m/s
    move = zlift["design"].move
    t = np.arange(0, move.fourier_duration, 1e-3)
    ref = move.sample(t, robot)
    z, dz = ref.theta[:, 0], ref.dtheta[:, 0]
    assert z.min() >= lower[0] and z.max() <= upper[0]
    assert z.max() - z.min() > 0.4 * (upper[0] - lower[0])  # the lift moves, over much of its travel
    assert np.abs(dz).max() <= vlim[0] * (1 + 1e-6)
    assert np.abs(dz).max() > 0.05  # m/s (0.077 m/s: the travel, not the speed, bounds it)
    # the lift's multisine within its force: gravity 145 N of the 300 N allowed
    assert 0 < move.flex_acceleration[0] < 20.0


def test_zlift_base_parameters_and_moving_mass_match_the_plant(zlift: dict) -> None:
    result, want = zlift["result"], zlift["want"]
    names = result.base.names
    got = dict(zip(names, result.base_ls, strict=True))
    # the moving mass on the lift: the URDF's links below the z_lift joint (closed form: a sum)
    urdf = ET.parse(zlift["truth"].spec.urdf_path).getroot()
    below, frontier = set(), ["z_lift"]
    joints = [j for j in urdf.iter("joint") if j.find("parent") is not None]
    while frontier:
        name = frontier.pop()
        child = next(j for j in joints if j.get("name") == name).find("child").get("link")
        below.add(child)
        frontier += [j.get("name") for j in joints if j.find("parent").get("link") == child]
    mass = sum(
        float(link.find("inertial/mass").get("value"))
        for link in urdf.iter("link")
        if link.get("name") in below and link.find("inertial") is not None
    )
    assert mass == pytest.approx(14.8, abs=0.01)
    total = next(k for k in names if k.startswith("z_lift.m "))
    assert "shoulder.m" in total and "wrist.m" in total  # gravity sees the whole moving mass
    assert got[total] == pytest.approx(mass, rel=0.01)
    assert result.base_consistent[names.index(total)] == pytest.approx(mass, rel=0.01)
    # the forcer (rotor) is told apart from the carriage by gravity: 1.5 kg
    assert got["rotor_inertia.z_lift"] == pytest.approx(1.5, rel=0.03)
    significant = np.abs(want) > 1e-6
    rel = np.abs(result.base_ls / np.where(significant, want, 1.0) - 1)[significant]
    assert rel.max() < 0.05, dict(zip(np.array(names)[significant], rel, strict=True))
    assert np.median(rel) < 0.01
    assert zlift["torque_share"].max() < 1e-3  # the zero ones (elbow.my, wrist.my) too
    assert zlift["torque_error"] < 2e-3
    np.testing.assert_allclose(result.full[-6:-3], [5.0, 0.3, 0.3], rtol=0.05)  # Coulomb, N and N m
    np.testing.assert_allclose(result.full[-3:], [20.0, 0.05, 0.05], rtol=0.1)  # viscous


# ----------------------------------------------------------------------------- UR5
@pytest.fixture(scope="module")
def ur5(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A short excitation (3 harmonics, 3 periods of 4 s, no multisine segments)."""
    return _run(
        EXPERIMENTS / "ur5_joint_move.toml",
        tmp_path_factory.mktemp("ur5"),
        harmonics=3,
        frequency_hz=0.25,
        periods=3,
        maxiter=8,
        grid=40,
        flex_acceleration=0.0,
    )


def test_ur5_excitation_respects_the_urdf_limits(ur5: dict) -> None:
    robot, design = ur5["truth"], ur5["design"]
    _, _, vlim, effort = robot.joint_limits()
    assert vlim == pytest.approx([3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
    assert np.all(design.peak_velocity <= np.minimum(vlim, 2.0) * (1 + 1e-6))
    assert np.all(design.peak_torque <= 0.5 * effort * (1 + 1e-6))  # motor torques: the joints' (T = I)
    assert design.move.flex_motors == ()


def test_ur5_base_parameters_match_the_plant(ur5: dict) -> None:
    result, want = ur5["result"], ur5["want"]
    names = np.array(result.base.names)
    assert len(names) == 52  # 36 inertial combinations, 4 rotors, 12 friction terms
    # the gravity terms (first moments and masses) to 0.5 %, the inertial ones of the large links
    big = np.abs(want) > 0.01
    rel = np.abs(result.base_ls[big] / want[big] - 1)
    assert np.median(rel) < 0.01, dict(zip(names[big], rel, strict=True))
    gravity = [k for k, n in enumerate(names) if n.startswith(("elbow_joint.m ", "elbow_joint.mz"))]
    np.testing.assert_allclose(result.base_ls[gravity], want[gravity], rtol=5e-3)
    assert ur5["torque_share"].max() < 2e-3
    assert ur5["torque_error"] < 2e-3
    assert np.all(result.holdout_rms < 0.05 * np.sqrt(np.mean(result.holdout["measured"] ** 2, axis=0)))


def test_ur5_rotors_and_viscous_friction_with_the_held_torque(ur5: dict) -> None:
    """The servo holds each torque from its tick to the next, so it acts half a period later than it
    is logged; aligned, UR5's separable rotors and every viscous coefficient come out within 3 %.
    Unaligned, the fit sees T/2 M θ⃛ ≈ −T/2 M ω² θ̇ and takes it for negative damping (the effect
    shown: viscous terms more than 10 % low, as the issue measured 12–26 %). The drive here is stiff
    (plant.flex.enabled = false): this short excitation has no multisine segments, so no mode and
    no twist correction, and the twist's apparent inertia M²ω²/K is of the rotors' size
    (docs/identification.md)."""
    plant = sc.load(ur5["excitation"], [*IDEAL, "plant.flex.enabled=false"])
    log = simulate(plant).timeseries
    truth = build_robot(plant, controller=False)
    reg = MotorRegressor(truth)
    base = base_parameters(reg)
    fr = plant["plant"]["friction"]
    want = base.of(reg.parameters(truth, fr["coulomb"], fr["viscous"]))
    names = list(base.names)
    viscous = [names.index(f"viscous.{m}") for m in truth.motor_names]
    rotors = [k for k, name in enumerate(names) if name.startswith("rotor_inertia.")]
    assert len(viscous) == 6 and len(rotors) == 4
    aligned = identify(log, plant, "tau_applied").base_ls / want - 1
    assert np.abs(aligned[viscous]).max() < 0.03, aligned[viscous]
    assert np.abs(aligned[rotors]).max() < 0.03, aligned[rotors]
    unaligned = identify(log, plant, "tau_applied", torque_held=False).base_ls / want - 1
    assert unaligned[viscous].min() < -0.1, unaligned[viscous]
