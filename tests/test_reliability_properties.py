"""Property-based tests (hypothesis) of the scenario parser and the controller blocks.

Scenario: every value inside a key's stated range (``ddrobot.ranges.RANGES``) is accepted and kept;
every value outside it is an InputError naming the key; any value at all for any key is a scenario
or an InputError, never another exception. Blocks: any stable parameter set gives unity DC gain and
a bounded step response; any other parameter set is a ValueError, never a crash or NaN coefficients.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pytest
from ci_tools import unavailable

try:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
except ModuleNotFoundError:  # a dev dependency: under CI its absence fails the run
    unavailable("hypothesis is not installed (pip install -e '.[dev]')", module_level=True)

from controllers import (  # noqa: E402
    DisturbanceObserver,
    Gains,
    LowPassFilter,
    NotchFilter,
    StateObserver,
    VelocityEstimator,
)
from ddrobot import ranges  # noqa: E402
from ddrobot import scenario as sc  # noqa: E402
from ddrobot.errors import InputError  # noqa: E402

SETTINGS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
RATE = sc.DEFAULTS["controller"]["rate_hz"]
# Keys whose admissible values depend on other keys (checked by their own tests) or on the
# trajectory's kind (the trajectory builder checks those).
DEPENDENT = {"robot.rotor_inertia", "plant.payload.inertia", "controller.model.payload_inertia",
             "sensor.noise_counts", "plant.flex.stiffness"}  # fmt: skip
SIMPLE = sorted(k for k in ranges.RANGES if not k.startswith("trajectory.") and k not in DEPENDENT)


def _leaf_keys(table: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k, v in table.items():
        out += _leaf_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"]
    return out


ALL_KEYS = _leaf_keys(sc.DEFAULTS) + [f"trajectory.{k}" for k in sc.RADIAL_DEFAULTS]


def _default(key: str) -> Any:
    if key in _leaf_keys(sc.DEFAULTS):
        return sc.get(sc.DEFAULTS, key)
    return sc.RADIAL_DEFAULTS[key.split(".")[1]]


def _range(key: str) -> ranges.Range:
    return ranges.allowed(key, {"controller": {"rate_hz": RATE}})


def _inside(key: str) -> st.SearchStrategy[Any]:
    """Values inside the stated range of ``key`` (scalars or, for per-motor keys, two values)."""
    rng = _range(key)
    if rng.whole:
        high = None if rng.high is None else int(rng.high)
        return st.integers(min_value=int(rng.low or 0), max_value=high if high is not None else 2**62)
    low = -1e12 if rng.low is None else rng.low
    high = 1e12 if rng.high is None else rng.high
    number = st.floats(low, high, exclude_min=rng.low is not None and rng.low_open,
                       exclude_max=rng.high is not None and rng.high_open, allow_nan=False)  # fmt: skip
    if key == "controller.rate_hz":  # the other defaults must stay below its Nyquist frequency and
        number = st.floats(700.0, 5e5)  # the default run within 10^6 servo periods
    if isinstance(_default(key), list):
        return st.one_of(number, st.lists(number, min_size=2, max_size=2))
    return number


def _outside(key: str) -> st.SearchStrategy[Any]:
    """Values outside the stated range of ``key``: beyond a bound, not finite, or not whole."""
    rng = _range(key)
    options = [st.sampled_from([math.nan, math.inf, -math.inf])]
    if rng.low is not None:
        options.append(st.floats(max_value=rng.low, exclude_max=not rng.low_open, allow_nan=False,
                                 allow_infinity=False, min_value=-1e300))  # fmt: skip
    if rng.high is not None:
        options.append(st.floats(min_value=rng.high, exclude_min=not rng.high_open, allow_nan=False,
                                 allow_infinity=False, max_value=1e300))  # fmt: skip
    if rng.whole:
        options.append(st.floats(0.01, 0.99).map(lambda f: 3 + f))
    value = st.one_of(options)
    if rng.whole:  # a whole-number key given a whole float outside its range is an int to TOML
        value = value.map(lambda v: int(v) if math.isfinite(v) and v == int(v) and abs(v) < 2**62 else v)
    if isinstance(_default(key), list):
        return st.one_of(value, value.map(lambda v: [1.0, v]))
    return value


@SETTINGS
@given(st.data())
def test_values_inside_their_ranges_are_accepted_and_kept(data: st.DataObject) -> None:
    keys = data.draw(st.lists(st.sampled_from(SIMPLE), min_size=1, max_size=6, unique=True))
    if "controller.rate_hz" in keys:  # the Nyquist-bounded keys are drawn at the default rate
        keys = [k for k in keys if k not in ranges.BELOW_NYQUIST]
    overrides = {k: data.draw(_inside(k), label=k) for k in keys}
    for mass, inertia in (("plant.payload.mass", "plant.payload.inertia"),
                          ("controller.model.payload_mass", "controller.model.payload_inertia")):  # fmt: skip
        if overrides.get(mass, 0) > 0:  # a payload with mass has inertia
            overrides[inertia] = data.draw(st.floats(1e-9, 1.0), label=inertia)
    if overrides.get("sensor.counts_per_rev") == 0:  # an ideal encoder has no noise in counts
        overrides["sensor.noise_counts"] = 0.0
    scenario = sc.resolve({}, overrides)
    for key, value in overrides.items():
        got = sc.get(scenario, key)
        expected = [float(value)] * 2 if isinstance(got, list) and not isinstance(value, list) else value
        assert got == expected


@SETTINGS
@given(st.data())
def test_values_outside_their_ranges_are_refused_naming_the_key(data: st.DataObject) -> None:
    key = data.draw(st.sampled_from(SIMPLE + ["controller.rate_hz"]))
    value = data.draw(_outside(key), label=key)
    with pytest.raises(InputError) as err:
        sc.resolve({}, {key: value})
    message = str(err.value)
    # rate_hz outside its range may show as the run length it implies
    assert message.startswith(f"{key}:") or key == "controller.rate_hz", message
    assert "is not allowed" in message or "has 2 values" in message or "whole number" in message, message


JUNK = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.lists(st.text(max_size=3), max_size=3),
    st.dictionaries(st.sampled_from(["a", "kind", "r_end"]), st.integers(), max_size=2),
)


@SETTINGS
@given(st.sampled_from(ALL_KEYS + ["plant.nonsense", "trajectory.sequence", "sim", "x.y.z"]), JUNK)
def test_any_value_is_a_scenario_or_an_input_error(key: str, value: Any) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            scenario = sc.resolve({}, {key: value})
        except InputError as exc:
            assert str(exc) and "\n" not in str(exc)
            return
    assert set(scenario) == set(sc.DEFAULTS)


@SETTINGS
@given(st.sampled_from(ALL_KEYS), st.text(max_size=20))
def test_any_set_text_is_a_scenario_or_an_input_error(key: str, text: str) -> None:
    try:
        sc.resolve({}, [f"{key}={text}"])
    except InputError as exc:
        assert "\n" not in str(exc)


def test_every_numeric_key_has_a_stated_range() -> None:
    """Every number (or list of numbers) in DEFAULTS and the radial move has a range."""
    names = {"robot.locked_joints"}  # a list of joint names
    numeric = [k for k in ALL_KEYS if not isinstance(_default(k), bool | str) and k not in names]
    unranged = [k for k in numeric if k not in ranges.RANGES and k not in ranges.RADII]
    assert unranged == []


def test_the_scenario_file_states_every_range() -> None:
    """Each key of the paper's scenario file has a comment with its unit and range ("0 = off" too)."""
    comments: dict[str, str] = {}
    section, last = "", None
    for line in sc.PAPER_SCENARIO.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            section, last = stripped[1 : stripped.index("]")], None
        elif "=" in line.split("#")[0]:
            last = f"{section}.{line.split('=')[0].strip()}"
            comments[last] = line.split("#", 1)[1] if "#" in line else ""
        elif stripped.startswith("#") and last is not None:
            comments[last] += " " + stripped[1:]
    for key, rng in ranges.RANGES.items():
        if key not in comments:
            assert key.startswith("trajectory."), key  # kind-specific keys the file does not use
            continue
        text = comments[key]
        assert any(tok in text for tok in (">", "≥", "<", "finite", "whole number", "any")), (key, text)
        if rng.unit and rng.unit.split()[0] in ("Hz", "s", "kg", "m", "rad/s", "rad", "N"):
            assert rng.unit.split()[0] in text, (key, text)
        if "0 = off" in rng.note:
            assert "0 = off" in text, (key, text)
        if key in ranges.BELOW_NYQUIST:
            assert "Nyquist" in text, (key, text)


