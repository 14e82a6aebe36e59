"""ddrobot excite / identify: against closed forms and known truth (docs/identification.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.signal

from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.frf import fit_two_inertia, frequency_response
from ddrobot.identify import identify
from ddrobot.model import RobotModel
from ddrobot.regressor import MotorRegressor, base_parameters

# a horizontal two-link planar arm (joint axes vertical): link 1 and link 2 with CoMs off the x axis
L1, M1, M2 = 0.4, 3.0, 2.0
C1, C2 = (0.2, 0.01), (0.15, -0.02)  # CoM in the link frame, m
I1, I2 = 0.05, 0.03  # izz about the CoM, kg m²
ROTOR = (0.02, 0.01)  # kg m²
FC, FV, VS = (0.4, 0.25), (0.08, 0.05), 0.05  # Coulomb N m, viscous N m s/rad, tanh smoothing rad/s
PLANAR = f"""<?xml version="1.0"?>
<robot name="planar">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="{C1[0]} {C1[1]} 0"/><mass value="{M1}"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="{I1}"/></inertial></link>
  <link name="l2"><inertial><origin xyz="{C2[0]} {C2[1]} 0"/><mass value="{M2}"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.035" iyz="0" izz="{I2}"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="{L1} 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
</robot>
"""


def _closed_form(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """τ of the planar arm, rotors and friction (the textbook closed form, not Pinocchio)."""
    zz1 = I1 + M1 * (C1[0] ** 2 + C1[1] ** 2)  # about joint 1
    zz2 = I2 + M2 * (C2[0] ** 2 + C2[1] ** 2)  # about joint 2
    mx2, my2 = M2 * C2[0], M2 * C2[1]
    c, s = np.cos(q[:, 1]), np.sin(q[:, 1])
    a = L1 * (mx2 * c - my2 * s)  # L1 (m2 r2 · direction)
    m11 = zz1 + zz2 + M2 * L1**2 + 2 * a + ROTOR[0]
    m12 = zz2 + a
    m22 = zz2 + ROTOR[1]
    da = L1 * (-mx2 * s - my2 * c)  # ∂a/∂q2
    tau1 = m11 * ddq[:, 0] + m12 * ddq[:, 1] + 2 * da * dq[:, 0] * dq[:, 1] + da * dq[:, 1] ** 2
    tau2 = m12 * ddq[:, 0] + m22 * ddq[:, 1] - da * dq[:, 0] ** 2
    tau = np.column_stack([tau1, tau2])
    return tau + np.array(FC) * np.tanh(dq / VS) + np.array(FV) * dq


def _closed_form_base() -> dict[str, float]:
    """The planar arm's base parameters: ZZ1R = zz1 + m2 L1² + J1, ZZ2 = zz2, MX2, MY2, J2."""
    zz1 = I1 + M1 * (C1[0] ** 2 + C1[1] ** 2)
    zz2 = I2 + M2 * (C2[0] ** 2 + C2[1] ** 2)
    return {
        "ZZ1R": zz1 + M2 * L1**2 + ROTOR[0],
        "ZZ2": zz2,
        "MX2": M2 * C2[0],
        "MY2": M2 * C2[1],
        "J2": ROTOR[1],
    }


