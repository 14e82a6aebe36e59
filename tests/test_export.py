"""``ddrobot export``: the generated C servo compiled (cffi) and held to ServoController.step on
logged encoder signals, for every feedback variant, DOB on/off and the delay alignment, on the
paper's arm and the θ-R-Z handler; the SIL run's metrics; bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ci_tools import unavailable

from ddrobot import scenario as sc
from ddrobot.cli import main
from ddrobot.errors import InputError
from ddrobot.export import CServo, generate
from ddrobot.simulation import build_robot, build_servo, simulate

ROOT = Path(__file__).resolve().parents[1]
Z_LIFT = ROOT / "experiments" / "z_lift_move.toml"
SHORT = {"trajectory.duration_s": 0.5, "trajectory.settle_s": 0.1}  # peak torque ≈ 13 N m, no clipping
VARIANTS = {
    "raw": {"controller.feedback": "raw", "controller.dob.bandwidth_hz": 0.0},
    "conventional": {"controller.feedback": "conventional"},
    "observer": {"controller.feedback": "observer"},
    "model-correction": {},
    "notch": {"controller.feedback": "notch"},
    "no-dob": {"controller.dob.bandwidth_hz": 0.0},
    "delay-aligned": {"controller.delay_samples": 2},
    "delay-unaligned": {"controller.delay_samples": 2, "controller.observer.delay_aligned": False},
    "saturating": {"plant.torque_limit": [1.0, 1.0]},
}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DDROBOT_C_CACHE", str(tmp_path_factory.getbasetemp() / "c-cache"))


def _log(scenario: dict) -> dict[str, np.ndarray]:
    """Encoder readings and references of a short run (the default, compiled engine)."""
    ts = simulate(scenario).timeseries
    n = len(scenario["robot"]["rotor_inertia"])

    def cols(name: str) -> np.ndarray:
        return ts[[f"{name}.m{i + 1}" for i in range(n)]].to_numpy()

    return {k: cols(k) for k in ("theta_encoder", "theta_ref_rotor", "dtheta_ref", "ddtheta_ref")}


def _replay_both(scenario: dict, log: dict[str, np.ndarray], precision: str = "double") -> tuple:
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    series = [log[k] for k in ("theta_encoder", "theta_ref_rotor", "dtheta_ref", "ddtheta_ref")]
    ref = servo.run(*series)
    c = CServo(servo, generate(scenario, precision, servo=servo)).run(*series)
    return ref, c


@pytest.fixture(scope="module")
def paper_log() -> dict[str, np.ndarray]:
    return _log(sc.resolve(sc.load(), SHORT))


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_paper_arm_matches_servo_controller(variant: str) -> None:
    scenario = sc.resolve(sc.load(), {**SHORT, **VARIANTS[variant]})
    ref, c = _replay_both(scenario, _log(scenario))  # the variant's own closed-loop log
    # a clipped torque's v is re-solved (closed form here, LU in numpy): rounding-level
    # differences grow through the observers by up to 1e-12 relative to the 30 N m limit
    tolerance = 1e-12 * (30.0 if variant == "saturating" else 1.0)
    assert np.abs(c["tau"] - ref.tau).max() <= tolerance
    assert np.abs(c["v"] - ref.v).max() <= 1e-9 * max(1.0, np.abs(ref.v).max())
    assert np.abs(c["d_hat"] - ref.d_hat).max() <= 1e-9 * max(1.0, np.abs(ref.d_hat).max())
    assert np.abs(c["feedback"] - ref.velocity.feedback).max() <= 1e-12
    if variant == "saturating":
        assert ref.saturated.any()


@pytest.mark.parametrize("variant", ["model-correction", "conventional", "delay-aligned"])
def test_z_lift_handler_matches_servo_controller(variant: str) -> None:
    overrides = {**SHORT, **VARIANTS[variant]}
    scenario = sc.resolve(sc.load(str(Z_LIFT)), overrides)
    ref, c = _replay_both(scenario, _log(scenario))
    assert np.abs(c["tau"] - ref.tau).max() <= 1e-12 * max(1.0, np.abs(ref.tau).max())


def test_any_urdf_of_the_compiled_engine() -> None:
    """UR5 (6 revolute joints, example-robot-data): torques, and the header's state size."""
    import re

    scenario = sc.resolve(sc.load(str(ROOT / "experiments" / "ur5_joint_move.toml")), SHORT)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    exported = generate(scenario, "double", servo)
    cs = CServo(servo, exported)
    log = _log(scenario)
    series = [log[k] for k in ("theta_encoder", "theta_ref_rotor", "dtheta_ref", "ddtheta_ref")]
    ref = servo.run(*series)
    assert np.abs(cs.run(*series)["tau"] - ref.tau).max() <= 1e-12 * max(1.0, np.abs(ref.tau).max())
    size = int(re.search(r"\((\d+) bytes", exported.files["ddr_servo.h"]).group(1))
    assert size == cs.state_bytes() == cs.ffi.sizeof("ddr_servo_state")


