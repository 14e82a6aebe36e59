"""The study choices a servo engineer reviews (issue 19): compliance feedforward, springs that
belong to the drive, the distal reading of the interfering mode, the observer aligned with the
computation delay.

References: the quasi-static twist K⁻¹ M_link θ̈ of a spring under acceleration (closed form, from
the plant's own springs and Pinocchio's mass matrix); the generalized eigenproblem of a fixed
spring and a heavier link (scipy); an observer stepped here on a double integrator whose torque
arrives d ticks late (exact zero-order-hold discretization written in the test).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controllers import (
    ComplianceFeedforward,
    Gains,
    LowPassFilter,
    MotionController,
    ServoController,
    StateObserver,
    VelocityEstimator,
)
from ddrobot import scenario as sc
from ddrobot.kinematics import MID_STROKE_RADIUS
from ddrobot.simulation import build_feedforward, build_plant, build_robot, simulate

HZ = 2 * np.pi
IDEAL = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0}
# the controller knows the plant exactly: its compliance estimate is then the truth
EXACT_MODEL = {"controller.model.mass_scale": 1.0, "controller.model.payload_mass": 0.058,
               "controller.model.payload_inertia": 0.29e-3}  # fmt: skip
# an s-curve radial move: constant radial acceleration while the jerk is zero
# around mid-stroke, where the model's compliance is set
S_CURVE = {"trajectory.profile": "s-curve", "trajectory.r_start": 0.38, "trajectory.r_end": 0.52,
           "trajectory.v_max": 0.3, "trajectory.a_max": 2.0, "trajectory.j_max": 80.0,
           "trajectory.settle_s": 0.2}  # fmt: skip
QUIET = {"plant.friction.coulomb": [0.0, 0.0], "plant.friction.viscous": [0.0, 0.0],
         "plant.ripple.amplitude": [0.0, 0.0]}  # fmt: skip


# ------------------------------------------------------------------ compliance feedforward
def test_model_compliance_is_the_springs_quasi_static_twist():
    s = sc.resolve(None, {**EXACT_MODEL, "controller.feedforward.from_model": True})
    plant = build_plant(s)
    theta = plant.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    # K (θ_rotor − θ_link) = M_link θ̈ for a rigid motion at rest: the twist per unit acceleration
    expected = np.linalg.solve(np.diag(plant.flex.stiffness), plant.link_model.mass_matrix(theta))
    got = build_feedforward(s, build_robot(s, controller=True)).compliance
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert np.all(np.abs(np.diag(got)) > 1e-5)  # s²: tens of µrad per rad/s², not nothing


def test_feedforward_cancels_the_static_twist_of_a_constant_acceleration_move():
    base = {**IDEAL, **QUIET, **EXACT_MODEL, **S_CURVE, "controller.feedback": "model-correction"}
    off = simulate(sc.resolve(None, base)).timeseries
    on = simulate(sc.resolve(None, {**base, "controller.feedforward.from_model": True})).timeseries
    s = sc.resolve(None, base)
    plant = build_plant(s)
    t = off["t"].to_numpy()
    cols = lambda f, name: f[[f"{name}.m1", f"{name}.m2"]].to_numpy()  # noqa: E731
    acc = cols(off, "ddtheta_ref")
    # the constant-acceleration segment of the s-curve (|jerk| = 0), away from its ends
    ramp = float(s["trajectory"]["a_max"] / s["trajectory"]["j_max"])
    window = (t > ramp + 0.03) & (t < 0.15 - ramp)  # the acceleration lasts v_max / a_max = 0.15 s
    twist = np.array([
        np.linalg.solve(np.diag(plant.flex.stiffness), plant.link_model.mass_matrix(th) @ a)
        for th, a in zip(cols(off, "theta_ref")[window], acc[window], strict=True)
    ])  # the closed form K⁻¹ M_link(θ) θ̈ along the move
    lag_off = cols(off, "theta_ref")[window] - cols(off, "theta_link")[window]
    lag_on = cols(on, "theta_ref")[window] - cols(on, "theta_link")[window]
    rotor_lead = cols(on, "theta_ref_rotor")[window] - cols(on, "theta_ref")[window]
    mid = plant.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)  # where the model's C is set
    lead = acc[window] @ np.linalg.solve(np.diag(plant.flex.stiffness), plant.link_model.mass_matrix(mid)).T
    assert np.max(np.abs(twist)) > 5e-5  # rad: a real twist, larger than the loop's own error
    np.testing.assert_allclose(rotor_lead, lead, rtol=1e-6, atol=1e-9)  # the rotor leads by it
    # the 22 Hz mode rings about the quasi-static twist (2 % damping): compare averages over the
    # window (1.5 of its periods). Without the feedforward the link lags by the twist (plus the
    # encoder loop's small error) ...
    np.testing.assert_allclose(lag_off.mean(axis=0), twist.mean(axis=0), rtol=0.2)
    # ... with it the first-order twist is gone: what is left is an order of magnitude smaller
    assert np.all(np.abs(lag_on.mean(axis=0)) < 0.1 * np.abs(twist.mean(axis=0)))


def test_feedforward_block_leads_by_c_times_the_acceleration_and_differentiates_it():
    dt = 5e-4
    t = np.arange(200) * dt
    theta = np.column_stack([np.sin(3 * t), t**3])
    dtheta = np.column_stack([3 * np.cos(3 * t), 3 * t**2])
    ddtheta = np.column_stack([-9 * np.sin(3 * t), 6 * t])
    c = np.array([[4e-5, -1e-5], [-2e-5, 5e-5]])
    th, dth, ddth = ComplianceFeedforward(c).rotor_reference(theta, dtheta, ddtheta, dt)
    jerk = np.column_stack([-27 * np.cos(3 * t), 6 + 0 * t])
    snap = np.column_stack([81 * np.sin(3 * t), 0 * t])
    inner = slice(2, -2)  # central differences are second order inside the grid
    np.testing.assert_allclose(th, theta + ddtheta @ c.T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dth[inner], (dtheta + jerk @ c.T)[inner], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ddth[inner], (ddtheta + snap @ c.T)[inner], rtol=0, atol=1e-8)
    same = ComplianceFeedforward([0.0, 0.0]).rotor_reference(theta, dtheta, ddtheta, dt)
    assert all(a is b for a, b in zip(same, (theta, dtheta, ddtheta), strict=True))


# ------------------------------------------------------------------ the spring is the drive's
@pytest.mark.parametrize("reading", ["drive", "distal"])
def test_a_payload_lowers_the_mode_as_the_fixed_spring_predicts(reading):
    nominal = build_plant(sc.resolve(None, {"plant.flex.reading": reading}))
    heavy_s = sc.resolve(None, {"plant.flex.reading": reading, "plant.payload.mass": 1.0,
                                "plant.payload.inertia": 5e-3})  # fmt: skip
    heavy = build_plant(heavy_s)
    np.testing.assert_array_equal(heavy.flex.stiffness, nominal.flex.stiffness)  # the same spring
    theta = nominal.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    # √(K/J): the generalized eigenproblem of the fixed spring against the heavier link side, the
    # link side rebuilt here from the whole arm (Pinocchio) minus the encoder side
    whole = build_robot(heavy_s, controller=False).mass_matrix(theta)
    encoder_side = heavy.rotor_mass(theta)
    link = whole - encoder_side
    k = np.diag(heavy.flex.stiffness)
    locked = np.sqrt(scipy.linalg.eigh(k, link, eigvals_only=True)) / HZ
    stiff = np.block([[k, -k], [-k, k]])
    free = np.sqrt(np.sort(np.abs(scipy.linalg.eigh(stiff, scipy.linalg.block_diag(encoder_side, link),
                                                    eigvals_only=True)))[2:]) / HZ  # fmt: skip
    got = heavy.natural_frequencies(theta)
    np.testing.assert_allclose(got["locked_rotor"], locked, rtol=1e-9)
    np.testing.assert_allclose(got["free"], free, rtol=1e-9)
    set_mode = "locked_rotor" if reading == "drive" else "free"
    assert nominal.natural_frequencies(theta)[set_mode][0] == pytest.approx(22.0, rel=1e-9)
    assert got[set_mode][0] < 21.0  # a heavier payload lowers the interfering mode


def test_distal_split_adds_up_to_the_whole_arm():
    plant = build_plant(sc.resolve(None, {"plant.flex.reading": "distal"}))
    rng = np.random.default_rng(3)
    for _ in range(3):
        theta, dtheta = rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
        m_r, h_r = plant.rotor_model.dynamics(theta, dtheta)
        m_l, h_l = plant.link_model.dynamics(theta, dtheta)
        m, h = plant.model.dynamics(theta, dtheta)
        np.testing.assert_allclose(m_r + m_l, m, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(h_r + h_l, h, rtol=1e-12, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(m_l) > 0)  # the wafer and the blade share: a real body


# ------------------------------------------------------------------ observer and delay
class _Inertia:
    """A constant diagonal inertia (kg m²), no bias: a double integrator per motor."""

    def __init__(self, j: np.ndarray) -> None:
        self.j = j

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        return np.diag(self.j)

    def bias(self, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        return np.zeros(len(theta))


def _delayed_double_integrator(delay: int, ticks: int = 1600) -> dict[str, np.ndarray]:
    """ServoController (exact model) on J θ̈ = τ[k − delay], discretized exactly (ZOH)."""
    dt, j = 5e-4, np.array([0.3, 0.2])
    observer = StateObserver(HZ * 40, 0.7, dt)
    estimator = VelocityEstimator(observer, LowPassFilter(HZ * 20, 0.7, dt), "observer")
    motion = MotionController(_Inertia(j), Gains.from_bandwidth(HZ * 4.0))
    servo = ServoController(estimator, motion, delay_samples=delay)
    state = servo.reset(np.zeros(2))
    x, w = np.zeros(2), np.zeros(2)
    queue = [np.zeros(2)] * delay
    log = {k: np.zeros((ticks, 2)) for k in ("theta", "v", "observed", "true")}
    for k in range(ticks):
        ref = 0.1 * np.array([1.0, -1.0]) * min(k * dt / 0.2, 1.0)
        out = servo.step(state, x, ref, np.zeros(2), np.zeros(2))
        queue.append(out.tau)
        tau = queue.pop(0)
        log["theta"][k], log["v"][k], log["observed"][k], log["true"][k] = x, out.v, out.velocity.observed, w
        a = tau / j  # exact over the period: the torque is held
        x, w = x + w * dt + 0.5 * a * dt**2, w + a * dt
    return log


@pytest.mark.parametrize("delay", [1, 3])
def test_delayed_observer_is_the_undelayed_one_fed_the_torque_the_plant_received(delay):
    log = _delayed_double_integrator(delay)
    observer = StateObserver(HZ * 40, 0.7, 5e-4)
    shift = delay + 1  # the v of the torque that acted over the last period
    applied = np.vstack([np.zeros((shift, 2)), log["v"][:-shift]])
    undelayed = observer.run(log["theta"], applied).velocity
    np.testing.assert_allclose(log["observed"], undelayed, rtol=0, atol=1e-12)
    # on the exact model the aligned observer follows the true velocity (to its bilinear
    # discretization); fed the v of the previous tick instead (a drive that ignores its delay) it
    # leads it by the delay and errs many times more
    ramp = slice(150, 400)  # the reference ramp, after the observer's start-up transient
    aligned = np.max(np.abs(log["observed"] - log["true"])[ramp])
    stale = observer.run(log["theta"], np.vstack([np.zeros((1, 2)), log["v"][:-1]])).velocity
    assert aligned < 2e-3 * np.max(np.abs(log["true"]))
    assert np.max(np.abs(stale - log["observed"])) > 1e-6  # the alignment changes the estimate
    if delay >= 3:  # and the stale input errs more than the bilinear observer's own error
        assert np.max(np.abs(stale - log["true"])[ramp]) > 3 * aligned


def test_delay_has_an_effect_on_the_double_integrator():
    delayed, prompt = _delayed_double_integrator(3), _delayed_double_integrator(0)
    assert np.max(np.abs(delayed["theta"] - prompt["theta"])) > 1e-4


# ------------------------------------------------------------------ feedforward in the analysis
RIGID_BODY_LOOP = {**EXACT_MODEL, "plant.friction.viscous": [0.0, 0.0], "controller.dob.bandwidth_hz": 0.0,
                   "controller.feedback": "observer"}  # fmt: skip


def test_analysis_tracking_error_is_the_twist_and_the_feedforward_removes_it():
    from ddrobot.analysis import linear_system, tracking_response

    freqs = np.array([0.05, 0.1])
    off = linear_system(sc.resolve(None, RIGID_BODY_LOOP))
    on = linear_system(sc.resolve(None, {**RIGID_BODY_LOOP, "controller.feedforward.from_model": True}))
    plant = build_plant(sc.resolve(None, RIGID_BODY_LOOP))
    theta = plant.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    twist = np.linalg.solve(np.diag(plant.flex.stiffness), plant.link_model.mass_matrix(theta))  # s²
    w2 = (HZ * freqs) ** 2
    # exact model, no friction, no DOB: at low frequency the link lags by the twist ω² K⁻¹ M_link θr
    e_off = np.abs(tracking_response(off, freqs)["link"])  # (F, error motor, reference motor)
    np.testing.assert_allclose(e_off, w2[:, None, None] * np.abs(twist)[None], rtol=0.01)
    e_on = np.abs(tracking_response(on, freqs)["link"])
    assert np.all(e_on < 1e-3 * e_off)  # the feedforward removes it to first order


def test_analysis_tracking_error_matches_the_loop_stepped_in_time():
    from ddrobot.analysis import linear_system, tracking_response

    loop = linear_system(sc.resolve(None, {"controller.feedforward.from_model": True}))
    f, dt = 3.0, loop.dt
    k = np.arange(int(4.0 / dt))
    w = HZ * f
    theta = np.column_stack([np.sin(w * k * dt), 0 * k])
    dtheta = np.column_stack([w * np.cos(w * k * dt), 0 * k])
    ddtheta = -(w**2) * theta
    rotor = ComplianceFeedforward(loop.feedforward).rotor_reference(theta, dtheta, ddtheta, dt)
    v_ref = rotor[2] + loop.kp * rotor[0] + loop.kd * rotor[1]  # the acceleration the reference adds to v
    x = np.zeros(len(loop.a))
    link = np.empty((len(k), 2))
    for i in k:
        link[i] = x[loop.link]
        x = loop.closed @ x + loop.v_input @ v_ref[i]
    tail = k * dt > 2.0  # the transient has decayed
    basis = np.column_stack([np.sin(w * k * dt), np.cos(w * k * dt)])[tail]
    (s1, c1), *_ = np.linalg.lstsq(basis, (theta[:, 0] - link[:, 0])[tail], rcond=None)
    expected = tracking_response(loop, np.array([f]))["link"][0, 0, 0]
    assert abs(s1 + 1j * c1 - expected) < 2e-3 * abs(expected)  # sin → Im of e^{jωt}: phasor (s + j c)
    no_ff = tracking_response(loop, np.array([f]), compliance=np.zeros((2, 2)))["link"][0, 0, 0]
    assert abs(no_ff - expected) > 0.1 * abs(expected)  # the feedforward matters at 3 Hz


def test_distal_mode_rings_at_22_hz_in_the_encoder_signal():
    from scipy.integrate import solve_ivp

    s = sc.resolve(None, {"plant.flex.reading": "distal", "plant.flex.damping": 0.0, **QUIET})
    plant = build_plant(s)
    theta = plant.model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    y0 = plant.initial_state(theta)
    y0[2:4] += np.array([1e-4, -1e-4])  # twist the distal spring, let go with the motors off
    t = np.arange(0, 2.0, 2.5e-4)
    sol = solve_ivp(lambda tt, y: plant.rhs(tt, y, np.zeros(2)), (0, t[-1]), y0, t_eval=t,
                    method="DOP853", rtol=1e-10, atol=1e-13)  # fmt: skip
    encoder = sol.y[0] - sol.y[0].mean()  # motor 1's rotor angle: what its encoder reads
    spectrum = np.abs(np.fft.rfft(encoder * np.hanning(len(t)), 16 * len(t)))
    freq = np.fft.rfftfreq(16 * len(t), t[1] - t[0])
    band = (freq > 5) & (freq < 100)
    peak = freq[band][np.argmax(spectrum[band])]
    modes = plant.natural_frequencies(theta)["free"]
    assert peak == pytest.approx(modes[0], abs=0.05)  # Hz: the 22 Hz free mode, a resonance the encoder sees
    assert modes[0] == pytest.approx(22.0, rel=1e-9)
    assert np.max(np.abs(encoder)) > 1e-6  # rad: the encoder moves (at the drive reading it would not)


# ------------------------------------------------------------------ the four combinations
def test_every_combination_is_reached_from_any_base():
    from ddrobot.reproduce import STUDY_TUNINGS, combination_of, study_base

    for start in ({}, {"controller.feedforward.compliance_s2": 3e-5, "plant.flex.reading": "distal"}):
        base = sc.resolve(None, start)
        for protocol, reading in STUDY_TUNINGS:
            scenario = study_base(base, protocol, reading)
            assert combination_of(scenario) == (protocol, reading)
            assert scenario["controller"]["feedforward"]["reading"] == reading  # the model reads it too


def test_the_study_headline_follows_the_numbers():
    from ddrobot.claims import study_headline

    def study(rms: float, robust_ratio: float) -> dict:
        claim = {"rms": [rms, rms], "peak": [rms, rms], "holds": rms >= 10, "peak_holds": rms >= 5}
        wafer = {"rms": rms, "peak": rms, "holds": rms >= 10, "peak_holds": rms >= 5}
        robust = {"ratio": robust_ratio, "best_other": "notch",
                  "variants": {"model-correction": {}, "notch": {}}}  # fmt: skip
        cases = [{"model-correction": 1.0, "notch": 2.0}, {"model-correction": 3.0, "notch": 2.0}]
        return {"claims": {"tracking_improvement": claim, "tracking_improvement_wafer": wafer},
                "robust_tuning": robust, "robust_cases": cases}  # fmt: skip

    lines = study_headline({"paper/drive": study(20.0, 0.5), "engineer/distal": study(3.0, 2.0)})
    assert "at the rotor under paper/drive;" in lines[0] and "at the wafer under paper/drive" in lines[0]
    assert "paper/drive 20×, engineer/distal 3×" in lines[1]
    assert "paper/drive: model correction 2× worse than notch" in lines[-1]
    assert "engineer/distal: model correction 2× better than notch" in lines[-1]
    assert "lowest in 1 of 2 cases" in lines[-1]
