"""Every robot on its own defaults (issue 29, docs/model.md "Defaults of any robot"): every example
robot and a SCARA from outside example-robot-data run their default move from the robot alone,
converged, without divergence or saturation; the derived values follow their stated rules against
closed forms and Pinocchio; unsimulable robots are refused before the run; the paper's arm keeps
the paper's values."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from ddrobot import scenario as sc
from ddrobot.analysis import _loop_frequencies, linear_system, loop_margins_of
from ddrobot.errors import InputError
from ddrobot.examples import EXAMPLES
from ddrobot.robots import build_robot
from ddrobot.simulation import build_plant, build_servo, simulate

ROOT = Path(__file__).resolve().parent.parent
SCARA = ROOT / "urdf" / "scara_4axis.urdf"
ROBOTS = [*EXAMPLES, "scara"]
SHORT = {"trajectory.duration_s": 0.3, "trajectory.settle_s": 0.1}
TABLE_I_SLOPE = 0.3 / 1.34e-3  # rad/s²: the paper's Coulomb friction over its motor 1 rotor (docs/plant.md)


def robot(name: str) -> dict[str, str]:
    return {"robot.urdf": str(SCARA)} if name == "scara" else {"robot.example": name}


def link_mass_matrix(scenario: dict) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio's CRBA of the URDF as built at the neutral configuration (joint drive: q = θ)."""
    model = build_robot(scenario, controller=False, as_built=True)
    pm = model.pin_model
    m = pin.crba(pm, pm.createData(), model.neutral())
    return np.triu(m) + np.triu(m, 1).T, model.neutral()


# ------------------------------------------------------------------------ the runs
@pytest.mark.parametrize("name", ROBOTS)
def test_every_robot_runs_its_default_move_converged(name: str) -> None:
    """The robot and nothing else: no divergence, no clipped torque, and every figure within 5 % of
    a run at 4x the substeps (the reference an RK4 run converges to)."""
    scenario = sc.resolve(None, {**robot(name), **SHORT})
    assert scenario["trajectory"]["kind"] == "joint"  # the default move
    run = simulate(scenario, keep_timeseries=False).metrics
    substeps = run["substeps"]["substeps"]
    fine = simulate(sc.resolve(scenario, {"sim.substeps": 4 * substeps}), keep_timeseries=False).metrics
    for m in (run, fine):
        assert not m["diverged"], name
        assert max(m["saturated_fraction"]) == 0.0, name
    assert substeps <= 8, name  # friction scaled to the rotor: the paper's slope, not 100x it
    for key in ("tracking_error_rms", "tracking_error_peak", "peak_torque", "rms_torque"):
        np.testing.assert_allclose(run[key], fine[key], rtol=0.05, err_msg=f"{name} {key}")
    assert run["tool_error_rms_m"] == pytest.approx(fine["tool_error_rms_m"], rel=0.05)
    assert run["tool_error_rms_m"] > 0  # the tool moved off its path a little: the figures are not zeros


def test_the_papers_friction_on_a_light_rotor_needs_many_more_substeps() -> None:
    """The effect of the friction rule: UR5's wrist rotor (6e-5 kg m²) under the paper's 0.3 N m
    has a Coulomb slope 0.3 / (0.05 × 6.3e-5) ≈ 9.5e4 /s, which RK4 at |hλ| ≤ 0.9 needs ≈ 53
    substeps for (its spring and damper add a few per cent); the derived friction keeps the
    paper's 4478 /s."""
    derived = sc.resolve(None, {**robot("ur5"), **SHORT})
    paper = sc.resolve(derived, {"plant.friction.coulomb": [0.3] * 6})
    j = np.asarray(derived["robot"]["rotor_inertia"])
    slope = 0.3 / (0.05 * j.min())
    expected = int(np.ceil(slope * 5e-4 / 0.9))
    runs = [simulate(s, keep_timeseries=False).metrics["substeps"]["substeps"] for s in (derived, paper)]
    assert runs[1] == pytest.approx(expected, rel=0.05) and runs[1] > 10 * runs[0], (
        runs
    )  # the spring adds a little