def test_the_export_is_the_engines_servo_and_the_kernels_arithmetic(paper_log: dict[str, np.ndarray]) -> None:
    """The exported ``ddr_servo_tick`` is, character for character, the function the generated C
    engine runs (one symbolic servo); its torques are the numba ``servo_step``'s to rounding."""
    from ddrobot import kernels
    from ddrobot.engine.loop import loop_source
    from ddrobot.fast_loop import plant_kernel, servo_kernel
    from ddrobot.simulation import build_plant

    scenario = sc.resolve(sc.load(), SHORT)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    exported = generate(scenario, "double", servo)
    source = exported.files["ddr_servo.c"]
    start = source.index("/* one servo tick")
    tick = source[source.index("static void ddr_servo_tick(", start) : source.index("\n}\n", start) + 3]
    plant = build_plant(scenario)
    engine = loop_source(plant_kernel(plant), servo_kernel(servo, 2), plant.n_states)
    assert len(tick) > 1000 and tick in engine
    theta = np.ascontiguousarray(paper_log["theta_encoder"])
    ref3 = np.ascontiguousarray(
        np.stack([paper_log[k] for k in ("theta_ref_rotor", "dtheta_ref", "ddtheta_ref")])
    )
    state = servo.reset(theta[0])
    est, dob = state.estimator.buffer.copy(), np.zeros((2, 3))
    _, logged, _ = kernels.servo_replay(servo_kernel(servo, 2), est, dob, np.zeros(2), theta, ref3)
    c = CServo(servo, exported).run(theta, *ref3)
    np.testing.assert_allclose(c["tau"], logged[:, 1], rtol=0, atol=1e-12 * np.abs(logged[:, 1]).max())
    assert np.abs(logged[:, 1]).max() > 1.0  # N m: a real move


def test_model_matches_pinocchio() -> None:
    scenario = sc.resolve(sc.load(str(Z_LIFT)))
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    cs = CServo(servo, generate(scenario, "double", servo))
    rng = np.random.default_rng(3)
    m, h = cs.ffi.new("ddr_real[3][3]"), cs.ffi.new("ddr_real[3]")
    for _ in range(3):
        th, dth = rng.uniform(-1, 1, 3) * [0.05, 2, 2], rng.uniform(-1, 1, 3)
        cs.lib.ddr_servo_model(cs._in(th), cs._in(dth), m, h)
        m_ref, h_ref = servo.motion.dynamics.dynamics(th, dth)
        np.testing.assert_allclose(
            [[m[i][j] for j in range(3)] for i in range(3)], m_ref, rtol=1e-13, atol=1e-15
        )
        np.testing.assert_allclose(list(h), h_ref, rtol=1e-13, atol=1e-12)


def test_single_precision_is_close(paper_log: dict[str, np.ndarray]) -> None:
    scenario = sc.resolve(sc.load(), SHORT)
    ref, c = _replay_both(scenario, paper_log, "single")
    assert 0 < np.abs(c["tau"] - ref.tau).max() < 0.05  # N m; the move needs up to ~10


def test_sil_simulate_metrics_equal_python() -> None:
    python = simulate(sc.resolve(sc.load(), {**SHORT, "sim.engine": "python"})).metrics
    c = simulate(sc.resolve(sc.load(), {**SHORT, "controller.implementation": "c"})).metrics
    assert c["engine"] == "python"
    for key in (
        "tracking_error_rms",
        "tracking_error_peak",
        "peak_torque",
        "rms_torque",
        "wafer_error_peak_m",
    ):
        np.testing.assert_allclose(c[key], python[key], rtol=1e-9, atol=1e-15)


def test_cli_export_writes_the_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "servo"
    assert main(["export", str(Z_LIFT), "--out", str(out), "--precision", "single"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "ddr_servo.c", "ddr_servo.h"]
    header = (out / "ddr_servo.h").read_text()
    assert "typedef float ddr_real;" in header and "2000 Hz" in header and "N on a prismatic" in header
    assert "#define DDR_N 3" in header
    source = (out / "ddr_servo.c").read_text()
    for banned in ("malloc", "tanh", "exp(", "pow("):
        assert banned not in source


def test_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "servo"
    assert main(["export", "--out", str(out), "--precision", "half"]) == 2
    assert main(["export", "--out", str(out), "--set", 'controller.implementation="fortran"']) == 2
    assert not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("ddrobot: error:") for line in err)
    (tmp_path / "file").write_text("x")
    assert main(["export", "--out", str(tmp_path / "file")]) == 2
    assert "not a folder" in capsys.readouterr().err
    with pytest.raises(InputError, match="sim.engine"):
        sc.resolve(sc.load(), {"controller.implementation": "c", "sim.engine": "compiled"})
    monkeypatch.setenv("CC", "no-such-compiler-here")
    monkeypatch.setenv("DDROBOT_C_CACHE", str(tmp_path / "empty-cache"))
    assert main(["simulate", "--out", str(tmp_path / "run"), "--set", 'controller.implementation="c"',
                 "--set", "trajectory.duration_s=0.05"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "C compiler" in err[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "path,precision,overrides",
    [(None, "double", {"controller.delay_samples": 2}),
     (str(Z_LIFT), "single", {"controller.feedback": "notch"}),
     (None, "single", {"controller.dob.bandwidth_hz": 0.0, "plant.torque_limit": [1.0, 1.0]})],
)  # fmt: skip
def test_the_files_are_clean_c99(tmp_path: Path, path: str | None, precision: str, overrides: dict) -> None:
    """``gcc -std=c99 -pedantic -Wall -Wextra -Werror`` accepts the exported files."""
    import shutil
    import subprocess

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        unavailable("no C compiler")
    scenario = sc.resolve(sc.load(path), overrides)
    exported = generate(scenario, precision, build_servo(scenario, build_robot(scenario, controller=True)))
    for name, text in exported.files.items():
        (tmp_path / name).write_text(text)
    flags = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-c"]
    done = subprocess.run([cc, *flags, str(tmp_path / "ddr_servo.c"), "-o", str(tmp_path / "ddr_servo.o")],
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 0, done.stderr