# ------------------------------------------------------------------------------------------- blocks
DTS = st.floats(1e-5, 1e-1)
FRACTION = st.floats(1e-3, 0.95)  # of the Nyquist frequency pi / dt
ZETA = st.floats(0.05, 20.0)


def _spectral_radius(block: Any) -> float:
    return float(max(np.max(np.abs(np.linalg.eigvals(a))) for a in block.discrete.Ad))


def _step(block: Any, inputs: int, which: int, n: int = 3000) -> np.ndarray:
    """Outputs (n, ny) for a unit step on input ``which`` from rest."""
    state = block.discrete.equilibrium(*([0.0] * inputs))
    u = [np.zeros(1)] * inputs
    u[which] = np.ones(1)
    return np.array([block.discrete.step(state, *u)[0] for _ in range(n)])


@SETTINGS
@given(DTS, FRACTION, ZETA, st.booleans())
def test_low_pass_unity_dc_gain_and_bounded_step(
    dt: float, fraction: float, zeta: float, prewarp: bool
) -> None:
    lp = LowPassFilter(fraction * np.pi / dt, zeta, dt, prewarp=prewarp)
    assert _spectral_radius(lp) < 1
    assert abs(lp.discrete.frequency_response([0.0])[0, 0, 0, 0] - 1) < 1e-6
    y = _step(lp, 1, 0)
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 2.5


