"""Issue 30's building blocks against references they do not share: the textbook input shapers and a
second-order system integrated by scipy, the closed-form bang-bang and jerk-limited move times,
the minimum-jerk move's closed-form peak acceleration (tune's slip constraint), one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from ddrobot import scenario as sc
from ddrobot.cli import main
from ddrobot.metrics import G

F_HZ, ZETA = 22.0, 0.02


def _textbook(kind: str, f: float, zeta: float) -> tuple[list[float], list[float]]:
    """Singer and Seering's ZV and ZVD: K = exp(−ζπ/√(1−ζ²)), T_d = 1/(f √(1−ζ²))."""
    k = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    td = 1 / (f * math.sqrt(1 - zeta**2))
    if kind == "zv":
        return [1 / (1 + k), k / (1 + k)], [0.0, td / 2]
    return [1 / (1 + k) ** 2, 2 * k / (1 + k) ** 2, k**2 / (1 + k) ** 2], [0.0, td / 2, td]


@pytest.mark.parametrize("kind", ["zv", "zvd"])
def test_shaper_impulses_are_the_textbook_ones(kind):
    from ddrobot.shaping import design

    shaper = design(kind, F_HZ, ZETA)
    amplitudes, times = _textbook(kind, F_HZ, ZETA)
    np.testing.assert_allclose(shaper.amplitudes, amplitudes, rtol=1e-12)
    np.testing.assert_allclose(shaper.times, times, rtol=1e-12)


def _residual_of_shaped_step(amplitudes, times, f_mode: float, zeta: float) -> float:
    """Residual oscillation amplitude of a second-order system (scipy's lsim) driven by a shaped
    unit step, over that of the plain step applied at the last impulse (Singer's definition)."""
    wn = 2 * np.pi * f_mode
    system = signal.lti([wn**2], [1, 2 * zeta * wn, wn**2])
    t = np.arange(0, 1.0, 1e-5)

    def tail(u: np.ndarray) -> float:
        _, y, _ = system.output(u, t)
        late = t > times[-1] + 0.05
        return float(np.max(np.abs(y[late] - 1.0)[: int(0.1 / 1e-5)]))

    shaped = sum(a * (t >= ti) for a, ti in zip(amplitudes, times, strict=True))
    return tail(shaped) / tail((t >= times[-1]).astype(float))


@pytest.mark.parametrize(
    ("kind", "at", "most"),
    [
        ("zv", 1.0, 2e-3),
        ("zvd", 1.0, 2e-3),
        ("zvd", 1.14, 0.06),
        ("ei", 1.0, 0.055),
        ("ei", 0.8, 0.055),
        ("ei", 1.2, 0.055),
    ],
)
def test_shaped_step_leaves_the_residual_vibration_of_its_design(kind, at, most):
    # the EI shaper keeps a 5 % residual over ±20 % of its mode; ZVD about ±14 %; ZV only at it
    from ddrobot.shaping import design, residual_vibration

    shaper = design(kind, F_HZ, ZETA, 0.05)
    measured = _residual_of_shaped_step(shaper.amplitudes, shaper.times, F_HZ * at, ZETA)
    assert measured <= most
    assert residual_vibration(shaper, F_HZ * at, ZETA)[0] == pytest.approx(measured, abs=3e-3)
    plain = _residual_of_shaped_step([1.0], [0.0], F_HZ * at, ZETA)
    assert plain == pytest.approx(1.0)


def test_zv_is_not_robust():
    from ddrobot.shaping import design

    shaper = design("zv", F_HZ, ZETA)
    assert _residual_of_shaped_step(shaper.amplitudes, shaper.times, F_HZ * 1.2, ZETA) > 0.25


