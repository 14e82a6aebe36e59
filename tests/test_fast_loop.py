"""The compiled loop against its references: Pinocchio for the dynamics, ServoController.step for
the controller, Plant.rhs + ServoController.step under the same RK4 for the whole loop, and
scipy's DOP853 at tight tolerance for the integration error (ideal encoder: with quantization a
1e-10 rad difference flips a count)."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest
from ci_tools import unavailable

from ddrobot import fast_loop as fl
from ddrobot import kernels
from ddrobot import scenario as sc
from ddrobot.fast_dynamics import UnsupportedModel, tree_of
from ddrobot.model import RobotModel
from ddrobot.payload import Payload
from ddrobot.simulation import build_robot, build_servo, simulate

SHORT = {"trajectory.duration_s": 0.3, "trajectory.settle_s": 0.1}
IDEAL = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0}
STATES = ("theta_rotor", "dtheta_rotor", "theta_link", "dtheta_link")
# The servo amplifies a rounding-level state difference δθ ≈ 1e-16 rad: the raw derivative turns
# it into δθ/dt and the D gain into kd·M·δθ/dt ≈ 1e-11 N m. Closed-loop torques agree to that.
SIGNALS = {"tau": 1e-9, "tau_applied": 1e-9, "v": 1e-8, "d_hat": 1e-8}


def _robots() -> Path:
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def _models() -> list[tuple[str, RobotModel]]:
    arm = RobotModel.from_urdf()
    models = [
        ("arm", arm),
        ("link side", arm.without_rotors()),
        ("payload, scaled", RobotModel.from_urdf(payload=Payload(0.7, 3e-3, 0.03), mass_scale=0.85)),
    ]
    for name in ("double_pendulum_description/urdf/double_pendulum.urdf", "ur_description/urdf/ur5_robot.urdf"):  # noqa: E501
        path = _robots() / name
        if path.exists():
            models.append((path.stem, RobotModel.from_urdf(path)))
    return models


@pytest.mark.parametrize("name,model", _models(), ids=[m[0] for m in _models()])
def test_compiled_dynamics_equal_pinocchio(name: str, model: RobotModel) -> None:
    tree = tree_of(model)
    rng = np.random.default_rng(7)
    n = model.nq
    m, h, work = np.empty((n, n)), np.empty(n), kernels.workspace(tree)
    for _ in range(20):
        theta, dtheta = rng.uniform(-np.pi, np.pi, n), rng.uniform(-4, 4, n)
        kernels.mass_and_bias(tree, theta, dtheta, False, m, h, work)
        np.testing.assert_allclose(m, model.mass_matrix(theta), rtol=0, atol=1e-13 * np.abs(m).max())
        np.testing.assert_allclose(h, model.bias(theta, dtheta), rtol=0, atol=1e-12 * (1 + np.abs(h).max()))
        kernels.mass_and_bias(tree, theta, dtheta, True, m, h, work)
        with_gravity = model.bias(theta, dtheta) + model.gravity(theta)
        np.testing.assert_allclose(h, with_gravity, rtol=0, atol=1e-12 * (1 + np.abs(with_gravity).max()))


def test_double_pendulum_feels_gravity_in_the_kernel() -> None:
    path = _robots() / "double_pendulum_description/urdf/double_pendulum.urdf"
    if not path.exists():
        unavailable("example-robot-data ships no double pendulum")
    model = RobotModel.from_urdf(path)
    tree, work = tree_of(model), kernels.workspace(tree_of(model))
    m, h = np.empty((2, 2)), np.empty(2)
    theta, zero = np.array([0.4, -0.3]), np.zeros(2)
    kernels.mass_and_bias(tree, theta, zero, True, m, h, work)
    assert np.abs(model.gravity(theta)).max() > 0.1
    np.testing.assert_allclose(h, model.gravity(theta), atol=1e-12)


def test_a_wrong_tree_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    model = RobotModel.from_urdf(mass_scale=0.9)
    original = kernels.mass_and_bias

    def off_by_a_little(tree, theta, dtheta, gravity, m, h, work):  # noqa: ANN001
        original(tree, theta, dtheta, gravity, m, h, work)
        m[0, 0] *= 1 + 1e-6

    monkeypatch.setattr("ddrobot.fast_dynamics.mass_and_bias", off_by_a_little)
    with pytest.raises(UnsupportedModel, match="differ from Pinocchio"):
        tree_of(model)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"controller.feedback": "conventional", "controller.dob.bandwidth_hz": 0.0},
        {"controller.feedback": "notch"},
        {"controller.feedback": "raw", "plant.torque_limit": [2.0, 1.5]},
    ],
    ids=["model-correction", "conventional-no-dob", "notch", "raw-saturating"],
)
def test_servo_kernel_equals_servo_controller_step(overrides: dict) -> None:
    """Both on the same encoder log (a quantized, noisy angle around a move): torques to 1e-12 N m."""
    scenario = sc.resolve(sc.load(), overrides)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    rng = np.random.default_rng(3)
    n_ticks, dt = 600, 1.0 / scenario["controller"]["rate_hz"]
    t = np.arange(n_ticks) * dt
    theta_r = np.stack([1.39 - 0.4 * np.sin(3 * t), -1.39 + 0.5 * np.sin(2 * t)], axis=1)
    dtheta_r = np.stack([-1.2 * np.cos(3 * t), 1.0 * np.cos(2 * t)], axis=1)
    ddtheta_r = np.stack([3.6 * np.sin(3 * t), -2.0 * np.sin(2 * t)], axis=1)
    q = 2 * np.pi / 2**18
    angle = theta_r + 1e-3 * np.sin(40 * t)[:, None]
    theta = np.round(angle / q + 0.5 * rng.standard_normal((n_ticks, 2))) * q
    state = servo.reset(theta[0])
    readable = [servo.step(state, theta[k], theta_r[k], dtheta_r[k], ddtheta_r[k]) for k in range(n_ticks)]
    sk = fl.servo_kernel(servo, 2)
    state = servo.reset(theta[0])
    dob = np.zeros((2, 3)) if state.motion.dob is None else np.array(state.motion.dob.buffer)
    ref = np.ascontiguousarray(np.stack([theta_r, dtheta_r, ddtheta_r]))
    estimates, signals, saturated = kernels.servo_replay(
        sk, np.array(state.estimator.buffer), dob, np.array(state.motion.v_prev), theta, ref
    )
    tau = np.array([r.tau for r in readable])
    np.testing.assert_allclose(signals[:, 1], tau, rtol=0, atol=1e-12)
    np.testing.assert_allclose(signals[:, 0], [r.v for r in readable], rtol=0, atol=1e-11)
    np.testing.assert_allclose(signals[:, 2], [r.d_hat for r in readable], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(saturated, [r.saturated for r in readable])
    for j, name in enumerate(("raw", "filtered", "observed", "synthetic")):
        logged = np.array([getattr(r.velocity, name) for r in readable])
        # the same arithmetic; bits differ only in the saturated ticks, where v = M⁻¹ (τ − h)
        # (M from the kernels' tree, Cramer's rule there, LAPACK here) feeds the observer
        np.testing.assert_allclose(estimates[:, :, j], logged, rtol=0, atol=1e-12, err_msg=name)
    if "raw-saturating" in str(overrides) or overrides.get("controller.feedback") == "raw":
        assert saturated.any()


EQUIVALENCE_CASES = {
    "paper, ideal encoder": {**IDEAL},
    "paper, noisy encoder": {},
    "rigid arm": {**IDEAL, "plant.flex.enabled": False},
    "delay, current lag, load": {
        **IDEAL, "controller.delay_samples": 2, "plant.current_loop_lag_s": 2e-4,
        "plant.disturbance.load_torque": [0.5, -0.3], "plant.disturbance.start_s": 0.1,
        "plant.disturbance.sine_amplitude": [0.2, 0.1], "plant.disturbance.sine_frequency_hz": 7.0,
    },
    "notch, no friction, 3 substeps": {
        **IDEAL, "controller.feedback": "notch", "plant.friction.coulomb": 0.0, "sim.substeps": 3,
    },
    "saturating raw feedback": {**IDEAL, "controller.feedback": "raw", "plant.torque_limit": [3.0, 2.0]},
    "distal mode, compliance feedforward, delay": {
        **IDEAL, "plant.flex.reading": "distal", "controller.feedforward.from_model": True,
        "controller.feedforward.reading": "distal", "controller.delay_samples": 3,
    },
}  # fmt: skip


@pytest.mark.parametrize("overrides", EQUIVALENCE_CASES.values(), ids=EQUIVALENCE_CASES.keys())
def test_compiled_loops_equal_readable_loop(overrides: dict) -> None:
    """Plant.rhs + ServoController.step under the same RK4 (the python engine) give the states of
    the generated C loop and of the numba kernels to 1e-12; C and numba agree to 1e-12 too."""
    scenario = sc.resolve(sc.load(), {**SHORT, **overrides})
    engines = ("c", "numba", "python")
    runs = {engine: simulate(sc.resolve(scenario, {"sim.engine": engine})) for engine in engines}
    assert [r.metrics["engine"] for r in runs.values()] == ["c", "numba", "python"]
    assert len({r.metrics["substeps"]["substeps"] for r in runs.values()}) == 1
    slow = runs["python"]
    tolerances = {**dict.fromkeys(STATES, 1e-12), **SIGNALS}
    for engine in ("c", "numba"):
        fast = runs[engine]
        assert len(fast.timeseries) == len(slow.timeseries)
        for name, tol in tolerances.items():
            for m in ("m1", "m2"):
                a, b = fast.timeseries[f"{name}.{m}"], slow.timeseries[f"{name}.{m}"]
                scale = max(1.0, float(np.abs(b).max()))
                np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale, err_msg=f"{engine} {name}.{m}")
        if scenario["sensor"]["counts_per_rev"]:
            for m in ("m1", "m2"):  # the same noise draws, the same counts
                column = f"theta_encoder.{m}"
                np.testing.assert_array_equal(fast.timeseries[column], slow.timeseries[column])
        for key in ("diverged", "stopped_on_saturation_at_s", "saturated"):
            assert fast.metrics[key] == slow.metrics[key]
    # C against numba: the same arithmetic but for CasADi's rewrites and the libm calls; the
    # notch loop (raw velocity fed back, δθ/dt) amplifies their rounding to 1.2e-12 in θ̇_rotor
    c, numba = runs["c"].timeseries, runs["numba"].timeseries
    between = {**tolerances, "dtheta_rotor": 2e-12, "theta_encoder": 1e-12, "velocity_feedback": 1e-10}
    for name, tol in between.items():
        for m in ("m1", "m2"):
            a, b = c[f"{name}.{m}"], numba[f"{name}.{m}"]
            np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, float(np.abs(b).max())))


def test_rk4_is_within_the_accuracy_bound_of_tight_dop853() -> None:
    """The substeps "auto" picks (C engine) against DOP853 rtol 1e-10: wafer ≤ 1e-8 m, tracking ≤
    5e-8 rad; one substep (still stable here) is clearly worse."""
    scenario = sc.resolve(sc.load(), {**IDEAL, "trajectory.settle_s": 0.1})
    run = simulate(scenario)
    assert run.metrics["engine"] == "c" and run.metrics["substeps"]["rule"] == "auto"
    fast = run.timeseries
    tight = {"sim.integrator": "ode:dop853", "sim.rtol": 1e-10, "sim.atol": 1e-12}
    ref = simulate(sc.resolve(scenario, tight)).timeseries
    wafer = np.hypot(fast["wafer_x"] - ref["wafer_x"], fast["wafer_y"] - ref["wafer_y"]).max()
    tracking = max(np.abs(fast[f"theta_rotor.{m}"] - ref[f"theta_rotor.{m}"]).max() for m in ("m1", "m2"))
    assert wafer <= 1e-8, wafer
    assert tracking <= 5e-8, tracking
    one_substep = simulate(sc.resolve(scenario, {"sim.substeps": 1})).timeseries
    coarse = np.hypot(one_substep["wafer_x"] - ref["wafer_x"], one_substep["wafer_y"] - ref["wafer_y"]).max()
    assert coarse > 4 * wafer, "halving the RK4 step should cut the error by about 16"


def test_compiled_engine_refuses_scipy_integrators() -> None:
    from ddrobot.errors import InputError

    for engine in ("c", "numba", "compiled"):
        with pytest.raises(InputError, match="sim.engine"):
            simulate(sc.resolve(sc.load(), {**SHORT, "sim.engine": engine, "sim.integrator": "ode:dop853"}))


def test_a_batch_of_eight_equals_eight_single_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Sweep batches share a worker's models; each case's row is that of its single run.

    The reference shares neither the batch's code nor its cache: each case alone through
    ``simulate``, in reverse order, with models built for it (the model cache turned off)."""
    import math

    from ddrobot import model as model_module
    from ddrobot.sweep import Case, arm_key, batches, flatten_metrics, run_batch
    from ddrobot.urdf_io import read_urdf_text

    base = sc.resolve(sc.load(), SHORT)
    scenarios = [
        sc.resolve(base, {"controller.observer.bandwidth_hz": w, "sensor.seed": seed})
        for w in (30.0, 40.0, 50.0, 60.0) for seed in (1, 2)
    ]  # fmt: skip
    xml = read_urdf_text(base["robot"]["urdf"])[0]
    from ddrobot.simulation import forget_runs

    forget_runs()
    model_module._cached_model.cache_clear()
    run_batch(scenarios[:1], xml)
    one = model_module._cached_model.cache_info().misses  # the models one case builds
    forget_runs()
    model_module._cached_model.cache_clear()
    batch = run_batch(scenarios, xml)
    shared = model_module._cached_model.cache_info()
    # the batch shares its models: the cases after the first build none of their own
    assert shared.misses == one >= 1, (shared, one)
    monkeypatch.setattr(model_module, "_cached_model", model_module.RobotModel)  # a model per request
    alone = {}
    for i in reversed(range(len(scenarios))):
        forget_runs()  # nothing the batch (or the previous case) built is reused
        metrics = simulate(scenarios[i], urdf_xml=xml, keep_timeseries=False).metrics
        alone[i] = flatten_metrics({k: v for k, v in metrics.items() if k != "wall_time_s"})
    for i, row in enumerate(batch):
        assert row["status"] == "ok" and not alone[i]["diverged"]
        assert row["metrics"].keys() == alone[i].keys()
        for key, value in alone[i].items():
            if key in ("real_time_factor", "loop_wall_time_s"):
                continue
            got = row["metrics"][key]
            same = got == value or (isinstance(value, float) and math.isnan(value) and math.isnan(got))
            assert same, (i, key, got, value)
    # the settings the cases vary act on the rows: bandwidth and seed each change the tracking error
    error = [tuple(row["metrics"][f"tracking_error_rms.m{m}"] for m in (1, 2)) for row in batch]
    assert len(set(error)) == len(scenarios), error
    assert max(abs(error[0][0] - e[0]) for e in error[2::2]) > 1e-3 * error[0][0]  # bandwidth
    assert len({arm_key(s) for s in scenarios}) == 1
    heavy = sc.resolve(base, {"plant.payload.mass": 0.5})
    cases = [Case(str(i), {}, s) for i, s in enumerate([*scenarios, heavy])]
    groups = batches(cases, workers=2)
    assert sum(len(g) for g in groups) == 9
    assert all(len({arm_key(c.scenario) for c in g}) == 1 for g in groups)