@SETTINGS
@given(DTS, FRACTION, ZETA)
def test_observer_unity_dc_gain_and_bounded_step(dt: float, fraction: float, zeta: float) -> None:
    omega = fraction * np.pi / dt
    obs = StateObserver(omega, zeta, dt)
    assert _spectral_radius(obs) < 1
    h = obs.discrete.frequency_response([0.0])[0, :, :, 0]  # outputs x1, x2 by inputs theta, v
    assert abs(h[0, 0] - 1) < 1e-6 and abs(h[1, 0]) < 1e-6 * omega  # x1 follows theta, x2 -> 0
    y = _step(obs, 2, 0)
    assert np.all(np.isfinite(y))
    assert np.max(np.abs(y[:, 0])) < 4 and np.max(np.abs(y[:, 1])) < 4 * omega


@SETTINGS
@given(DTS, FRACTION)
def test_disturbance_observer_unity_dc_gain_and_bounded_step(dt: float, fraction: float) -> None:
    dob = DisturbanceObserver(fraction * np.pi / dt, dt)
    assert _spectral_radius(dob) < 1
    h = dob.discrete.frequency_response([0.0])[0, 0, :, 0]  # d_hat by inputs velocity, v_prev
    assert abs(h[1] + 1) < 1e-6 and abs(h[0]) < 1e-6  # d_hat = -v_prev at DC
    y = _step(dob, 2, 1)
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 2.5


