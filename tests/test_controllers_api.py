"""Package contracts: no ddrobot/pinocchio, run == step, coefficients, parameter errors."""

import ast
import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

import controllers
from controllers import (
    DiscreteSystem,
    DisturbanceObserver,
    Gains,
    LowPassFilter,
    MotionController,
    NotchFilter,
    NumericalDerivative,
    ServoController,
    StateObserver,
    VelocityEstimator,
)

DT = 5e-4
ROOT = pathlib.Path(controllers.__file__).parent
RNG = np.random.default_rng(21)
N = 300
THETA = np.array([1.39, -1.39]) + np.cumsum(RNG.standard_normal((N, 2)) * 1e-4, axis=0)
SIGNAL = RNG.standard_normal((N, 2))


class Model:
    def mass_matrix(self, theta):
        return np.array([[2.0 + 0.1 * np.cos(theta[0] - theta[1]), 0.4], [0.4, 3.0]])

    def bias(self, theta, dtheta):
        return 0.05 * np.sin(theta[0] - theta[1]) * np.array([dtheta[1] ** 2, -(dtheta[0] ** 2)])


def blocks():
    observer = StateObserver(2 * np.pi * 40, 0.7, DT)
    lowpass = LowPassFilter([2 * np.pi * 20, 2 * np.pi * 25], 0.7, DT)
    notch = NotchFilter(2 * np.pi * 330, 2 * np.pi * 100, DT)
    dob = DisturbanceObserver(2 * np.pi * 5, DT)
    return {
        "observer": observer,
        "lowpass": lowpass,
        "notch": notch,
        "derivative": NumericalDerivative(DT),
        "dob": dob,
        "estimator": VelocityEstimator(observer, lowpass, "model-correction", notch),
        "motion": MotionController(Model(), Gains.from_bandwidth(50.0), dob, torque_limit=5.0),
    }


def test_import_pulls_in_neither_pinocchio_nor_ddrobot():
    code = "import controllers, sys; assert 'pinocchio' not in sys.modules and 'ddrobot' not in sys.modules"
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT.parent, capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr


def test_sources_import_only_numpy_scipy_and_the_standard_library():
    allowed = {
        "numpy",
        "scipy",
        "controllers",
        "__future__",
        "collections",
        "dataclasses",
        "functools",
        "typing",
    }
    for path in ROOT.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or "controllers"] if node.level == 0 else ["controllers"]
            else:
                continue
            assert {n.split(".")[0] for n in names} <= allowed, f"{path.name}: {names}"


@pytest.mark.parametrize("name", ["observer", "lowpass", "notch", "derivative", "dob", "estimator"])
def test_every_linear_block_exposes_exportable_coefficients(name):
    block = blocks()[name]
    assert isinstance(block.discrete, DiscreteSystem)
    assert block.discrete.dt == DT
    coef = json.loads(json.dumps(block.discrete.coefficients()))
    assert set(coef) == {"dt", "Ad", "Bd", "Cd", "Dd", "b", "a"}
    np.testing.assert_array_equal(np.array(coef["a"])[:, 0], 1.0)


def run_and_step(name):
    block = blocks()[name]
    if name in ("lowpass", "notch", "derivative"):
        args, state = (SIGNAL,), block.reset(SIGNAL[0])
    elif name in ("observer", "estimator"):
        args, state = (THETA, SIGNAL), block.reset(THETA[0])
    elif name == "dob":
        args, state = (SIGNAL, 10 * SIGNAL), block.reset(SIGNAL[0])
    else:
        args = (THETA, SIGNAL, THETA + 1e-3, SIGNAL, 10 * SIGNAL)
        state = block.reset(SIGNAL[0])
    offline = block.run(*args)
    online = [block.step(state, *(a[k] for a in args)) for k in range(N)]
    return offline, online