def test_the_controller_compensates_gravity_in_both_engines() -> None:
    """On the double pendulum (gravity in its joint plane), holding still at θ0 with no error the
    computed torque is g(θ0), Pinocchio's computeGeneralizedGravity, in the readable step and in
    the servo kernel (1e-12)."""
    import dataclasses

    import pinocchio as pin

    path = _robots() / "double_pendulum_description/urdf/double_pendulum.urdf"
    if not path.exists():
        unavailable("example-robot-data's double pendulum is not installed")
    model = RobotModel.from_urdf(path)
    scenario = sc.resolve(sc.load(), {"controller.dob.bandwidth_hz": 0.0, "controller.feedback": "observer"})
    servo = build_servo(scenario, model)
    servo = dataclasses.replace(servo, motion=dataclasses.replace(servo.motion, torque_limit=None))
    theta0 = np.array([0.7, -0.4])
    g = pin.computeGeneralizedGravity(model.pin_model, model.pin_model.createData(), theta0)
    assert np.max(np.abs(g)) > 0.1  # N m: a real load
    n_ticks = 50
    theta = np.tile(theta0, (n_ticks, 1))
    zero = np.zeros((n_ticks, 2))
    state = servo.reset(theta0)
    readable = np.array([servo.step(state, theta[k], theta[k], zero[k], zero[k]).tau for k in range(n_ticks)])
    np.testing.assert_allclose(readable, np.tile(g, (n_ticks, 1)), rtol=1e-12, atol=1e-12)
    sk = fl.servo_kernel(servo, 2)
    state = servo.reset(theta0)
    ref = np.ascontiguousarray(np.stack([theta, zero, zero]))
    _, signals, _ = kernels.servo_replay(sk, np.array(state.estimator.buffer), np.zeros((2, 3)),
                                         np.array(state.motion.v_prev), theta, ref)  # fmt: skip
    np.testing.assert_allclose(signals[:, 1], readable, rtol=0, atol=1e-12)


