"""Package contracts: no ddrobot/pinocchio, run == step, coefficients, parameter errors."""

import ast
import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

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


@pytest.mark.parametrize("name", ["observer", "lowpass", "notch", "derivative", "dob", "estimator", "motion"])
def test_offline_run_equals_stepping(name):
    offline, online = run_and_step(name)
    if isinstance(offline, tuple):
        for field, column in zip(offline._fields, zip(*online, strict=True), strict=True):
            np.testing.assert_array_equal(getattr(offline, field), np.stack(column), field)
    else:
        np.testing.assert_array_equal(offline, np.stack(online))


def test_servo_run_equals_stepping():
    b = blocks()
    servo = ServoController(b["estimator"], b["motion"])
    ref = THETA + 1e-3
    offline = servo.run(THETA, ref, SIGNAL, SIGNAL)
    state = servo.reset(THETA[0])
    for k in range(N):
        out = servo.step(state, THETA[k], ref[k], SIGNAL[k], SIGNAL[k])
        np.testing.assert_array_equal(offline.tau[k], out.tau)
        np.testing.assert_array_equal(offline.velocity.synthetic[k], out.velocity.synthetic)
    assert offline.saturated.any() and not offline.saturated.all()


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
