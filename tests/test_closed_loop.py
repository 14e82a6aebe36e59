"""The closed loop (docs/plant.md, docs/controller.md, docs/experiment.md): integration
convergence, the zero-order-hold error of a perfect model, the paper's protocol and divergence
detection.

References are independent of ``simulate``: a servo loop written here (the library's blocks, the
plant integrated by scipy's solve_ivp at tight tolerance), and a first-order closed form of the
zero-order-hold tracking error.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal
from scipy.integrate import solve_ivp

from controllers import Gains, MotionController
from ddrobot import scenario as sc
from ddrobot.sensors import Encoder
from ddrobot.simulation import build_plant, build_robot, build_servo, simulate
from ddrobot.trajectory import build_move

HZ = 2 * np.pi
SHORT = {"trajectory.duration_s": 0.5, "trajectory.settle_s": 0.2}
IDEAL_ENCODER = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0}


def wafer_path(frame) -> np.ndarray:
    return frame[["wafer_x", "wafer_y"]].to_numpy()


# ---------------------------------------------------------------- integration converges
@pytest.fixture(scope="module")
def convergence_runs():
    """The paper scenario (short move, ideal encoder) at the default RK4 step (the substeps "auto"
    picks: 3 per servo period) and at half of it. The default integrator is fixed-step RK4, which
    has no tolerances: ``sim.rtol``/``sim.atol`` act only on scipy's integrators."""
    base = sc.resolve(None, {**SHORT, **IDEAL_ENCODER})
    assert base["sim"]["integrator"] == "rk4" and base["sim"]["substeps"] == "auto"
    default = simulate(base)
    substeps = default.metrics["substeps"]["substeps"]
    assert substeps == 3
    finer = sc.resolve(None, {**SHORT, **IDEAL_ENCODER, "sim.substeps": 2 * substeps})
    return default, simulate(finer)


def test_finer_rk4_steps_do_not_move_the_wafer(convergence_runs):
    default, finer = convergence_runs
    assert not default.metrics["diverged"] and not finer.metrics["diverged"]
    a, b = wafer_path(default.timeseries), wafer_path(finer.timeseries)
    assert a.shape == b.shape
    delta = np.max(np.linalg.norm(a - b, axis=1))
    assert delta < 1e-7, f"wafer path moved by {delta:.3g} m when the RK4 step was halved"
    # the setting acts: halving the step moves the wafer by ~2e-8 m (RK4's error at 2 substeps), far
    # above round-off; were sim.substeps ignored, the two runs would be bit-identical
    assert delta > 1e-10, f"halving the RK4 step moved the wafer by only {delta:.3g} m"
    # the run is not trivial: the wafer travels 0.5 m
    assert np.ptp(a[:, 0]) == pytest.approx(0.5, abs=1e-3)


def test_simulate_matches_an_independent_tight_loop(convergence_runs):
    """The same servo loop, written here, with the plant integrated by solve_ivp DOP853 at rtol 1e-11."""
    default, _ = convergence_runs
    s = default.scenario
    plant = build_plant(s)
    servo = build_servo(s, build_robot(s, controller=True))
    encoder = Encoder(0, 0.0)
    dt = 1.0 / s["controller"]["rate_hz"]
    move = build_move(s["trajectory"])
    n = int(round((move.duration + s["trajectory"]["settle_s"]) / dt)) + 1
    ref = move.sample(np.arange(n) * dt, plant.model.arm)
    y = plant.initial_state(ref.theta[0])
    rng = encoder.rng()
    state = servo.reset(encoder.read(plant.rotor_angle(y), rng))
    wafer = np.empty((n, 2))
    for k in range(n):
        wafer[k] = plant.model.wafer_position(plant.link_angle(y))
        out = servo.step(
            state, encoder.read(plant.rotor_angle(y), rng), ref.theta[k], ref.dtheta[k], ref.ddtheta[k]
        )
        if k == n - 1:
            break
        tau = plant.limit(out.tau)
        sol = solve_ivp(
            plant.rhs, (k * dt, (k + 1) * dt), y, method="DOP853", rtol=1e-11, atol=1e-13, args=(tau,)
        )
        y = sol.y[:, -1]
    delta = np.max(np.linalg.norm(wafer - wafer_path(default.timeseries), axis=1))
    assert delta < 1e-7, f"simulate's wafer path differs from the tight reference by {delta:.3g} m"


# ---------------------------------------------------------------- perfect model: zero-order hold
PERFECT = {
    "controller.model.payload_mass": 0.058,
    "controller.model.payload_inertia": 0.29e-3,
    "controller.model.mass_scale": 1.0,
    "plant.flex.enabled": False,
    "plant.friction.coulomb": 0.0,
    "plant.friction.viscous": 0.0,
    "plant.ripple.amplitude": 0.0,
    **IDEAL_ENCODER,
}
BANDWIDTH = HZ * 8.0


