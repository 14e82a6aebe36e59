"""URDF loading, inertia validation, payload URDF round-trip and the `info` command."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ddrobot import BUNDLED_URDF, InputError, Payload, RobotModel, write_payload_urdf

THETA = np.array([0.7, -0.9])


def _edited_urdf(tmp_path: Path, old: str, new: str) -> Path:
    text = BUNDLED_URDF.read_text()
    assert old in text
    p = tmp_path / "edited.urdf"
    p.write_text(text.replace(old, new, 1))
    return p


def test_bundled_urdf_structure() -> None:
    model = pin.buildModelFromUrdf(str(BUNDLED_URDF), mimic=True)
    assert (model.nq, model.nv) == (2, 2)
    for name in ("base_link", "upper_arm", "forearm", "end_effector", "wafer"):
        assert model.existFrame(name)
    wafer = model.frames[model.getFrameId("wafer")]
    assert np.allclose(wafer.placement.translation[:2], [0.36, 0.0])
    # the paper's stroke needs the elbow across -pi; the limits admit it, angles never wrapped
    assert model.lowerPositionLimit[1] < -3.79 and model.upperPositionLimit[1] < 0
    assert np.all(model.armature == 0), "rotor inertia must not be Pinocchio armature"


def test_payload_urdf_round_trips_through_yourdfpy(tmp_path: Path) -> None:
    payload = Payload(mass=0.5, inertia=1.2e-3, offset=0.03)
    written = write_payload_urdf(payload, tmp_path / "payload.urdf")
    text = written.read_text()
    assert "<mimic" in text and "np.float" not in text
    reloaded = RobotModel.from_urdf(written)
    in_memory = RobotModel.from_urdf(payload=payload)
    assert reloaded.nq == 2
    for theta in (THETA, np.array([2.1, -1.2]), np.array([0.3, 0.1])):
        np.testing.assert_allclose(reloaded.mass_matrix(theta), in_memory.mass_matrix(theta), atol=1e-14)
    assert reloaded.total_mass() == pytest.approx(in_memory.total_mass(), abs=1e-12)
    # the payload changes the dynamics by what a point mass at the tip adds (at least its mass m r²)
    base = RobotModel.from_urdf(payload=Payload(0.0, 0.0))
    r = 0.36 + 0.03 + 2 * 0.25 * np.cos(0.8)
    d_m = in_memory.mass_matrix(THETA).sum() - base.mass_matrix(THETA).sum()
    assert d_m == pytest.approx(0.5 * r**2 + 1.2e-3, rel=1e-9)


def test_mass_scale_scales_links_not_payload_or_rotors() -> None:
    full = RobotModel.from_urdf(payload=Payload(0.0, 0.0))
    scaled = RobotModel.from_urdf(payload=Payload(0.0, 0.0), mass_scale=0.85)
    rotors = np.diag(full.rotor_inertia)
    np.testing.assert_allclose(
        scaled.mass_matrix(THETA) - rotors, 0.85 * (full.mass_matrix(THETA) - rotors), rtol=1e-12
    )


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('<mass value="1.69"/>', '<mass value="-1.69"/>', "mass -1.69"),
        ('ixx="0.00045"', 'ixx="-0.00045"', "positive definite"),
        ('ixx="0.00045"', 'ixx="0.01"', "triangle inequality"),
        ('name="elbow" type="revolute"', 'name="elbow" type="floating"', "'floating'; supported: revolute"),
        ("</robot>", "<link", "malformed XML"),
    ],
)
def test_bad_urdf_is_rejected(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        RobotModel.from_urdf(_edited_urdf(tmp_path, old, new))


def test_info_json_gives_mass_matrix_and_coefficients(cli) -> None:
    """Against the closed form of tests/test_model_reference.py (Table I by hand, the Table I wafer):
    M(θ), the ten eqs. (8)-(9) terms D_ijj = Γ_ijj, D_i12 = 2Γ_i12, the wafer position, the mass."""
    from test_model_reference import WAFER, ref_coefficients, ref_mass_matrix, ref_wafer_position

    out = cli("info", "--json", "--theta", "0.7,-0.9")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["theta"] == [0.7, -0.9] and info["nq"] == 2
    np.testing.assert_allclose(info["mass_matrix"], ref_mass_matrix(THETA, WAFER), rtol=1e-12, atol=1e-15)
    expected = ref_coefficients(THETA, WAFER)
    assert set(info["coefficients"]) == set(expected)
    for key, value in expected.items():
        assert info["coefficients"][key] == pytest.approx(value, rel=1e-10, abs=1e-14), key
    assert min(abs(v) for v in expected.values()) > 1e-3  # no term is trivially zero at this θ
    np.testing.assert_allclose(info["wafer_position"], ref_wafer_position(THETA), rtol=0, atol=1e-14)
    x, y = ref_wafer_position(THETA)  # L1 = L2: the wafer lies along φ3 = (θ1 + θ2) / 2
    assert info["radial_position"] == pytest.approx(np.hypot(x, y), rel=1e-12)
    assert info["direction"] == pytest.approx(np.arctan2(y, x), abs=1e-12)
    assert info["direction"] == pytest.approx(THETA.sum() / 2, abs=1e-12)
    assert info["total_mass"] == pytest.approx(2.32 + 1.69 + 2.73 + 0.058, rel=1e-12)  # Table I + wafer
    assert info["urdf"] == str(BUNDLED_URDF)
    assert info["payload"] == {"mass": 0.058, "inertia": 0.00029}
    assert info["rotor_inertia"] == [1.34e-3, 1.74e-3]


def test_info_defaults_to_mid_stroke(cli) -> None:
    info = json.loads(cli("info", "--json").stdout)
    np.testing.assert_allclose(info["theta"], [1.390, -1.390], atol=1e-3)
    assert info["radial_position"] == pytest.approx(0.45)


def test_info_payload_flags(cli) -> None:
    info = json.loads(cli("info", "--json", "--payload-mass", "0.5", "--payload-inertia", "2e-3").stdout)
    assert info["payload"] == {"mass": 0.5, "inertia": 2e-3}
    empty = json.loads(cli("info", "--json", "--payload-mass", "0").stdout)
    assert empty["total_mass"] == pytest.approx(info["total_mass"] - 0.5)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("--urdf", "/no/such.urdf"), "does not exist"),
        (("--theta", "1.0"), "--theta"),
        (("--theta", "a,b"), "--theta"),
        (("--payload-mass", "-2"), "mass -2"),
        (("--payload-mass", "1", "--payload-inertia=-1e-3"), "positive definite"),
    ],
)
def test_info_bad_input_is_one_line_exit_2(cli, args: tuple[str, ...], field: str) -> None:
    out = cli("info", *args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in out.stderr


def test_cli_bad_urdf_file_exit_2(cli, tmp_path: Path) -> None:
    out = cli("info", "--urdf", str(_edited_urdf(tmp_path, '<mass value="2.73"/>', '<mass value="-1"/>')))
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


def test_radial_target_outside_workspace() -> None:
    with pytest.raises(InputError, match="outside the workspace"):
        RobotModel.from_urdf().inverse_kinematics(0.95, 0.0)


def test_cli_radial_target_outside_workspace_exit_2(cli, tmp_path: Path) -> None:
    out = cli("simulate", "--set", "trajectory.r_end=0.9", "--out", str(tmp_path / "bad"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "r = 0.9 m" in lines[0] and "outside the workspace" in lines[0]
    assert not (tmp_path / "bad" / "metrics.json").exists()


def test_info_writes_payload_urdf(cli, tmp_path: Path) -> None:
    urdf = tmp_path / "heavy.urdf"
    args = ("--payload-mass", "0.5", "--payload-inertia", "2.5e-3", "--payload-offset", "0.02")
    in_memory = json.loads(cli("info", "--json", *args, "--write-urdf", str(urdf)).stdout)
    reloaded = json.loads(cli("info", "--json", "--urdf", str(urdf)).stdout)
    np.testing.assert_allclose(reloaded["mass_matrix"], in_memory["mass_matrix"], rtol=1e-12)
    assert reloaded["payload"] == {"mass": 0.5, "inertia": 2.5e-3}
    assert cli("info", "--write-urdf", str(tmp_path / "x.urdf")).returncode == 2


def test_a_relative_urdf_is_relative_to_where_it_was_given(tmp_path, monkeypatch):
    """--set robot.urdf=heavy.urdf is relative to the working directory; a relative robot.urdf inside
    a scenario file stays relative to that file (the README's tour: write a URDF, then simulate it)."""
    from ddrobot import scenario as sc
    from ddrobot.urdf_io import BUNDLED_URDF

    here, there = tmp_path / "here", tmp_path / "scenarios"
    here.mkdir()
    there.mkdir()
    for folder in (here, there):
        (folder / "arm.urdf").write_text(BUNDLED_URDF.read_text())
    (there / "s.toml").write_text('[robot]\nurdf = "arm.urdf"\n')
    monkeypatch.chdir(here)
    assert sc.load(there / "s.toml")["robot"]["urdf"] == str((there / "arm.urdf").resolve())
    overridden = sc.load(there / "s.toml", ["robot.urdf=arm.urdf"])["robot"]["urdf"]
    assert overridden == str((here / "arm.urdf").resolve())
    assert sc.load(None, ["robot.urdf=arm.urdf"])["robot"]["urdf"] == str((here / "arm.urdf").resolve())