@pytest.fixture(scope="module")
def planar(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("planar") / "planar.urdf"
    path.write_text(PLANAR)
    return path


def _planar_scenario(urdf: Path) -> dict:
    return sc.resolve(
        {},
        {
            "robot.urdf": str(urdf),
            "robot.rotor_inertia": list(ROTOR),
            "plant.friction.smoothing": VS,
            "plant.torque_limit": 100.0,
            "trajectory.kind": "joint",
            "trajectory.start": [0.0, 0.0],
            "trajectory.end": [0.1, 0.1],
        },
    )


def test_regressor_equals_the_closed_form_of_a_planar_arm(planar: Path) -> None:
    robot = RobotModel.from_urdf(planar, rotor_inertia=ROTOR)
    reg = MotorRegressor(robot)
    theta, dtheta, ddtheta = reg.random_states(50, seed=3)
    p = reg.parameters(robot, FC, FV)
    y = reg(theta, dtheta, ddtheta)
    tanh_cols = y.copy()  # the regressor's Coulomb column is sign(θ̇); the closed form has tanh
    for i in range(2):
        tanh_cols[:, i, reg.n_body + 2 + i] = np.tanh(dtheta[:, i] / VS)
    np.testing.assert_allclose(tanh_cols @ p, _closed_form(theta, dtheta, ddtheta), atol=1e-10)
    base = base_parameters(reg)
    assert len(base.names) == 5 + 4  # ZZ1R, ZZ2, MX2, MY2, J2 and two friction terms per motor


def test_wafer_arm_regressor_in_motor_coordinates_equals_pinocchio() -> None:
    """The mimic wrist and q = T θ mapping: Y p = M(θ) θ̈ + h (RobotModel: crba/nle with the mimic)."""
    from ddrobot.payload import Payload

    robot = RobotModel.from_urdf(payload=Payload(mass=0.5, inertia=2e-3))
    reg = MotorRegressor(robot)
    theta, dtheta, ddtheta = reg.random_states(20, seed=1)
    y = reg(theta, dtheta, ddtheta) @ reg.parameters(robot)
    want = np.array([robot.inverse_dynamics(*row) for row in zip(theta, dtheta, ddtheta, strict=True)])
    np.testing.assert_allclose(y, want, atol=1e-10)


def test_identify_recovers_the_planar_arm_from_a_closed_form_log(planar: Path) -> None:
    t = np.arange(0, 12.0, 0.0005)
    w = 2 * np.pi * 0.25
    q = np.column_stack(
        [
            0.8 * np.sin(w * t) + 0.3 * np.sin(3 * w * t + 1),
            1.0 * np.sin(2 * w * t + 0.5) + 0.4 * np.sin(5 * w * t),
        ]
    )
    dq = np.column_stack(
        [
            0.8 * w * np.cos(w * t) + 0.9 * w * np.cos(3 * w * t + 1),
            2.0 * w * np.cos(2 * w * t + 0.5) + 2.0 * w * np.cos(5 * w * t),
        ]
    )
    ddq = np.column_stack(
        [
            -0.8 * w**2 * np.sin(w * t) - 2.7 * w**2 * np.sin(3 * w * t + 1),
            -4.0 * w**2 * np.sin(2 * w * t + 0.5) - 10.0 * w**2 * np.sin(5 * w * t),
        ]
    )
    tau = _closed_form(q, dq, ddq)
    frame = pd.DataFrame(
        {
            "t": t,
            **{f"theta_encoder.m{i + 1}": q[:, i] for i in range(2)},
            **{f"tau_applied.m{i + 1}": tau[:, i] for i in range(2)},
        }
    )
    # the closed form's torque is the one at the sample instant, not a command held to the next tick
    result = identify(frame, _planar_scenario(planar), ripple=False, torque_held=False)
    names = result.base.names
    got = dict(zip(names, result.base_ls, strict=True))
    want = _closed_form_base()
    # the base parameters name the columns they hold: match by the leading parameter
    assert got["j2.mx"] == pytest.approx(want["MX2"], rel=1e-3)
    assert got["j2.my"] == pytest.approx(want["MY2"], rel=1e-3)
    zz2 = next(v for k, v in got.items() if k.startswith("j2.Izz"))
    assert zz2 == pytest.approx(want["ZZ2"], rel=1e-3)
    zz1 = next(v for k, v in got.items() if k.startswith("j1.Izz"))
    assert zz1 == pytest.approx(want["ZZ1R"], rel=1e-3)
    assert got["rotor_inertia.j2"] == pytest.approx(want["J2"], rel=1e-2)
    np.testing.assert_allclose([got["coulomb.j1"], got["coulomb.j2"]], FC, rtol=1e-3)
    np.testing.assert_allclose([got["viscous.j1"], got["viscous.j2"]], FV, rtol=1e-2)
    # the consistent estimate: every body's pseudo-inertia positive definite, base parameters kept
    np.testing.assert_allclose(result.base_consistent, result.base_ls, rtol=1e-2, atol=1e-5)
    for k in range(len(result.regressor.bodies)):
        m, h, ii = (
            result.full[10 * k],
            result.full[10 * k + 1 : 10 * k + 4],
            result.full[10 * k + 4 : 10 * k + 10],
        )
        inertia = np.array([[ii[0], ii[1], ii[3]], [ii[1], ii[2], ii[4]], [ii[3], ii[4], ii[5]]])
        pseudo = np.block(
            [[0.5 * np.trace(inertia) * np.eye(3) - inertia, h[:, None]], [h[None, :], np.full((1, 1), m)]]
        )
        assert np.linalg.eigvalsh(pseudo).min() > 0


def test_frf_fit_recovers_the_analytic_two_inertia_mode() -> None:
    """A two-inertia drive sampled with a zero-order hold by scipy (cont2discrete, dlsim)."""
    jr, jl, k, zeta = 1.3e-3, 0.35, 1.1e4, 0.02
    wa = np.sqrt(k / jl)
    c = 2 * zeta * wa * jl
    a = np.array(
        [[0, 0, 1, 0], [0, 0, 0, 1], [-k / jr, k / jr, -c / jr, c / jr], [k / jl, -k / jl, c / jl, -c / jl]]
    )
    b = np.array([[0], [0], [1 / jr], [0]])
    dt = 5e-4
    sysd = scipy.signal.cont2discrete((a, b, np.array([[1.0, 0, 0, 0]]), np.zeros((1, 1))), dt, "zoh")
    period = 0.5
    f_lines = np.arange(8, 1201) / period * 0.25  # 4 .. 600 Hz, every 0.5 Hz... on the 2 Hz grid below
    f_lines = f_lines[(f_lines % (1 / period) == 0)]
    tt = np.arange(int(12 * period / dt)) * dt
    rng = np.random.default_rng(0)
    u = np.sum([np.cos(2 * np.pi * f * tt + rng.uniform(0, 2 * np.pi)) for f in f_lines], axis=0)
    _, y, _ = scipy.signal.dlsim(sysd[:4] + (dt,), u, t=tt)
    keep = tt >= 4 * period  # the transient of the first periods (ζ = 0.02: 0.28 s)
    n = int(round(period / dt))
    y = y[keep, 0]
    whole = (len(y) // n - 1) * n  # the rigid mode drifts: periodic + a line, the slope from whole periods
    y = y - (y[whole] - y[0]) / (whole * dt) * (tt[keep] - tt[keep][0])
    f, g, coh = frequency_response(u[keep], y, 1 / dt, n)
    idx = np.round(f_lines * period).astype(int)
    fit = fit_two_inertia(f[idx], g[idx], coh[idx], dt, 0.3)
    assert fit.anti_resonance_hz == pytest.approx(wa / (2 * np.pi), rel=2e-3)
    assert fit.resonance_hz == pytest.approx(np.sqrt(k * (jr + jl) / (jr * jl)) / (2 * np.pi), rel=5e-3)
    assert fit.damping == pytest.approx(zeta, rel=0.05)
    assert fit.stiffness == pytest.approx(k, rel=1e-2)


# ----------------------------------------------------------------------------- the simulated plant
@pytest.fixture(scope="module")
def excited(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A short excitation of the wafer arm with the heavier payload, simulated with an ideal encoder."""
    out = tmp_path_factory.mktemp("excite")
    heavy = ["plant.payload.mass=0.5", "plant.payload.inertia=2e-3"]
    cli = [str(Path(sys.executable).parent / "ddrobot")]
    subprocess.run(
        [
            *cli,
            "excite",
            "--out",
            str(out / "exc"),
            "--harmonics",
            "4",
            "--frequency-hz",
            "0.25",
            "--periods",
            "3",
            "--maxiter",
            "15",
            *sum((["--set", s] for s in heavy), []),
        ],
        check=True,
        capture_output=True,
    )
    ideal = ["sensor.counts_per_rev=0", "sensor.noise_counts=0"]
    subprocess.run(
        [
            *cli,
            "simulate",
            str(out / "exc" / "excitation.toml"),
            "--out",
            str(out / "sim"),
            *sum((["--set", s] for s in ideal), []),
        ],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [*cli, "identify", str(out / "sim"), "--out", str(out / "id")], check=True, capture_output=True
    )
    return {"out": out}


def test_identify_recovers_the_simulated_plant_with_its_heavier_payload(excited: dict[str, Path]) -> None:
    out = excited["out"]
    info = json.loads((out / "id" / "identification.json").read_text())
    s = sc.resolve(sc.read_toml(out / "sim" / "scenario.toml", "scenario"))
    from ddrobot.simulation import build_plant, build_robot

    truth = build_robot(s, controller=False)  # the payload 0.5 kg is only in the plant
    reg = MotorRegressor(truth)
    base = base_parameters(reg)
    want = dict(zip(base.names, base.of(reg.parameters(truth, [0.3, 0.3], [0.05, 0.05])), strict=True))
    got = {k: v["least_squares"] for k, v in info["base_parameters"].items()}
    assert set(got) == set(want)
    errors = {k: abs(got[k] / want[k] - 1) for k in want if abs(want[k]) > 1e-6}
    big = sorted(errors.values())
    assert big[-1] < 0.06, errors  # the weakest-excited (wrist.Izz) of a 9 s excitation
    assert np.median(big) < 0.01, errors
    np.testing.assert_allclose(info["coulomb"], [0.3, 0.3], rtol=0.05)
    np.testing.assert_allclose(info["viscous"], [0.05, 0.05], rtol=0.05)
    plant = build_plant(s)
    locked = plant.natural_frequencies(plant.model.neutral())["locked_rotor"][0]
    assert info["first_mode_hz"] == pytest.approx(locked, rel=0.02)  # the payload lowers it below 22 Hz
    assert locked < 21.5


def test_identified_model_runs_in_the_closed_loop(excited: dict[str, Path]) -> None:
    from ddrobot.simulation import build_robot

    out = excited["out"] / "id"
    toml = sc.read_toml(out / "identified.toml", "identified")
    s = sc.resolve({"controller": {"model": toml["controller"]["model"]}}, base_dir=out)
    model = build_robot(s, controller=True)
    truth = build_robot(
        sc.resolve({}, {"plant.payload.mass": 0.5, "plant.payload.inertia": 2e-3}), controller=False
    )
    wrong = build_robot(s | {"controller": sc.DEFAULTS["controller"]}, controller=True)
    theta = truth.neutral()
    err = np.abs(np.linalg.eigvalsh(np.linalg.solve(truth.mass_matrix(theta), model.mass_matrix(theta))) - 1)
    err_wrong = np.abs(
        np.linalg.eigvalsh(np.linalg.solve(truth.mass_matrix(theta), wrong.mass_matrix(theta))) - 1
    )
    assert err.max() < 0.02 < err_wrong.max()


# ----------------------------------------------------------------------------- bad logs
def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(Path(sys.executable).parent / "ddrobot"), *argv], capture_output=True, text=True
    )


def test_bad_logs_are_one_line_each(excited: dict[str, Path], tmp_path: Path) -> None:
    frame = pd.read_parquet(excited["out"] / "sim" / "timeseries.parquet")
    scenario = str(excited["out"] / "exc" / "excitation.toml")
    cases = {
        "no torque": (frame.drop(columns=[c for c in frame if c.startswith("tau")]), "no torque columns"),
        "saturates": (frame.assign(**{"saturated.m1": frame["t"] > 3.0}), "saturates"),
        "short": (frame[frame["t"] < 10.0], "too short"),
    }
    for name, (data, expected) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.csv"
        data.to_csv(path, index=False)
        done = _run("identify", str(path), "--scenario", scenario, "--out", str(tmp_path / "x"))
        assert done.returncode == 2, (name, done.stderr)
        assert expected in done.stderr and done.stderr.count("\n") == 1, (name, done.stderr)


def test_too_little_excitation_names_what_it_cannot_see(excited: dict[str, Path]) -> None:
    frame = pd.read_parquet(excited["out"] / "sim" / "timeseries.parquet")
    s = sc.load(excited["out"] / "exc" / "excitation.toml")
    still = frame.copy()
    still["theta_encoder.m2"] = still["theta_encoder.m1"]  # the elbow angle q2 = θ2 − θ1 never moves
    with pytest.raises(InputError, match="cannot see: .*wrist") as err:
        identify(still, s)
    assert "\n" not in str(err.value)