def test_ruckig_is_the_closed_form_time_optimal_move():
    from ddrobot.profiles import RuckigProfile

    d, a = 0.5, 0.98 * 0.3 * G
    # no jerk or speed limit to speak of: bang-bang, 2 √(D / a) = 0.833 s
    assert RuckigProfile(d, 100.0, a, 1e7).duration == pytest.approx(2 * math.sqrt(d / a), rel=1e-5)
    # a jerk limit, speed free: the acceleration reaches a; the peak speed v solves v²/a + v a/J = D
    j = 40.0
    v = 0.5 * a * (-a / j + math.sqrt((a / j) ** 2 + 4 * d / a))
    profile = RuckigProfile(d, 100.0, a, j)
    assert profile.duration == pytest.approx(2 * (v / a + a / j), rel=1e-9)
    t = np.linspace(0, profile.duration, 20001)
    sample = profile.evaluate(t)
    assert sample.position[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.max(np.abs(sample.acceleration)) * d == pytest.approx(a, rel=1e-9)
    assert np.max(np.abs(sample.velocity)) * d == pytest.approx(v, rel=1e-6)


def test_toppra_radial_move_is_bang_bang_at_the_wafer_limit():
    from ddrobot.toppra_path import plan

    a = 0.98 * 0.3 * G
    profile = plan(0.2, 0.7, 0.0, 0.0, a)
    assert profile.duration == pytest.approx(2 * math.sqrt(0.5 / a), rel=1e-4)
    s = profile.evaluate(np.linspace(0, profile.duration, 5001))
    assert np.max(np.abs(s.acceleration)) * 0.5 <= a * (1 + 1e-6)
    assert profile.end_state[0] == pytest.approx(1.0, abs=1e-9)
    slow = plan(0.2, 0.7, 0.0, 0.0, a, (0.5, 0.5))  # a torque bound that binds: slower
    assert slow.duration > profile.duration * 1.05


def test_shaped_profile_in_a_scenario_keeps_its_peak_and_lasts_longer():
    from ddrobot.trajectory import build_move

    plain = build_move({"profile": "toppra", "a_max": 2.5})
    shaped = build_move({"profile": "toppra", "a_max": 2.5, "shaper": "zvd", "shaper_hz": 20.0})
    td = 1 / 20.0
    assert shaped.duration == pytest.approx(plain.duration + td, rel=1e-12)
    t = np.linspace(0, shaped.duration, 4001)
    assert np.max(np.abs(shaped.path(t).radial_acceleration)) <= 2.5 * (1 + 1e-9)


def test_tune_slip_constraint_against_the_minimum_jerk_closed_form():
    from ddrobot.tune import evaluate_trial
    from ddrobot.tune_spec import Constraints, Objective
    from ddrobot.urdf_io import read_urdf_text

    # minimum jerk over T: peak acceleration 10/√3 D/T²; 0.9 s gives 3.56 m/s² > 0.98 μ g, 1.3 s 1.71
    assert 10 / math.sqrt(3) * 0.5 / 0.9**2 > 0.98 * 0.3 * G > 10 / math.sqrt(3) * 0.5 / 1.3**2
    base = sc.resolve(None, {"trajectory.settle_s": 0.2})
    urdfs = {base["robot"]["urdf"]: read_urdf_text(base["robot"]["urdf"])[0]}
    objective = Objective("band_move_and_settle_time_s")
    results = {}
    for duration in (0.9, 1.3):
        results[duration] = evaluate_trial([base], {"trajectory.duration_s": duration}, urdfs, objective,
                                           Constraints(slip_margin=0.02))  # fmt: skip
    assert results[0.9]["failed"] == "slip_margin" and results[0.9]["failed_value"] > 0.98
    assert results[1.3]["failed"] is None and results[1.3]["objective"] > 1.3


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["simulate", "--set", "metrics.slip_margin=1.5"], "metrics.slip_margin"),
        (["simulate", "--set", "metrics.settle_band_m=0"], "metrics.settle_band_m"),
        (["simulate", "--set", 'trajectory.shaper="wobble"'], "trajectory.shaper"),
        (["simulate", "--set", 'trajectory.shaper="zv"'], "trajectory.shaper_hz"),
        (["simulate", "--set", 'trajectory.profile="toppra"'], "trajectory.a_max"),
        (["throughput", "--variants", "fast"], "--variants"),
        (["throughput", "--mode-range", "1.5"], "--mode-range"),
    ],
)
def test_bad_input_is_one_line_naming_the_key(args, names, tmp_path, capsys):
    assert main([*args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err