# ------------------------------------------------- the reference: the blocks' equations, written here
# From the docstrings' continuous transfer functions, discretized by scipy (cont2discrete, bilinear;
# pre-warping at w is the bilinear transform with the period 2 tan(wT/2)/w) and stepped one sample at
# a time by scipy's lfilter, each starting at rest under its first input. Nothing of controllers'
# discretization, interconnection or replay is used.
class _Tf:
    """One SISO transfer function num(s)/den(s) at the blocks' period, at rest under input ``u0``."""

    def __init__(self, num, den, u0: float = 0.0, warp: float | None = None) -> None:
        dt = DT if warp is None else 2 * np.tan(warp * DT / 2) / warp
        b, a, _ = signal.cont2discrete((num, den), dt, method="bilinear")
        self.b, self.a = np.atleast_2d(b)[0] / a[0], np.asarray(a) / a[0]
        self.z = signal.lfilter_zi(self.b, self.a) * u0

    def __call__(self, u: float) -> float:
        y, self.z = signal.lfilter(self.b, self.a, [u], zi=self.z)
        return float(y[0])


class _Motor:
    """The blocks of blocks() for one motor: eqs. (10), (11), the notch, the disturbance observer."""

    def __init__(self, motor: int, theta0: float, velocity0: float) -> None:
        wo, zo = 2 * np.pi * 40, 0.7
        wc, zc = 2 * np.pi * (20, 25)[motor], 0.7
        wn, width, wq = 2 * np.pi * 330, 2 * np.pi * 100, 2 * np.pi * 5
        # eq. (10) solved: x1 = ((2ζω s + ω²) θ + v) / den, x2 = (ω² s θ + (s + 2ζω) v) / den
        observer = [1.0, 2 * zo * wo, wo**2]
        self.x1 = (_Tf([2 * zo * wo, wo**2], observer, theta0), _Tf([1.0], observer))
        self.x2 = (_Tf([wo**2, 0.0], observer, theta0), _Tf([1.0, 2 * zo * wo], observer))
        self.lowpass = {k: _Tf([wc**2], [1.0, 2 * zc * wc, wc**2]) for k in ("raw", "correction", "notch")}
        self.lowpass_alone = _Tf([wc**2], [1.0, 2 * zc * wc, wc**2], theta0)  # the block on its own input
        self.notch = _Tf([1.0, 0.0, wn**2], [1.0, width, wn**2], warp=wn)
        self.notch_alone = _Tf([1.0, 0.0, wn**2], [1.0, width, wn**2], theta0, warp=wn)
        # d_hat = Q (s θ̇s - v_prev), Q = wq / (s + wq)
        self.dob = (_Tf([wq, 0.0], [1.0, wq], velocity0), _Tf([-wq], [1.0, wq]))
        self.previous = theta0


def _estimate(motors: list[_Motor], theta: np.ndarray, v_prev: np.ndarray) -> dict[str, np.ndarray]:
    out = {k: np.empty(len(motors)) for k in ("raw", "filtered", "angle", "observed", "synthetic", "notch")}
    for i, m in enumerate(motors):
        raw = (theta[i] - m.previous) / DT  # backward difference
        m.previous = theta[i]
        x2 = m.x2[0](theta[i]) + m.x2[1](v_prev[i])
        out["raw"][i], out["observed"][i] = raw, x2
        out["angle"][i] = m.x1[0](theta[i]) + m.x1[1](v_prev[i])
        out["filtered"][i] = m.lowpass["raw"](raw)
        out["synthetic"][i] = x2 + m.lowpass["correction"](raw - x2)  # x2 + F (raw - x2)
        out["notch"][i] = m.lowpass["notch"](m.notch(raw))
    return out


def _motion(motors, theta, dtheta_s, theta_r, dtheta_r, ddtheta_r, v_prev) -> dict[str, np.ndarray]:
    """Eqs. (8)-(9): τ = M v + h, v = θ̈r + kp (θr - θ) + kd (θ̇r - θ̇s) - d̂; clipped at 5 N m, v from τ."""
    kp, kd = 50.0**2, 2 * 50.0
    d_hat = np.array([m.dob[0](dtheta_s[i]) + m.dob[1](v_prev[i]) for i, m in enumerate(motors)])
    v = ddtheta_r + kp * (theta_r - theta) + kd * (dtheta_r - dtheta_s) - d_hat
    c, s = np.cos(theta[0] - theta[1]), np.sin(theta[0] - theta[1])
    mass = np.array([[2.0 + 0.1 * c, 0.4], [0.4, 3.0]])  # Model, above
    bias = 0.05 * s * np.array([dtheta_s[1] ** 2, -(dtheta_s[0] ** 2)])
    tau = mass @ v + bias
    saturated = np.abs(tau) > 5.0
    if saturated.any():
        tau = np.clip(tau, -5.0, 5.0)
        v = np.linalg.solve(mass, tau - bias)
    return {"tau": tau, "v": v, "d_hat": d_hat, "saturated": saturated}