def test_a_compile_is_announced_on_stderr_that_is_not_a_terminal(monkeypatch, capsys) -> None:
    """Any kernel load slower than COMPILE_NOTICE_S is announced in one line with the expected
    time and followed by the time it took, on a stderr that is not a terminal (pytest's); with
    ``announce=False`` (the fork server of the workers) nothing is printed."""
    from ddrobot import simulation

    monkeypatch.setattr(simulation, "COMPILE_NOTICE_S", 0.0)  # every load counts as a compile
    simulation.compile_kernels()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("ddrobot: compiling the loop's kernels, once")
    assert f"about {simulation.COMPILE_ESTIMATE_S} s" in lines[0]
    assert lines[1].startswith("ddrobot: kernels compiled in ")
    simulation.compile_kernels(announce=False)
    assert capsys.readouterr().err == ""


def test_the_kernels_every_run_uses_are_announced_when_they_compile(tmp_path, monkeypatch, capsys) -> None:
    """``compile_kernels(engine="c")``, which the CLI runs before it resolves a scenario: its load
    counts as a compile here (COMPILE_NOTICE_S = 0) and is announced in one line, then its time;
    a fresh process with an empty numba cache says so too before ``simulate`` runs."""
    import os
    import subprocess
    import sys

    from ddrobot import simulation

    monkeypatch.setattr(simulation, "COMPILE_NOTICE_S", 0.0)
    simulation.compile_kernels(engine="c")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("ddrobot: compiling the kernels every run uses"), lines
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    done = subprocess.run([sys.executable, "-m", "ddrobot.cli", "simulate", "--out", str(tmp_path / "run"),
                           "--set", "trajectory.duration_s=0.1", "--set", "trajectory.settle_s=0.0"],
                          capture_output=True, text=True, env=env, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "ddrobot: compiling the kernels every run uses" in done.stderr.splitlines()[0], done.stderr