# ------------------------------------------------------------------------ the rules
def test_friction_and_ripple_are_the_papers_per_unit_rotor_inertia() -> None:
    s = sc.resolve(None, robot("panda"))
    j = np.asarray(s["robot"]["rotor_inertia"])
    m_link, _ = link_mass_matrix(s)
    np.testing.assert_allclose(j, np.diag(m_link) / 270, rtol=1e-9)  # Table I: 0.36 / 1.34e-3 ≈ 270
    fr = s["plant"]["friction"]
    np.testing.assert_allclose(fr["coulomb"], TABLE_I_SLOPE * j, rtol=1e-12)
    np.testing.assert_allclose(fr["viscous"], np.asarray(fr["coulomb"]) * 0.05 / 0.3, rtol=1e-12)
    np.testing.assert_allclose(s["plant"]["ripple"]["amplitude"], np.asarray(fr["coulomb"]) / 6, rtol=1e-12)
    # a value the user gives is kept; the rule follows a rotor the user gives
    mine = sc.resolve(None, {**robot("panda"), "plant.friction.coulomb": 0.1, "robot.rotor_inertia": 0.05})
    assert mine["plant"]["friction"]["coulomb"] == [0.1] * 7
    np.testing.assert_allclose(mine["plant"]["friction"]["viscous"], [TABLE_I_SLOPE * 0.05 / 6] * 7)


def test_the_notch_of_a_decoupled_axis_is_its_two_inertia_resonance() -> None:
    """The SCARA's Z axis is decoupled from the others (its axis is orthogonal to their motion):
    a two-inertia drive whose motor-side resonance is √(K (1/J + 1/m)) with m the 0.8 kg quill and
    the 0.5 kg tool of the URDF. Its notch sits there, 150/330 of it wide; every other motor's
    notch is one of the plant's free modes."""
    s = sc.resolve(None, robot("scara"))
    plant = build_plant(s)
    k, j, m = plant.flex.stiffness[2], s["robot"]["rotor_inertia"][2], 0.8 + 0.5
    expected = np.sqrt(k * (1 / j + 1 / m)) / (2 * np.pi)
    centres = s["controller"]["notch"]["centers_hz"]
    assert centres[2] == pytest.approx(expected, abs=0.05)
    assert s["controller"]["notch"]["widths_hz"][2] == pytest.approx(150 / 330 * centres[2], abs=0.1)
    free = plant.natural_frequencies(plant.model.neutral())["free"]
    assert all(min(abs(c - f) for f in free) < 0.06 for c in centres), (centres, free)
    # the servo's notch filter is centred per motor
    servo = build_servo(s, build_robot(s, controller=True))
    np.testing.assert_allclose(servo.estimator.notch.center, 2 * np.pi * np.asarray(centres))


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_the_bandwidths_follow_the_lowest_locked_rotor_mode(scale: float) -> None:
    """f1 = the lowest eigenvalue of M_link⁻¹ K (scipy on Pinocchio's CRBA): 22 Hz with the derived
    springs, √2 × 22 Hz with springs twice as stiff; the paper's 8, 5, 40, 20 Hz scale by f1 / 22 Hz."""
    base = sc.resolve(None, robot("ur5"))
    k = build_plant(base).flex.stiffness * scale
    s = sc.resolve(None, {**robot("ur5"), "plant.flex.stiffness": k.tolist()})
    m_link, _ = link_mass_matrix(s)
    f1 = np.sqrt(scipy.linalg.eigh(np.diag(k), m_link, eigvals_only=True)[0]) / (2 * np.pi)
    assert f1 == pytest.approx(22.0 * np.sqrt(scale), rel=1e-6)
    c = s["controller"]
    for value, paper in ((c["pd"]["bandwidth_hz"], 8), (c["dob"]["bandwidth_hz"], 5),
                         (c["observer"]["bandwidth_hz"], 40), (c["filter"]["cutoff_hz"], 20)):  # fmt: skip
        assert value == pytest.approx(paper * f1 / 22.0, rel=5e-3)  # 3 significant figures


