"""Motion profiles and moves: exact derivatives, geometry, limits, sequences and bad requests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddrobot import InputError, RobotModel
from ddrobot.kinematics import RadialArm
from ddrobot.trajectory import (
    Dwell,
    MinimumJerk,
    Move,
    MoveSequence,
    Pose,
    Profile,
    RadialMove,
    RadialPath,
    RotationalMove,
    SCurve,
    build_move,
)

QUARTER = math.pi / 2
H = 1e-6  # s, step of the central differences


def _grid(start: float, stop: float, n: int) -> np.ndarray:
    """n times at the centres of n equal cells of [start, stop]: they avoid the knots of the profiles
    (0, T and the segment ends), where the jerk steps and a central difference is only O(H) accurate."""
    return start + (np.arange(n) + 0.5) * (stop - start) / n


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_urdf()


@pytest.fixture(scope="module")
def arm(model: RobotModel) -> RadialArm:
    return model.arm


def _paper_move() -> RadialMove:
    return RadialMove(0.2, 0.7, 0.0, MinimumJerk(1.0))


def _round_trip() -> MoveSequence:
    """Radial out, dwell, rotate a quarter turn, radial back (directions/radius from the previous step)."""
    return MoveSequence(
        [
            RadialMove(0.2, 0.7, 0.0, MinimumJerk(1.0)),
            Dwell(0.3),
            RotationalMove(None, 0.0, QUARTER, MinimumJerk(0.8)),
            RadialMove(0.7, 0.2, None, SCurve(0.5, 1.0, 2.0, 20.0)),
        ]
    )


class _Spiral(Move):
    """A test-only move changing radius and direction together: exercises the Coriolis term 2ṙḋ."""

    kind = "spiral"
    duration = 0.9
    start = Pose(0.3, 0.0)
    end = Pose(0.6, 1.0)

    def path(self, t: np.ndarray) -> RadialPath:
        s = MinimumJerk(self.duration).evaluate(t)
        dr, dd = self.end.radius - self.start.radius, self.end.direction - self.start.direction
        return RadialPath(
            self.start.radius + dr * s.position,
            dr * s.velocity,
            dr * s.acceleration,
            self.start.direction + dd * s.position,
            dd * s.velocity,
            dd * s.acceleration,
        )


MOVES = {
    "paper-radial": _paper_move(),
    "s-curve-radial": RadialMove(0.65, 0.25, 0.4, SCurve(0.4, 0.8, 3.0, 40.0)),
    "rotational": RotationalMove(0.45, 0.0, QUARTER, MinimumJerk(0.7)),
    "sequence": _round_trip(),
    "spiral": _Spiral(),
}


def _central(f: np.ndarray) -> np.ndarray:
    """d/dt of samples taken at (t − H, t, t + H) stacked on axis 0."""
    return (f[2] - f[0]) / (2 * H)


# ------------------------------------------------------------------------------------ profiles
def test_minimum_jerk_values_by_hand() -> None:
    p = MinimumJerk(2.0)
    s = p.evaluate(np.array([-1.0, 0.0, 1.0, 2.0, 3.0]))
    np.testing.assert_allclose(s.position, [0, 0, 0.5, 1, 1], atol=1e-15)
    # ṡ(T/2) = 30/16 / T, s̈(T/2) = 0, jerk(0) = 60 / T³
    np.testing.assert_allclose(s.velocity, [0, 0, 1.875 / 2.0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(s.acceleration, 0.0, atol=1e-15)
    np.testing.assert_allclose(s.jerk, [0, 60 / 8, -30 / 8, 60 / 8, 0], atol=1e-15)


@pytest.mark.parametrize(
    "profile", [MinimumJerk(0.8), SCurve(0.5, 1.0, 2.0, 20.0), SCurve(1.0, 1.0, 2.0, 20.0)], ids=repr
)
def test_profile_derivatives_match_finite_differences(profile: Profile) -> None:
    t = _grid(-0.1, profile.duration + 0.1, 1201)
    s = [profile.evaluate(t + k * H) for k in (-1, 0, 1)]
    mid = s[1]
    np.testing.assert_allclose(_central(np.array([x.position for x in s])), mid.velocity, atol=1e-7)
    np.testing.assert_allclose(_central(np.array([x.velocity for x in s])), mid.acceleration, atol=1e-6)
    if isinstance(profile, MinimumJerk):  # the s-curve's jerk steps at its knots
        np.testing.assert_allclose(_central(np.array([x.acceleration for x in s])), mid.jerk, atol=1e-5)


def _peaks(curve: SCurve) -> tuple[float, float, float]:
    s = curve.evaluate(np.linspace(0.0, curve.duration, 200_001))
    d = curve.distance
    return tuple(float(np.max(np.abs(x)) * d) for x in (s.velocity, s.acceleration, s.jerk))


def test_s_curve_reaching_all_limits_by_hand() -> None:
    # D = 1, v = 1, a = 2, j = 20: jerk phases a/j = 0.1 s, constant acceleration v/a − a/j = 0.4 s,
    # so 0.6 s of acceleration covering v·0.6/2 = 0.3 m; the same to brake; cruise 0.4 m at 1 m/s.
    curve = SCurve(1.0, 1.0, 2.0, 20.0)
    assert curve.duration == pytest.approx(4 * 0.1 + 2 * 0.4 + 0.4, rel=1e-12)
    v, a, j = _peaks(curve)
    assert (
        v == pytest.approx(1.0, rel=1e-9) and a == pytest.approx(2.0, rel=1e-9) and j == pytest.approx(20.0)
    )
    s = curve.evaluate(np.array([0.3, 0.8, 1.3, curve.duration]))
    # at t = 0.3 s: half-way through the acceleration, v = 0.5 m/s; cruise at 0.8 s; mirror at 1.3 s
    np.testing.assert_allclose(s.velocity, [0.5, 1.0, 0.5, 0.0], rtol=1e-12, atol=1e-15)
    # the acceleration phase covers 0.3 m, and the move its distance exactly
    assert curve.evaluate(np.array([0.6])).position[0] == pytest.approx(0.3, rel=1e-12)
    assert s.position[-1] == 1.0


def test_s_curve_short_move_does_not_reach_v_max() -> None:
    # D = 0.5 < 0.6 m needed to reach 1 m/s: a_max is reached (D ≥ 2a³/j² = 0.04 m), so the peak v
    # solves v²/a + v·a/j = D → v² + 0.2 v − 1 = 0 → v = −0.1 + √1.01, and T = 2 (v/a + a/j).
    curve = SCurve(0.5, 1.0, 2.0, 20.0)
    v_peak = -0.1 + math.sqrt(1.01)
    assert curve.duration == pytest.approx(2 * (v_peak / 2.0 + 0.1), rel=1e-12)
    v, a, j = _peaks(curve)
    assert v == pytest.approx(v_peak, rel=1e-8) and v < 1.0
    assert a == pytest.approx(2.0, rel=1e-9) and j == pytest.approx(20.0)


def test_s_curve_short_move_reaches_neither_v_max_nor_a_max() -> None:
    # D = 0.02 < 0.04 m: four jerk phases of tj with D = 2 j tj³; peak a = j tj, peak v = j tj².
    curve = SCurve(0.02, 1.0, 2.0, 20.0)
    tj = (0.02 / 40.0) ** (1 / 3)
    assert curve.duration == pytest.approx(4 * tj, rel=1e-12)
    v, a, j = _peaks(curve)
    assert a < 2.0 and curve.evaluate(np.array([tj])).acceleration[0] * 0.02 == pytest.approx(20.0 * tj)
    assert v == pytest.approx(20.0 * tj**2, rel=1e-8)


def test_s_curve_limited_by_v_max_before_a_max() -> None:
    # v = 0.1, a = 2, j = 20: a²/j = 0.2 > v, so tj = √(v/j) and no constant acceleration; the
    # acceleration covers v·tj, the rest cruises: T = 4 tj + (D − 2 v tj)/v.
    curve = SCurve(0.5, 0.1, 2.0, 20.0)
    tj = math.sqrt(0.1 / 20.0)
    assert curve.duration == pytest.approx(4 * tj + (0.5 - 2 * 0.1 * tj) / 0.1, rel=1e-12)
    v, a, j = _peaks(curve)
    assert v == pytest.approx(0.1, rel=1e-9) and a < 2.0
    # the peak acceleration j·tj is at t = tj (a single instant the grid misses)
    assert curve.evaluate(np.array([tj])).acceleration[0] * 0.5 == pytest.approx(20 * tj, rel=1e-12)
    assert j <= 20.0 * (1 + 1e-12)


def test_s_curve_move_respects_its_limits_and_ends_exactly(arm: RadialArm) -> None:
    move = build_move({"profile": "s-curve", "v_max": 0.8, "a_max": 2.5, "j_max": 30.0, "duration_s": 7.0})
    assert isinstance(move.profile, SCurve)  # duration_s is not used by an s-curve
    t = np.linspace(0.0, move.duration, 100_001)
    ref = move.sample(t, arm)
    speed = np.linalg.norm(ref.wafer_velocity, axis=1)
    accel = np.linalg.norm(ref.wafer_acceleration, axis=1)
    assert speed.max() == pytest.approx(0.8, rel=1e-9) and accel.max() == pytest.approx(2.5, rel=1e-9)
    assert np.all(np.abs(np.diff(ref.wafer_acceleration[:, 0])) <= 30.0 * (t[1] - t[0]) * (1 + 1e-9))
    assert ref.radius[-1] == 0.7 and ref.radius[0] == 0.2
    # the distance from integrating the sampled velocity
    assert np.trapezoid(ref.wafer_velocity[:, 0], t) == pytest.approx(0.5, rel=1e-8)


# ------------------------------------------------------------------------------------ moves
@pytest.mark.parametrize("name", MOVES)
def test_derivatives_match_finite_differences(name: str, arm: RadialArm) -> None:
    move = MOVES[name]
    t = _grid(0.0, move.duration, 997)
    refs = [move.sample(t + k * H, arm) for k in (-1, 0, 1)]
    mid = refs[1]
    pairs = [
        ("theta", "dtheta"),
        ("dtheta", "ddtheta"),
        ("wafer_position", "wafer_velocity"),
        ("wafer_velocity", "wafer_acceleration"),
    ]
    for value, derivative in pairs:
        fd = _central(np.array([getattr(r, value) for r in refs]))
        exact = getattr(mid, derivative)
        scale = np.max(np.abs(exact))
        assert scale > 0.1, f"{name}: {derivative} is trivially zero"
        np.testing.assert_allclose(fd, exact, atol=1e-6 * scale, err_msg=f"{name}: {derivative}")


def test_radial_move_is_a_straight_line(arm: RadialArm, model: RobotModel) -> None:
    direction = 0.4
    move = RadialMove(0.2, 0.7, direction, MinimumJerk(1.0))
    t = np.linspace(0.0, 1.0, 401)
    ref = move.sample(t, arm)
    c, s = math.cos(direction), math.sin(direction)
    for vector in (ref.wafer_position, ref.wafer_velocity, ref.wafer_acceleration):  # vector × e ≡ 0
        np.testing.assert_allclose(vector[:, 0] * s - vector[:, 1] * c, 0.0, atol=1e-14)
    r, d = arm.radial(ref.theta.T)
    np.testing.assert_allclose(r, ref.radius, atol=1e-14)
    np.testing.assert_allclose(d, direction, atol=1e-15)
    assert np.all(np.diff(ref.radius) >= 0) and ref.radius[200] == pytest.approx(0.45, abs=1e-15)
    # against Pinocchio's forward kinematics and Jacobian (independent of the radial formulas)
    for i in range(0, 401, 40):
        np.testing.assert_allclose(model.wafer_position(ref.theta[i]), ref.wafer_position[i], atol=1e-12)
        v = model.jacobian(ref.theta[i]) @ ref.dtheta[i]
        np.testing.assert_allclose(v, ref.wafer_velocity[i], atol=1e-12)


def test_paper_move_mid_stroke_angles_and_peak_acceleration(arm: RadialArm) -> None:
    move = build_move({})
    assert move == _paper_move() and move.duration == 1.0
    ref = move.sample(np.linspace(0.0, 1.0, 200_001), arm)
    # docs/model.md: at r = 0.45 m, direction 0, θ = (1.390, −1.390) rad
    np.testing.assert_allclose(ref.theta[100_000], [1.390, -1.390], atol=5e-4)
    peak = np.max(np.linalg.norm(ref.wafer_acceleration, axis=1))
    assert peak == pytest.approx(10 / math.sqrt(3) * 0.5 / 1.0**2, rel=1e-8)
    assert peak == pytest.approx(2.887, abs=5e-4) and peak < 0.3 * 9.81


@pytest.mark.parametrize("name", MOVES)
def test_moves_start_and_end_at_rest(name: str, arm: RadialArm) -> None:
    move = MOVES[name]
    t = np.array([-0.5, 0.0, move.duration, move.duration + 0.5])
    ref = move.sample(t, arm)
    for quantity in (ref.dtheta, ref.ddtheta, ref.wafer_velocity, ref.wafer_acceleration):
        np.testing.assert_allclose(quantity, 0.0, atol=1e-12)
    start, end = move.start, move.end
    np.testing.assert_allclose(ref.radius, [start.radius] * 2 + [end.radius] * 2, atol=1e-15)
    np.testing.assert_allclose(ref.direction, [start.direction] * 2 + [end.direction] * 2, atol=1e-15)


def test_rotational_quarter_turn_at_mid_stroke(arm: RadialArm) -> None:
    move = RotationalMove(0.45, 0.0, QUARTER, MinimumJerk(1.0))
    t = np.linspace(0.0, 1.0, 501)
    ref = move.sample(t, arm)
    np.testing.assert_allclose(np.linalg.norm(ref.wafer_position, axis=1), 0.45, rtol=1e-15)
    np.testing.assert_allclose(ref.radius, 0.45, rtol=0, atol=0)
    beta = math.acos((0.45 - 0.36) / 0.5)
    np.testing.assert_allclose(ref.theta[0], [beta, -beta], atol=1e-15)
    np.testing.assert_allclose(ref.theta[-1], [QUARTER + beta, QUARTER - beta], atol=1e-15)
    np.testing.assert_allclose(ref.theta[:, 0] - ref.theta[:, 1], 2 * beta, atol=1e-14)
    np.testing.assert_allclose(ref.wafer_position[-1], [0.0, 0.45], atol=1e-15)
    # the wafer moves along the circle: ṗ ⟂ p, speed r ḋ = 0.45 · 1.875 · π/2 at mid-move
    np.testing.assert_allclose(np.sum(ref.wafer_position * ref.wafer_velocity, axis=1), 0.0, atol=1e-15)
    assert np.linalg.norm(ref.wafer_velocity[250]) == pytest.approx(0.45 * 1.875 * QUARTER, rel=1e-12)


def test_sequence_is_continuous_and_lasts_the_sum(arm: RadialArm) -> None:
    seq = _round_trip()
    assert seq.duration == pytest.approx(1.0 + 0.3 + 0.8 + SCurve(0.5, 1.0, 2.0, 20.0).duration, rel=1e-15)
    assert seq.moves[2].start.radius == 0.7 and seq.moves[3].start.direction == QUARTER
    boundaries = np.cumsum([m.duration for m in seq.moves])[:-1]
    eps = 1e-9
    around = np.concatenate([[b - eps, b, b + eps] for b in boundaries])
    ref = seq.sample(around, arm)
    for quantity in (ref.theta, ref.wafer_position):
        jumps = np.abs(np.diff(quantity.reshape(len(boundaries), 3, 2), axis=1))
        assert np.all(jumps < 1e-8)
    for quantity in (ref.dtheta, ref.wafer_velocity, ref.wafer_acceleration):
        np.testing.assert_allclose(quantity, 0.0, atol=1e-6)
    # no jump anywhere: consecutive samples differ by at most the peak speed times the step
    t = np.linspace(-0.1, seq.duration + 0.1, 50_001)
    ref = seq.sample(t, arm)
    speed = np.linalg.norm(ref.wafer_velocity, axis=1).max()
    assert np.all(np.linalg.norm(np.diff(ref.wafer_position, axis=0), axis=1) <= speed * (t[1] - t[0]))
    np.testing.assert_allclose(ref.wafer_position[-1], [0.0, 0.2], atol=1e-15)
    back = t > seq.duration - seq.moves[3].duration
    np.testing.assert_allclose(ref.wafer_position[back, 0], 0.0, atol=1e-15)  # along +y


def test_sequence_from_settings_matches_the_python_one(arm: RadialArm) -> None:
    settings = {
        "kind": "sequence",
        "settle_s": 0.5,
        "sequence": [
            {"kind": "radial", "r_end": 0.7},
            {"dwell_s": 0.3},
            {"kind": "rotational", "direction_end": QUARTER, "duration_s": 0.8},
            {"kind": "radial", "r_end": 0.2, "profile": "s-curve", "v_max": 1.0, "a_max": 2.0, "j_max": 20.0},
        ],
    }
    move = build_move(settings)
    expected = _round_trip()
    assert move.duration == expected.duration
    t = np.linspace(0.0, move.duration, 2001)
    a, b = move.sample(t, arm), expected.sample(t, arm)
    for name in ("theta", "dtheta", "ddtheta", "wafer_position", "wafer_acceleration"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)


def test_rotational_and_s_curve_from_settings(arm: RadialArm) -> None:
    move = build_move(
        {
            "kind": "rotational",
            "profile": "s-curve",
            "radius": 0.5,
            "direction_start": 1.0,
            "direction_end": -1.0,
            "v_max": 3.0,
            "a_max": 10.0,
            "j_max": 100.0,
        }
    )
    assert move == RotationalMove(0.5, 1.0, -1.0, SCurve(2.0, 3.0, 10.0, 100.0))
    ref = move.sample(np.linspace(0.0, move.duration, 50_001), arm)
    rate = np.abs(ref.dtheta[:, 0] + ref.dtheta[:, 1]) / 2
    assert rate.max() == pytest.approx(3.0, rel=1e-9)
    assert ref.direction[-1] == -1.0


# ------------------------------------------------------------------------------------ bad requests
def test_unreachable_radius_is_refused(arm: RadialArm) -> None:
    move = build_move({"r_end": 0.9})
    with pytest.raises(InputError, match="outside the workspace"):
        move.sample(np.linspace(0.0, 1.0, 11), arm)
    with pytest.raises(InputError, match="outside the workspace"):  # even between the samples
        move.sample(np.array([0.0]), arm)
    outward = MoveSequence(
        [RadialMove(0.2, 0.9, 0.0, MinimumJerk(1.0)), RotationalMove(None, 0.0, 1.0, MinimumJerk(1.0))]
    )
    with pytest.raises(
        InputError, match=r"sequence step 0: radial move ends at r = 0\.9 m, outside the workspace"
    ):
        outward.sample(np.zeros(1), arm)


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"duration_s": 0}, r"trajectory\.duration_s: 0 s is not allowed; it must be > 0"),
        ({"duration_s": -1.0}, r"trajectory\.duration_s"),
        ({"r_start": float("nan")}, r"trajectory\.r_start: nan is not allowed; it must be a finite number"),
        ({"r_end": True}, r"trajectory\.r_end"),
        ({"r_ending": 0.7}, r"trajectory\.r_ending: unknown key; allowed: kind, profile, r_start"),
        ({"kind": "circular"}, r"trajectory\.kind: 'circular' is not allowed; use one of radial, rotational"),
        ({"profile": "trapezoid"}, r"trajectory\.profile: 'trapezoid' is not allowed"),
        ({"profile": "s-curve", "v_max": 1.0, "a_max": 2.0}, r"trajectory\.j_max: missing"),
        ({"profile": "s-curve", "v_max": 1.0, "a_max": 0.0, "j_max": 2.0}, r"trajectory\.a_max: 0\.0"),
        ({"profile": "s-curve", "v_max": 1, "a_max": 1, "j_max": 1, "r_end": 0.2}, "non-zero length"),
        (
            {"kind": "rotational", "radius": 0.45, "direction_end": 1.0},
            r"trajectory\.direction_start: missing",
        ),
        ({"kind": "sequence"}, r"trajectory\.sequence: missing"),
        ({"kind": "sequence", "sequence": []}, r"trajectory\.sequence: \[\] is not allowed"),
        (
            {"kind": "sequence", "sequence": [{"kind": "radial"}]},
            r"trajectory\.sequence\[0\]\.r_end: missing",
        ),
        ({"kind": "sequence", "sequence": [{"dwell_s": 0.0}]}, r"trajectory\.sequence\[0\]\.dwell_s: 0\.0"),
        ({"kind": "sequence", "sequence": [{"dwell_s": 1, "r_end": 1}]}, "a dwell step has only the key"),
        (
            {"kind": "sequence", "sequence": [{"kind": "radial", "speed": 1}]},
            r"sequence\[0\]\.speed: unknown",
        ),
        ({"kind": "sequence", "sequence": [{"kind": "sequence"}]}, r"sequence\[0\]\.kind: 'sequence' is not"),
        (
            {"kind": "sequence", "sequence": [3]},
            r"trajectory\.sequence\[0\]: 3 is not allowed; it must be a table",
        ),
    ],
)
def test_bad_settings_are_refused(settings: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        build_move(settings)


def test_discontinuous_sequence_is_refused() -> None:
    with pytest.raises(
        InputError, match=r"sequence step 1 \(radial move\) starts at r = 0\.6 m.*step 0 ends at r = 0\.7"
    ):
        MoveSequence([_paper_move(), RadialMove(0.6, 0.2, 0.0, MinimumJerk(1.0))])
    with pytest.raises(
        InputError, match=r"sequence step 1 \(rotational move\) starts at r = 0\.7 m, direction 1"
    ):
        MoveSequence([_paper_move(), RotationalMove(0.7, 1.0, 2.0, MinimumJerk(1.0))])
    steps = [{"kind": "radial", "r_end": 0.7}, {"kind": "radial", "r_start": 0.6, "r_end": 0.2}]
    with pytest.raises(InputError, match="sequence step 1 .* the path would jump"):
        build_move({"kind": "sequence", "sequence": steps})
    with pytest.raises(InputError, match="no moves"):
        MoveSequence([])


def test_bad_moves_are_refused(arm: RadialArm) -> None:
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(InputError, match="duration"):
            MinimumJerk(bad)
    for limits in (
        (0.5, 0.0, 1.0, 1.0),
        (0.5, 1.0, -1.0, 1.0),
        (0.5, 1.0, 1.0, float("inf")),
        (0.0, 1, 1, 1),
    ):
        with pytest.raises(InputError, match="s-curve"):
            SCurve(*limits)
    with pytest.raises(InputError, match="shaped for a distance of 0.5 m but the move spans 0.3 m"):
        RadialMove(0.2, 0.5, 0.0, SCurve(0.5, 1.0, 2.0, 20.0))
    with pytest.raises(InputError, match="direction"):
        RadialMove(0.2, 0.5, float("nan"), MinimumJerk(1.0))
    with pytest.raises(InputError, match="dwell move: radius is not set"):
        Dwell(1.0).sample(np.zeros(1), arm)
    with pytest.raises(InputError, match="radial move: direction is not set"):
        MoveSequence([RadialMove(0.2, 0.5, None, MinimumJerk(1.0))])
    with pytest.raises(InputError, match="1-D array of finite times"):
        _paper_move().sample(np.zeros((3, 2)), arm)
    with pytest.raises(InputError, match="1-D array of finite times"):
        _paper_move().sample(np.array([0.0, np.nan]), arm)