def reference(name: str) -> dict[str, np.ndarray]:
    """What ``blocks()[name]`` must give on the inputs of run_and_step, sample by sample (N, n)."""
    rows = []
    if name in ("lowpass", "notch", "derivative", "dob"):
        motors = [_Motor(i, SIGNAL[0, i], SIGNAL[0, i]) for i in range(2)]
        for k in range(N):
            u, row = SIGNAL[k], {}
            row["derivative"] = (u - (SIGNAL[k - 1] if k else SIGNAL[0])) / DT
            row["lowpass"] = np.array([m.lowpass_alone(u[i]) for i, m in enumerate(motors)])
            row["notch"] = np.array([m.notch_alone(u[i]) for i, m in enumerate(motors)])
            row["dob"] = np.array([m.dob[0](u[i]) + m.dob[1](10 * u[i]) for i, m in enumerate(motors)])
            rows.append({"y": row[name]})
    elif name in ("observer", "estimator"):
        motors = [_Motor(i, THETA[0, i], 0.0) for i in range(2)]
        rows = [_estimate(motors, THETA[k], SIGNAL[k]) for k in range(N)]
    elif name == "motion":
        motors, v_prev = [_Motor(i, 0.0, SIGNAL[0, i]) for i in range(2)], np.zeros(2)
        for k in range(N):
            args = (THETA[k], SIGNAL[k], THETA[k] + 1e-3, SIGNAL[k], 10 * SIGNAL[k])
            rows.append(_motion(motors, *args, v_prev))
            v_prev = rows[-1]["v"]
    else:  # the servo: the estimators see the previous tick's v, the motion controller the synthetic velocity
        motors, v_prev = [_Motor(i, THETA[0, i], 0.0) for i in range(2)], np.zeros(2)
        for k in range(N):
            est = _estimate(motors, THETA[k], v_prev)
            out = _motion(motors, THETA[k], est["synthetic"], THETA[k] + 1e-3, SIGNAL[k], SIGNAL[k], v_prev)
            rows.append({**out, **{f"velocity.{key}": value for key, value in est.items()}})
            v_prev = out["v"]
    return {key: np.stack([r[key] for r in rows]) for key in rows[0]}


FIELDS = {  # the outputs of each block, as named in reference()
    "observer": {"angle": "angle", "velocity": "observed"},
    "lowpass": {"": "y"}, "notch": {"": "y"}, "derivative": {"": "y"}, "dob": {"": "y"},
    "estimator": {"raw": "raw", "filtered": "filtered", "observed": "observed", "synthetic": "synthetic",
                  "notch": "notch", "feedback": "synthetic"},
    "motion": {"tau": "tau", "v": "v", "d_hat": "d_hat", "saturated": "saturated"},
}  # fmt: skip


@pytest.mark.parametrize("name", ["observer", "lowpass", "notch", "derivative", "dob", "estimator", "motion"])
def test_offline_run_equals_stepping_and_the_reference(name):
    """``run`` on logged arrays and ``step`` tick by tick give the same outputs (bit for bit), and
    these are the block's equations evaluated independently (reference(), above)."""
    offline, online = run_and_step(name)
    expected = reference(name)
    for field, key in FIELDS[name].items():
        if field:
            ran = np.asarray(getattr(offline, field))
            stepped = np.stack([getattr(o, field) for o in online])
        else:
            ran, stepped = np.asarray(offline), np.stack(online)
        np.testing.assert_array_equal(ran, stepped, err_msg=field)
        want = expected[key]
        assert np.abs(want).max() > 1e-3, (field, "a trivial signal checks nothing")
        if want.dtype == bool:
            np.testing.assert_array_equal(ran, want, err_msg=field)
        else:
            np.testing.assert_allclose(ran, want, rtol=1e-9, atol=1e-9 * np.abs(want).max(), err_msg=field)
    if name == "motion":
        assert expected["saturated"].any() and not expected["saturated"].all()