@pytest.mark.parametrize("name", ROBOTS)
def test_model_correction_has_a_30_degree_phase_margin_on_every_robot(name: str) -> None:
    """The default loop, linearized at the neutral configuration, broken at each motor's torque:
    stable, phase margin ≥ 30° and gain margin ≥ 10 dB on every motor."""
    s = sc.resolve(None, robot(name))
    loop = linear_system(s)
    assert np.abs(np.linalg.eigvals(loop.closed)).max() < 1.0
    _, margins = loop_margins_of(loop, _loop_frequencies(s, 300), 41)
    assert min(margins["phase_deg"]) >= 30.0, margins["phase_deg"]
    assert min(margins["gain_db"]) >= 10.0, margins["gain_db"]


# ------------------------------------------------------------------------ refusals
def _massless_link_urdf(tmp_path: Path) -> Path:
    text = SCARA.read_text()
    start = text.index('<link name="tool">')
    end = text.index("</link>", start) + len("</link>")
    path = tmp_path / "massless.urdf"
    path.write_text(text[:start] + '<link name="tool"/>' + text[end:])
    return path


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({**robot("ur5"), "controller.rate_hz": 800.0}, "plant.flex: a flexible mode at 541.5 Hz"),
        ({**robot("ur5"), "plant.torque_limit": [150, 30, 150, 28, 28, 28]},
         "plant.torque_limit: [150.0, 30.0, 150.0, 28.0, 28.0, 28.0] is not allowed; motor 2 "
         "(shoulder_lift_joint) "
         "must hold a gravity load of"),
        ({**robot("scara"), "plant.torque_limit": [60, 30, 10, 5]},
         "motor 3 (z) must hold a gravity load of 12.75 N"),
        ("massless", "robot.rotor_inertia: motor 4 (roll) would get a zero rotor inertia"),
    ],
)  # fmt: skip
def test_unsimulable_robots_are_refused_saying_why(overrides: object, message: str, tmp_path: Path) -> None:
    if overrides == "massless":
        overrides = {"robot.urdf": str(_massless_link_urdf(tmp_path))}
    with pytest.raises(InputError) as err:
        sc.resolve(None, overrides)
    assert message in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_the_cli_refuses_a_mode_above_nyquist_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ddrobot.cli", "simulate", "--set", "robot.example=ur3",
         "--set", "controller.rate_hz=1000", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "Nyquist frequency 500 Hz" in lines[0] and "plant.flex" in lines[0]
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------------ the paper's arm, info
def test_the_paper_arm_keeps_the_papers_values() -> None:
    paper = sc.load()
    assert paper["plant"]["friction"] == {"coulomb": [0.3, 0.3], "viscous": [0.05, 0.05], "smoothing": 0.05}
    assert paper["controller"]["notch"] == {"center_hz": 330.0, "width_hz": 150.0, "centers_hz": [],
                                            "widths_hz": []}  # fmt: skip
    assert (paper["controller"]["pd"]["bandwidth_hz"], paper["controller"]["observer"]["bandwidth_hz"]) == (
        8.0,
        40.0,
    )
    servo = build_servo(paper, build_robot(paper, controller=True))
    assert float(np.atleast_1d(servo.estimator.notch.center)[0]) == pytest.approx(2 * np.pi * 330.0)
    # a user's single notch on another robot is every motor's
    one = sc.resolve(None, {**robot("ur5"), "controller.notch.center_hz": 500.0})
    assert one["controller"]["notch"]["centers_hz"] == [] and one["controller"]["notch"]["widths_hz"] == []


def test_info_prints_the_defaults_and_why() -> None:
    proc = subprocess.run([sys.executable, "-m", "ddrobot.cli", "info", "--example", "ur5", "--json"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    rows = {row["key"]: row for row in json.loads(proc.stdout)["defaults"]}
    assert (
        rows["controller.notch.centers_hz"]["value"]
        == sc.resolve(None, robot("ur5"))["controller"]["notch"]["centers_hz"]
    )
    assert "motor-side resonance" in rows["controller.notch.centers_hz"]["rule"]
    assert "223.9 rad/s²" in rows["plant.friction.coulomb"]["rule"]
    assert rows["trajectory"]["value"]["kind"] == "joint"