def true_velocity_loop(scenario: dict, rate_hz: float) -> np.ndarray:
    """Computed torque (PD 8 Hz, no DOB) fed back the TRUE rotor angle and velocity, torque held over
    each period; the rigid plant integrated by solve_ivp DOP853 rtol 1e-10. Tracking error θr − θ per tick."""
    plant = build_plant(scenario)
    model = build_robot(scenario, controller=True)
    control = MotionController(model, Gains.from_bandwidth(BANDWIDTH, 1.0))
    dt = 1.0 / rate_hz
    move = build_move(scenario["trajectory"])
    n = int(round((move.duration + scenario["trajectory"]["settle_s"]) / dt)) + 1
    ref = move.sample(np.arange(n) * dt, model.arm)
    y = plant.initial_state(ref.theta[0])
    state = control.reset(np.zeros(2))
    err = np.empty((n, 2))
    for k in range(n):
        theta, w = plant.rotor_angle(y), plant.rotor_velocity(y)
        err[k] = ref.theta[k] - theta
        out = control.step(state, theta, w, ref.theta[k], ref.dtheta[k], ref.ddtheta[k])
        if k == n - 1:
            break
        sol = solve_ivp(
            plant.rhs, (k * dt, (k + 1) * dt), y, method="DOP853", rtol=1e-10, atol=1e-12, args=(out.tau,)
        )
        y = sol.y[:, -1]
    return err


def zoh_prediction(scenario: dict, dt: float) -> np.ndarray:
    """First-order closed form of the ZOH error with a perfect model.

    Holding τ(t_k) over [t_k, t_k + dt] while the computed torque τr(t) = M θ̈r + h ramps leaves an
    acceleration deficit M⁻¹ τ̇r (t − t_k), on average (dt/2) M⁻¹ τ̇r; the PD loop filters it:
    ë + kd ė + kp e = (dt/2) M⁻¹ τ̇r. Error proportional to dt.
    """
    model = build_robot(scenario, controller=True)
    move = build_move(scenario["trajectory"])
    h = 1e-4
    t = np.arange(0.0, move.duration + scenario["trajectory"]["settle_s"], h)
    ref = move.sample(t, model.arm)
    tau = np.array([model.inverse_dynamics(*x) for x in zip(ref.theta, ref.dtheta, ref.ddtheta, strict=True)])
    tau_dot = np.gradient(tau, h, axis=0)
    accel = [np.linalg.solve(model.mass_matrix(q), f) for q, f in zip(ref.theta, tau_dot, strict=True)]
    forcing = 0.5 * dt * np.array(accel)
    loop = scipy.signal.lti([1.0], [1.0, 2 * BANDWIDTH, BANDWIDTH**2])
    return np.column_stack([scipy.signal.lsim(loop, forcing[:, i], t)[1] for i in range(2)])


@pytest.fixture(scope="module")
def perfect_model():
    """The paper's 1.0 s move (the 1e-5 rad claim needs it: a 0.5 s move has ~8x the jerk)."""
    s = sc.resolve(None, PERFECT)
    return s, {rate: true_velocity_loop(s, rate) for rate in (2000.0, 4000.0)}


def test_perfect_model_tracks_within_zoh_error(perfect_model):
    _, err = perfect_model
    peak = np.max(np.abs(err[2000.0]), axis=0)
    assert np.all(peak <= 1e-5), f"peak tracking error {peak} rad at 2 kHz"


def test_zoh_error_is_first_order_in_dt(perfect_model):
    """Halving dt halves the error: measured 0.502 (peak) for both motors; the O(dt²) remainder is < 1 %."""
    _, err = perfect_model
    peak2, peak4 = (np.max(np.abs(err[r]), axis=0) for r in (2000.0, 4000.0))
    rms2, rms4 = (np.sqrt(np.mean(err[r] ** 2, axis=0)) for r in (2000.0, 4000.0))
    ratio_peak, ratio_rms = peak4 / peak2, rms4 / rms2
    assert np.all((ratio_peak > 0.45) & (ratio_peak < 0.55)), f"peak ratio 4 kHz / 2 kHz = {ratio_peak}"
    assert np.all((ratio_rms > 0.45) & (ratio_rms < 0.55)), f"RMS ratio 4 kHz / 2 kHz = {ratio_rms}"


def test_zoh_error_matches_first_order_closed_form(perfect_model):
    s, err = perfect_model
    predicted = zoh_prediction(s, 1 / 2000.0)
    peak, peak_pred = np.max(np.abs(err[2000.0]), axis=0), np.max(np.abs(predicted), axis=0)
    assert peak == pytest.approx(peak_pred, rel=0.05), f"measured {peak} rad, predicted {peak_pred} rad"