@SETTINGS
@given(DTS, st.floats(1e-2, 0.9), st.floats(0.05, 5.0))
def test_notch_unity_dc_gain_and_zero_at_its_centre(dt: float, fraction: float, q_inverse: float) -> None:
    center = fraction * np.pi / dt
    notch = NotchFilter(center, q_inverse * center, dt)
    assert _spectral_radius(notch) < 1
    h = notch.discrete.frequency_response([0.0, center])[0, 0, 0]
    assert abs(h[0] - 1) < 1e-6 and abs(h[1]) < 1e-6
    y = _step(notch, 1, 0)
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) < 2.5


@SETTINGS
@given(DTS, st.floats(1e-3, 0.3), st.floats(1e-3, 0.3), ZETA, ZETA)
def test_velocity_estimates_have_unity_gain_at_low_frequency(
    dt: float, f_obs: float, f_lp: float, z_obs: float, z_lp: float
) -> None:
    """Each estimate of a slow sinusoid's velocity is the velocity: H(e^jwT) / (jw) -> 1 as w -> 0."""
    nyquist = np.pi / dt
    observer, lowpass = StateObserver(f_obs * nyquist, z_obs, dt), LowPassFilter(f_lp * nyquist, z_lp, dt)
    est = VelocityEstimator(observer, lowpass)
    w = 1e-4 * min(f_obs, f_lp) * np.pi / dt
    h = est.discrete.frequency_response([w])[0, :, 0, 0] / (1j * w)  # raw, filtered, observed, synthetic
    assert np.all(np.abs(h - 1) < 1e-2), h


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
ANY_PARAM = st.one_of(ANY_FLOAT, st.lists(ANY_FLOAT, max_size=3), st.text(max_size=3), st.none())


def _refused_or_sound(build: Any) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # overflow on the way to a ValueError is allowed
        try:
            block = build()
        except ValueError:
            return
    for matrix in (block.discrete.Ad, block.discrete.Bd, block.discrete.Cd, block.discrete.Dd):
        assert np.all(np.isfinite(matrix))


@SETTINGS
@given(ANY_PARAM, ANY_PARAM, ANY_PARAM)
def test_any_block_parameters_are_refused_with_value_error_or_sound(a: Any, b: Any, dt: Any) -> None:
    _refused_or_sound(lambda: LowPassFilter(a, b, dt))
    _refused_or_sound(lambda: StateObserver(a, b, dt))
    _refused_or_sound(lambda: NotchFilter(a, b, dt))
    _refused_or_sound(lambda: DisturbanceObserver(a, dt))


@SETTINGS
@given(ANY_PARAM, ANY_PARAM)
def test_any_gains_are_refused_with_value_error_or_finite(omega: Any, zeta: Any) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            gains = Gains.from_bandwidth(omega, zeta)
        except ValueError:
            return
    assert np.all(np.isfinite(gains.kp)) and np.all(gains.kp >= 0)  # omega² may underflow to 0
    assert np.all(np.isfinite(gains.kd)) and np.all(gains.kd >= 0)


@SETTINGS
@given(DTS, st.floats(1.0, 100.0))
def test_frequencies_at_or_above_nyquist_are_refused(dt: float, factor: float) -> None:
    omega = factor * np.pi / dt
    for build in (lambda: LowPassFilter(omega, 0.7, dt), lambda: StateObserver(omega, 0.7, dt),
                  lambda: DisturbanceObserver(omega, dt), lambda: NotchFilter(omega, 1.0, dt)):  # fmt: skip
        with pytest.raises(ValueError, match="Nyquist|< "):
            build()


def test_the_per_motor_keys_are_the_lists_of_numbers_of_the_defaults() -> None:
    names = {"robot.locked_joints"}  # the one list of strings (joint names)
    lists = sorted(k for k in ALL_KEYS if isinstance(_default(k), list) and k not in names)
    assert lists == sorted(ranges.PER_MOTOR)
    assert all(isinstance(_default(k), list) for k in names)