def test_servo_run_equals_stepping_and_the_reference():
    """The servo tick (estimators on the previous tick's v, then the motion controller on the
    synthetic velocity): ``run`` = ``step``, and both the reference() loop written here."""
    b = blocks()
    servo = ServoController(b["estimator"], b["motion"])
    ref = THETA + 1e-3
    offline = servo.run(THETA, ref, SIGNAL, SIGNAL)
    expected = reference("servo")
    state = servo.reset(THETA[0])
    for k in range(N):
        out = servo.step(state, THETA[k], ref[k], SIGNAL[k], SIGNAL[k])
        np.testing.assert_array_equal(offline.tau[k], out.tau)
        np.testing.assert_array_equal(offline.velocity.synthetic[k], out.velocity.synthetic)
    for field in ("tau", "v", "d_hat"):
        want = expected[field]
        np.testing.assert_allclose(getattr(offline, field), want, rtol=1e-9, atol=1e-9 * np.abs(want).max(),
                                   err_msg=field)  # fmt: skip
    np.testing.assert_array_equal(offline.saturated, expected["saturated"])
    for field in ("raw", "filtered", "observed", "synthetic", "notch", "feedback"):
        want = expected["velocity." + ("synthetic" if field == "feedback" else field)]
        np.testing.assert_allclose(getattr(offline.velocity, field), want, rtol=1e-9,
                                   atol=1e-9 * np.abs(want).max(), err_msg=field)  # fmt: skip
    assert offline.saturated.any() and not offline.saturated.all()
    assert np.abs(offline.d_hat).max() > 1e-3  # the disturbance observer acts


def test_blocks_are_immutable_and_states_independent():
    observer = blocks()["observer"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        observer.omega = 1.0
    a, b = observer.reset([0.0, 0.0]), observer.reset([0.0, 0.0])
    observer.step(a, np.ones(2), np.zeros(2))
    assert np.abs(a.x).max() > 0 and np.abs(b.x).max() == 0


BAD = [
    (lambda: StateObserver(-1.0, 0.7, DT), r"StateObserver: omega must be > 0 rad/s.*got -1.0"),
    (lambda: StateObserver(10.0, 0.0, DT), r"StateObserver: zeta must be > 0 .*got 0.0"),
    (lambda: StateObserver(10.0, 0.7, 0.0), r"StateObserver: dt must be .* > 0 s, got 0.0"),
    (lambda: LowPassFilter(10.0, -0.7, DT), r"LowPassFilter: zeta must be > 0.*got -0.7"),
    (lambda: LowPassFilter([10.0, np.nan], 0.7, DT), r"LowPassFilter: omega must be > 0.*nan"),
    (
        lambda: LowPassFilter([1.0, 2.0], [0.7, 0.7, 0.7], DT),
        r"LowPassFilter: per-motor parameters .*omega: \(2,\), zeta: \(3,\)",
    ),
    (lambda: NotchFilter(1e4, 100.0, DT), r"NotchFilter: center must be > 0 and < 6283.19 rad/s"),
    (lambda: NotchFilter(1e3, 0.0, DT), r"NotchFilter: width must be > 0 rad/s.*got 0.0"),
    (lambda: NumericalDerivative(-DT), r"NumericalDerivative: dt must be .*got -0.0005"),
    (lambda: DisturbanceObserver(-5.0, DT), r"DisturbanceObserver: bandwidth must be >= 0.*-5.0"),
    (lambda: Gains.from_bandwidth(-1.0), r"Gains: omega_n must be > 0 rad/s.*got -1.0"),
    (lambda: Gains.from_bandwidth(1.0, 0.0), r"Gains: zeta must be > 0.*got 0.0"),
    (lambda: Gains(-1.0, 1.0), r"Gains: kp must be >= 0 1/s².*got -1.0"),
    (
        lambda: VelocityEstimator(StateObserver(1.0, 1.0, DT), LowPassFilter(1.0, 1.0, DT), "fast"),
        r"feedback must be one of raw, conventional, observer, model-correction, notch, got 'fast'",
    ),
]


@pytest.mark.parametrize(("make", "message"), BAD)
def test_bad_parameters_name_field_value_and_allowed_range(make, message):
    with pytest.raises(ValueError, match=message):
        make()