# ---------------------------------------------------------------- the paper's protocol
@pytest.fixture(scope="module")
def paper_runs():
    """Full paper scenario, default settings (1.0 s move): the two loops of Figs. 6-7."""
    return {
        fb: simulate(sc.resolve(None, {"controller.feedback": fb}))
        for fb in ("conventional", "model-correction")
    }


def test_paper_loops_do_not_diverge(paper_runs):
    for fb, run in paper_runs.items():
        m = run.metrics
        assert not m["diverged"] and m["diverged_at_s"] is None, fb
        assert m["sim_time_s"] == pytest.approx(1.5), fb
        assert not m["saturated"], fb


def test_model_correction_is_an_order_of_magnitude_better(paper_runs):
    conv = np.array(paper_runs["conventional"].metrics["tracking_error_rms"])
    mc = np.array(paper_runs["model-correction"].metrics["tracking_error_rms"])
    ratio = conv / mc
    assert np.all(ratio >= 10), f"RMS tracking error conventional/model-correction = {ratio}"


def test_synthetic_velocity_is_the_best_estimate(paper_runs):
    """Figs. 4-5: the synthetic velocity has the smallest RMS error (docs/plant.md numbers)."""
    v = paper_runs["model-correction"].metrics["velocity_error_rms"]
    for name in ("raw", "filtered", "observed"):
        assert np.all(np.array(v["synthetic"]) < np.array(v[name])), (name, v)


# ---------------------------------------------------------------- divergence detection
@pytest.mark.parametrize(
    "overrides",
    [
        # raw velocity feedback with no torque limit to hide it: the ~330 Hz resonance behind the
        # tiny rotor inertia makes the loop unstable at once (docs/plant.md)
        {"controller.feedback": "raw", "plant.torque_limit": [1e4, 1e4]},
        # a stable loop with an absurdly low velocity bound: the move itself trips it
        {"sim.max_velocity": 0.5},
    ],
    ids=["raw-unlimited", "max-velocity"],
)
def test_divergence_stops_early_and_is_reported(overrides):
    run = simulate(sc.resolve(None, {**SHORT, **overrides}))
    m = run.metrics
    dt = 1 / 2000.0
    assert m["diverged"] is True
    assert m["diverged_at_s"] is not None and 0 < m["diverged_at_s"] < 0.7
    assert m["sim_time_s"] == pytest.approx(m["diverged_at_s"] - dt)
    assert len(run.timeseries) == round(m["diverged_at_s"] / dt)
    json.dumps(m, allow_nan=False)  # a diverged run is still a valid result
    if "sim.max_velocity" in overrides:
        logged = np.abs(run.timeseries[["dtheta_rotor.m1", "dtheta_rotor.m2"]].to_numpy())
        assert np.max(logged) <= 0.5  # every logged tick was within the bound


def test_estimators_rerun_offline_on_logged_encoder_data() -> None:
    """The logged encoder angles and v, replayed through the estimators, give the logged estimates."""
    scenario = sc.resolve({}, {"trajectory.duration_s": 0.3, "trajectory.settle_s": 0.05,
                            "trajectory.r_end": 0.4})  # fmt: skip
    frame = simulate(scenario).timeseries
    theta = frame[["theta_encoder.m1", "theta_encoder.m2"]].to_numpy()
    v = frame[["v.m1", "v.m2"]].to_numpy()
    v_prev = np.vstack([np.zeros((1, 2)), v[:-1]])
    offline = build_servo(scenario, build_robot(scenario, controller=True)).estimator.run(theta, v_prev)
    for name in ("raw", "filtered", "observed", "synthetic"):
        logged = frame[[f"velocity_{name}.m1", f"velocity_{name}.m2"]].to_numpy()
        np.testing.assert_allclose(getattr(offline, name), logged, rtol=0, atol=1e-12, err_msg=name)


def test_stop_on_saturation_ends_the_run_at_the_first_clipped_torque() -> None:
    scenario = sc.resolve({}, {"plant.torque_limit": [0.5, 0.5], "sim.stop_on_saturation": True})
    result = simulate(scenario)
    m, frame = result.metrics, result.timeseries
    assert m["saturated"] and not m["diverged"]
    first = frame.index[frame["saturated.m1"] | frame["saturated.m2"]][0]
    assert len(frame) == first + 1 and m["stopped_on_saturation_at_s"] == pytest.approx(frame["t"].iloc[-1])
    assert np.all(np.abs(frame[["tau.m1", "tau.m2"]].to_numpy()) <= 0.5 + 1e-12)
