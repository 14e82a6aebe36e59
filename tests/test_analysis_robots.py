"""``ddrobot analyze`` on robots other than the paper's two-motor arm: N motors, prismatic axes,
gravity. The gravity linearization against independent references (a pendulum's closed form,
Pinocchio's analytic derivatives, the flexible drive's block form), the CLI on the UR5 (6 motors)
and the θ-R-Z handler (3 motors, a prismatic lift) against short simulations of the same loop."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ddrobot import analysis as an
from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.simulation import build_plant, build_robot, simulate

ROOT = Path(__file__).resolve().parents[1]
UR5 = str(ROOT / "experiments" / "ur5_joint_move.toml")
ZLIFT = str(ROOT / "experiments" / "z_lift_move.toml")
UR5_THETA = (0.0, -1.2, 1.5, -1.9, -1.57, 0.0)
RIGID = {"plant.flex.enabled": False, "plant.friction.viscous": 0.0, "plant.friction.coulomb": 0.0}
QUIET = {"plant.friction.coulomb": 0.0, "plant.ripple.amplitude": 0.0, "sensor.counts_per_rev": 0,
         "sensor.noise_counts": 0.0}  # fmt: skip


def _pendulum(theta: list[float], **overrides) -> dict:
    """The double pendulum of example-robot-data held at ``theta`` (joint2 locked: a pendulum)."""
    return sc.resolve(None, {"robot.example": "double_pendulum", "trajectory.kind": "joint",
                             "trajectory.start": theta, "trajectory.end": theta, **overrides})  # fmt: skip


def _at(theta) -> dict:
    return {"radius": None, "direction": None, "theta": np.asarray(theta, dtype=float)}


# ---------------------------------------------------------------- the plant under gravity
@pytest.mark.parametrize("theta", [0.3, np.pi - 0.2])
def test_gravity_stiffness_of_a_pendulum_is_its_closed_form(theta: float) -> None:
    """joint2 locked: one revolute axis along x, gravity along −z. The holding torque is
    g(θ) = g₀ (Σ m y cos θ − Σ m z sin θ) from the URDF's masses and centres (link1's frame), so
    the gravity stiffness is k = −g₀ (Σ m y sin θ + Σ m z cos θ) (m g l cos θ), and the rigid,
    frictionless plant linearized at rest is θ̈ = −(k / M) δθ."""
    scenario = _pendulum([theta], **{"robot.locked_joints": ["joint2"]}, **RIGID)
    lin = an._linearized(scenario, _at([theta]))
    model = lin["plant"].model
    root = ET.parse(model.spec.urdf_path).getroot()
    place = {j.find("child").get("link"): np.array(j.find("origin").get("xyz").split(), float)
             for j in root.iter("joint")}  # fmt: skip
    first = np.zeros(3)  # link1's frame: link2 sits at joint2's origin (locked at 0)
    m_y = m_z = 0.0
    for name, offset in (("link1", first), ("link2", place["link2"])):
        inertial = next(link for link in root.iter("link") if link.get("name") == name).find("inertial")
        mass = float(inertial.find("mass").get("value"))
        centre = offset + np.array(inertial.find("origin").get("xyz").split(), float)
        m_y, m_z = m_y + mass * centre[1], m_z + mass * centre[2]
    g0 = float(np.linalg.norm(model.pin_model.gravity.linear))
    held = g0 * (m_y * np.cos(theta) - m_z * np.sin(theta))
    assert model.gravity(np.array([theta]))[0] == pytest.approx(held, rel=1e-9)
    k = -g0 * (m_y * np.sin(theta) + m_z * np.cos(theta))
    inertia = model.mass_matrix(np.array([theta]))[0, 0]
    a = lin["a"]
    np.testing.assert_allclose(a, [[0.0, 1.0], [-k / inertia, 0.0]], rtol=1e-6, atol=1e-9)
    assert lin["tau0"][0] == pytest.approx(model.gravity(np.array([theta]))[0], rel=1e-12)
    roots = np.sort_complex(np.linalg.eigvals(a))
    np.testing.assert_allclose(roots, np.sort_complex(np.array([1, -1]) * np.sqrt(complex(-k / inertia))),
                               rtol=1e-6)  # fmt: skip


def test_rigid_linearization_at_a_loaded_rest_is_pinocchios_derivative() -> None:
    """Two coupled links: θ̈ = M⁻¹(τ − g) linearized where τ₀ = g(θ₀) holds the arm is
    −M⁻¹ ∂g/∂θ (Pinocchio's analytic gravity derivative), with no term of ∂M⁻¹/∂θ times the
    unbalanced g that a linearization at zero torque (Plant.linearize) carries."""
    theta = np.array([0.3, 0.2])
    lin = an._linearized(_pendulum(theta.tolist(), **RIGID), _at(theta))
    model = lin["plant"].model
    dg = pin.computeGeneralizedGravityDerivatives(model.pin_model, model.pin_model.createData(), theta)
    want = -np.linalg.solve(model.mass_matrix(theta), dg)
    np.testing.assert_allclose(lin["a"][2:, :2], want, rtol=1e-6, atol=1e-6 * np.abs(want).max())
    np.testing.assert_allclose(lin["a"][:2], np.hstack([np.zeros((2, 2)), np.eye(2)]), atol=1e-9)
    np.testing.assert_allclose(lin["a"][2:, 2:], 0.0, atol=1e-9)  # no friction, at rest
    residual = lin["linear"].rhs(0.0, lin["y0"], lin["tau0"])
    assert np.abs(residual).max() < 1e-9  # an equilibrium


def test_flexible_linearization_of_the_ur5_is_the_block_form() -> None:
    """The UR5's flexible drive at rest under gravity: the springs twisted by g (K twist = g), the
    motors holding τ₀ = g, and A the block form of J θ̈r = τ − K(θr − θl) − c(θ̇r − θ̇l) − D θ̇r,
    M θ̈l = K(θr − θl) + c(θ̇r − θ̇l) − G δθl with G = ∂g/∂θ from Pinocchio."""
    theta = np.array(UR5_THETA)
    lin = an._linearized(sc.load(UR5), _at(theta))
    plant = lin["plant"]
    n = plant.n
    k, c = np.diag(plant.flex.stiffness), np.diag(plant.flex.damping)
    link = plant.link_model
    g = link.gravity(theta)
    np.testing.assert_allclose(lin["tau0"], g, rtol=1e-12)
    np.testing.assert_allclose(lin["y0"][:n] - theta, g / plant.flex.stiffness, rtol=1e-12, atol=1e-15)
    assert np.abs(lin["linear"].rhs(0.0, lin["y0"], lin["tau0"])).max() < 1e-8
    dg = pin.computeGeneralizedGravityDerivatives(link.pin_model, link.pin_model.createData(), theta)
    j_inv, m_inv = np.diag(1 / plant.rotor_inertia), np.linalg.inv(link.mass_matrix(theta))
    friction = np.diag(plant.params.friction.viscous)
    zero, eye = np.zeros((n, n)), np.eye(n)
    want = np.block([
        [zero, zero, eye, zero],
        [zero, zero, zero, eye],
        [-j_inv @ k, j_inv @ k, -j_inv @ (c + friction), j_inv @ c],
        [m_inv @ k, -m_inv @ (k + dg), m_inv @ c, -m_inv @ c],
    ])  # fmt: skip
    np.testing.assert_allclose(lin["a"], want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    # the linearized plant's modes: those of the block form (the free rigid-body ones near 0)
    got, modes = np.linalg.eigvals(lin["a"]), np.linalg.eigvals(want)
    nearest = np.abs(got[:, None] - modes[None, :]).min(axis=0)
    assert np.all(nearest <= 1e-5 * np.abs(modes) + 1e-6 * np.abs(modes).max()), nearest


# ---------------------------------------------------------------- the computed torque's gravity
def test_controller_stiffness_is_the_rnea_derivative_of_its_model() -> None:
    """τ = M̂(θ) v + ĝ(θ) at rest, v₀ = M̂⁻¹(τ₀ − ĝ): ∂τ/∂θ = ∂RNEA(θ, 0, v₀)/∂θ of the controller's
    (15 % light) model, Pinocchio's analytic derivative."""
    theta = np.array([0.3, 0.2])
    scenario = _pendulum(theta.tolist())
    lin = an._linearized(scenario, _at(theta))
    ctrl = build_robot(scenario, controller=True)
    at = lin["theta_encoder"]
    v0 = np.linalg.solve(ctrl.mass_matrix(at), lin["tau0"] - ctrl.gravity(at))
    assert np.abs(v0).max() > 1.0  # the model error leaves work to v
    data = ctrl.pin_model.createData()
    want = pin.computeRNEADerivatives(ctrl.pin_model, data, at, np.zeros(2), v0)[0]
    np.testing.assert_allclose(lin["controller_stiffness"], want, rtol=1e-6, atol=1e-8)


def test_an_exact_model_cancels_gravity_in_the_closed_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Exact model, rigid plant, no friction: computed torque makes each axis a unit-inertia
    double integrator whatever M(θ) and g(θ), so the closed-loop poles at two configurations with
    different gravity stiffness agree (up to the sampling of the compensation); without the
    computed torque's gravity stiffness they would not."""
    scenario = _pendulum([0.3, 0.2], **RIGID, **{"controller.model.mass_scale": 1.0})
    here, there = np.array([0.3, 0.2]), np.array([np.pi - 0.3, 0.4])  # near the top, hanging
    stiffness = [an._linearized(scenario, _at(t))["controller_stiffness"] for t in (here, there)]
    assert np.abs(stiffness[0] - stiffness[1]).max() > 1.0  # N m/rad: the gravity stiffness changes sign

    def spread() -> float:
        poles = [an.closed_loop_poles(scenario, theta=t) for t in (here, there)]
        return float(np.abs(poles[0][:, None] - poles[1][None, :]).min(axis=0).max())  # nearest pairs

    compensated = spread()
    monkeypatch.setattr(an, "_controller_stiffness", lambda dynamics, theta, tau0: np.zeros((2, 2)))
    assert compensated < 0.1 * spread()


# ---------------------------------------------------------------- the CLI on N motors
def _hold(path: str, hold: dict, feedback: str, settle: float = 2.5) -> tuple[np.ndarray, np.ndarray]:
    """A short ``simulate`` of the scenario held at rest (friction, ripple and encoder quantization
    off, as the linear loop has them), started from relaxed springs: the peak-to-peak motor error
    in 0.2 s windows, and the growth rates (1/s) between them."""
    overrides = {**QUIET, **hold, "controller.feedback": feedback, "trajectory.duration_s": 0.05,
                 "trajectory.settle_s": settle}  # fmt: skip
    frame = simulate(sc.load(path, [f"{k}={v}" for k, v in overrides.items()])).timeseries
    rotor = [c for c in frame.columns if c.startswith("theta_rotor.")]
    error = frame[[c.replace("theta_rotor", "theta_ref") for c in rotor]].to_numpy() - frame[rotor].to_numpy()
    t = frame["t"].to_numpy()
    spans = []
    for lo in np.arange(0.2, settle - 0.19, 0.2):
        window = error[(t > lo) & (t < lo + 0.2)]
        spans.append(float(np.max(window.max(axis=0) - window.min(axis=0))))
    spans = np.array(spans)
    return spans, np.log(spans[1:] / spans[:-1]) / 0.2


def _assert_the_simulation_agrees(summary: dict, path: str, hold: dict) -> None:
    """Stable variants settle at the rate of the spectral radius; an unstable one grows at it
    (until the torque limits hold it in a sustained oscillation)."""
    dt = summary["firmware"]["dt_s"]
    for feedback in ("model-correction", "conventional"):
        loop = summary["loop"][feedback]
        rate = np.log(loop["spectral_radius"]) / dt  # 1/s: the envelope of the slowest mode
        spans, rates = _hold(path, hold, feedback)
        if loop["stable"]:
            assert spans[-1] < 1e-4 * spans[0], (feedback, spans)
            assert np.median(rates[:4]) == pytest.approx(rate, rel=0.1), (feedback, rates, rate)
        else:
            assert rate > 0 and spans[-1] > 0.3 * spans.max(), (feedback, spans)  # it never settles
            assert rates.max() == pytest.approx(rate, rel=0.2), (feedback, rates, rate)


def _assert_per_motor(summary: dict, n: int) -> None:
    for key in ("model_ratio",):
        assert len(summary[key]) == n
    assert len(summary["firmware"]["kp"]) == n and len(summary["firmware"]["kd"]) == n
    for name in ("names", "kinds", "units", "efforts"):
        assert len(summary["motors"][name]) == n
    for fb, margins in summary["margins"].items():
        for key, values in margins.items():
            assert len(values) == n, (fb, key)
        for key, values in summary["sensitivity"][fb].items():
            assert len(values) == n, (fb, key)
        for key, values in summary["compliance"][fb].items():
            assert len(values) == n, (fb, key)
        assert len(summary["reference_step"][fb]["motor"]) == n
        tracking = summary["tracking"][fb]
        if not tracking["unstable"]:
            assert all(len(row) == n for row in tracking["link_rad_per_rad"])
    for estimate in summary["estimators_with_model_error"].values():
        assert len(estimate["5_hz"]["gain_db"]) == n
    assert len(summary["gravity"]["holding_torque"]) == n


def test_analyze_the_ur5_at_a_given_configuration(cli, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")  # many small solves: threads only contend
    theta = ",".join(f"{v:g}" for v in UR5_THETA)
    out = cli("analyze", UR5, "--theta", theta, "--out", str(tmp_path), "--quick", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary == json.loads((tmp_path / "analysis.json").read_text())
    _assert_per_motor(summary, 6)
    assert summary["operating_point"] == {"source": "theta", "theta": list(UR5_THETA)}
    assert summary["radius_m"] is None and "(given)" in summary["configuration"]
    assert summary["motors"]["point"] == "tool" and summary["motors"]["units"] == ["rad"] * 6
    # gravity: the shoulder and the elbow hold the arm
    held = np.abs(summary["gravity"]["holding_torque"])
    assert held[1] > 10 and held[2] > 5
    for fb in summary["loop"]:
        assert summary["reference_step"][fb]["radial"] is None  # no radial kinematics
        assert (
            "tool_peak_m_per_nm" in summary["compliance"][fb]
            and "wafer_peak_m_per_nm" not in summary["compliance"][fb]
        )
        assert "peak_tool_m_per_nm" in summary["load_step"][fb]
    assert any("no radial kinematics" in note for note in summary["notes"])
    assert summary["guidance"] is None  # --quick
    loop = summary["loop"]
    assert loop["model-correction"]["stable"] and not loop["conventional"]["stable"]
    mc = summary["margins"]["model-correction"]
    assert all(25 < p < 60 for p in mc["phase_deg"]) and all(g > 10 for g in mc["gain_db"])
    assert summary["load_step"]["model-correction"]["peak_tool_m_per_nm"] > 0
    for name in ("estimators.png", "poles.png", "loop.png", "sensitivity.png", "compliance.png", "steps.png",
                 "tracking.png"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 10_000, name
    hold = {"trajectory.start": f"[{theta}]", "trajectory.end": f"[{theta}]"}
    _assert_the_simulation_agrees(summary, UR5, hold)


def test_analyze_the_theta_r_z_handler(cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")  # many small solves: threads only contend
    out = cli("analyze", ZLIFT, "--out", str(tmp_path), "--quick", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    _assert_per_motor(summary, 3)
    assert summary["configuration"] == "at rest at r = 0.45 m, direction 0 rad, z_lift at 0.05 m"
    assert summary["motors"]["units"] == ["m", "rad", "rad"] and summary["motors"]["efforts"][0] == "N"
    assert summary["motors"]["point"] == "wafer" and summary["motors"]["shown"] == 2  # the shoulder
    lift = build_robot(sc.load(ZLIFT), controller=False)
    assert summary["gravity"]["holding_torque"][0] == pytest.approx(lift.gravity(lift.neutral())[0], rel=1e-9)
    for fb in summary["loop"]:
        assert "wafer_peak_m_per_nm" in summary["compliance"][fb]
        assert summary["load_step"][fb]["motor"] == 2
        # the lift does not move the wafer's x, y: no wafer compliance of a lift force
        peaks = summary["compliance"][fb]["wafer_peak_m_per_nm"]
        assert peaks[0] < 1e-9 * max(peaks[1:])
    step = summary["reference_step"]["model-correction"]
    assert not step["unstable"] and 0 < step["radial"]["settling_time_ms"] < 500
    loop = summary["loop"]
    assert loop["model-correction"]["stable"] and not loop["conventional"]["stable"]
    hold = {"trajectory.r_start": 0.45, "trajectory.r_end": 0.45, "trajectory.z_start": 0.05,
            "trajectory.z_end": 0.05}  # fmt: skip
    _assert_the_simulation_agrees(summary, ZLIFT, hold)


def test_the_configuration_options_name_what_is_wrong(cli, tmp_path: Path) -> None:
    bad = cli("analyze", UR5, "--theta", "0,1,2", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "--theta" in bad.stderr and "6 motors" in bad.stderr and "shoulder_pan_joint" in bad.stderr
    assert not (tmp_path / "x").exists()
    bad = cli("analyze", UR5, "--radius", "0.4", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--radius" in bad.stderr, bad.stderr
    bad = cli("analyze", "--theta", "1.0,-1.0,0.3", "--out", str(tmp_path / "x"))  # the paper's arm: 2 motors
    assert bad.returncode == 2 and "2 motors" in bad.stderr and "shoulder, elbow" in bad.stderr, bad.stderr


def test_operating_points() -> None:
    ur5 = build_robot(sc.load(UR5), controller=False)
    neutral = an.operating_point(ur5)
    assert neutral.source == "neutral" and np.array_equal(neutral.theta, ur5.neutral())
    assert "neutral configuration" in neutral.description
    with pytest.raises(InputError, match="radius"):
        an.operating_point(ur5, radius=0.4)
    paper = build_robot(sc.load(), controller=False)
    at = an.operating_point(paper)
    assert at.description == "at rest at r = 0.45 m, direction 0 rad" and at.radius == 0.45
    given = an.operating_point(paper, theta=at.theta)  # θ on the radial arm: its radius and direction
    assert given.radius == pytest.approx(0.45, rel=1e-12) and given.direction == pytest.approx(0.0, abs=1e-12)


def test_the_horizontal_arm_is_linearized_as_before() -> None:
    """No gravity: the rest has relaxed springs and no torque, A is the central differences of the
    plant's right-hand side there (as the analysis computed it before the generated Jacobians), and
    the computed torque adds nothing (the paper's analysis is unchanged)."""
    scenario = sc.load()
    lin = an._linearized(scenario, _at(build_plant(scenario).model.inverse_kinematics(0.45, 0.0)))
    assert not np.any(lin["tau0"]) and not np.any(lin["controller_stiffness"])
    linear, h = lin["linear"], 1e-6
    assert np.array_equal(lin["y0"], linear.initial_state(lin["theta0"]))
    y0, zero = lin["y0"], np.zeros(lin["n"])
    differences = np.column_stack([(linear.rhs(0.0, y0 + e, zero) - linear.rhs(0.0, y0 - e, zero)) / (2 * h)
                                   for e in h * np.eye(len(y0))])  # fmt: skip
    np.testing.assert_allclose(lin["a"], differences, rtol=0, atol=1e-8 * np.abs(differences).max())
