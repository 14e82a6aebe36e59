"""``Plant.equilibrium``, the generated linearization (``ddrobot.engine.linearize``, what
``analyze`` uses) and ``Plant.linearize`` (central differences) on the UR5 under gravity
(docs/plant.md, "Linear views").

References the code did not produce: the nonlinear right-hand side ``Plant.rhs`` differenced here
(central differences written in the test), Pinocchio's analytic gravity derivative for the slow
modes of the rigid arm, and the closed form F_c / (ω_s J) of the smoothed Coulomb slope.

Tolerances. A central difference with step h of a row whose terms are of size S has a rounding
error of about ε S / h (ε = 2.2e-16) and a truncation error h² |f'''| / 6. The spring terms of the
UR5's rotor rows are K θ / J ≈ 2e5 · 1.9 / 1.6e-2 ≈ 2e7 /s² (on the wrist's light rotor about the
same), so S is taken per row as Σ_k |A_ik| max(1, |y0_k|), and at h = 1e-6 the bound is
10 ε S / h, with a measured worst ratio of 0.19 of ε S / h. The truncation of the smoothed friction
F_c tanh(ω / ω_s) / J at ω = 0 is h² F_c / (3 J ω_s³) ≤ 1.3e-6 /s on the UR5's lightest rotor, far
below it; every other term (springs, gravity's trigonometry, the ripple's sine) curves more gently.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ddrobot import scenario as sc
from ddrobot.engine.linearize import linearize
from ddrobot.errors import InputError
from ddrobot.fast_dynamics import UnsupportedModel
from ddrobot.plant import Plant
from ddrobot.simulation import build_plant

ROOT = Path(__file__).resolve().parents[1]
UR5 = str(ROOT / "experiments" / "ur5_joint_move.toml")
THETA = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])  # the scenario's start: shoulder and elbow loaded
EPS = np.finfo(float).eps
H = 1e-6  # rad, rad/s, N m: the difference step in the states
ZLIFT = str(ROOT / "experiments" / "z_lift_move.toml")
CASES = {
    # the UR5 of the shipped scenario: the springs between the rotors and the whole arm, gravity,
    # friction, ripple
    "ur5": (UR5, {}),
    # the θ-R-Z handler's distal reading with a current-loop lag: the encoder side carries the
    # proximal bodies, the lift's among them, so it holds gravity of its own (the UR5's distal
    # reading has a singular distal mass matrix and cannot be built)
    "zlift_distal_lag": (ZLIFT, {"plant.flex.reading": "distal", "plant.current_loop_lag_s": 2e-4}),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request: pytest.FixtureRequest) -> tuple[Plant, np.ndarray]:
    """A plant under gravity and where it rests: the UR5 at :data:`THETA`, the θ-R-Z at its
    neutral configuration."""
    path, overrides = CASES[request.param]
    plant = build_plant(sc.load(path, overrides))
    return plant, (THETA if path == UR5 else plant.model.neutral())


@pytest.fixture(scope="module")
def ur5() -> Plant:
    return build_plant(sc.load(UR5))


def _without_coulomb(plant: Plant) -> Plant:
    friction = plant.params.friction
    stuck = dataclasses.replace(friction, coulomb=np.zeros_like(friction.coulomb))
    return dataclasses.replace(plant, params=dataclasses.replace(plant.params, friction=stuck))


def _differences(plant: Plant, y0: np.ndarray, tau0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the nonlinear right-hand side: ∂f/∂y at step H, ∂f/∂τ at 1 N m."""
    f = plant.rhs
    a = np.column_stack(
        [(f(0.0, y0 + e, tau0) - f(0.0, y0 - e, tau0)) / (2 * H) for e in H * np.eye(len(y0))]
    )
    b = np.column_stack([(f(0.0, y0, tau0 + e) - f(0.0, y0, tau0 - e)) / 2 for e in np.eye(len(tau0))])
    return a, b


def _row_scale(a: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """Size of the terms summed in each row of the right-hand side (see the module's docstring)."""
    return np.abs(a) @ np.maximum(1.0, np.abs(y0))


# ---------------------------------------------------------------- the equilibrium
def test_the_equilibrium_is_a_rest_under_gravity(case: tuple[Plant, np.ndarray]) -> None:
    """rhs(y0, τ0) = 0 to rounding, with the springs twisted by the link side's gravity and the
    motors holding it; the relaxed springs at zero torque (the old operating point) are far from
    a rest."""
    plant, theta = case
    y0, tau0 = plant.equilibrium(theta)
    n = plant.n
    np.testing.assert_array_equal(plant.link_angle(y0), theta)
    assert not np.any(plant.rotor_velocity(y0)) and not np.any(plant.link_velocity(y0))
    a = linearize(plant, theta).a
    residual = np.abs(plant.rhs(0.0, y0, tau0))
    assert np.all(residual <= 10 * EPS * _row_scale(a, y0)), residual
    link = plant.link_model
    if np.array_equal(link.T, np.eye(n)):  # motor coordinates are Pinocchio's: its gravity directly
        g_link = pin.computeGeneralizedGravity(link.pin_model, link.pin_model.createData(), theta)
    else:
        g_link = link.gravity(theta)
    assert np.abs(g_link).max() > 5.0  # N m (N): gravity is loaded at this configuration
    np.testing.assert_allclose(plant.flex.stiffness * (y0[:n] - theta), g_link, rtol=1e-9, atol=1e-9)
    if plant.params.current_lag_s > 0:
        np.testing.assert_array_equal(y0[plant.n_mech :], tau0)
    if plant.rotor_model is not None:  # the encoder side's own gravity is held by the motor too
        assert np.abs(plant.rotor_model.gravity(y0[:n])).max() > 1.0
    relaxed = plant.rhs(0.0, plant.initial_state(theta), np.zeros(n))
    assert np.abs(relaxed).max() > 1e6 * residual.max()


# ---------------------------------------------------------------- A and B against differences
@pytest.mark.parametrize("coulomb", ["zero", "smoothed"])
def test_a_and_b_are_the_derivatives_of_the_nonlinear_plant(
    case: tuple[Plant, np.ndarray], coulomb: str
) -> None:
    """The generated Jacobians at the equilibrium against central differences of ``Plant.rhs``:
    of the plant without Coulomb friction for "zero", of the whole plant (tanh included) for
    "smoothed"."""
    plant, theta = case
    lin = linearize(plant, theta, coulomb=coulomb)
    assert lin.method == "automatic" and lin.coulomb == coulomb
    y0, tau0 = plant.equilibrium(theta)
    np.testing.assert_array_equal(lin.y0, y0)
    np.testing.assert_array_equal(lin.tau0, tau0)
    reference = _without_coulomb(plant) if coulomb == "zero" else plant
    a, b = _differences(reference, y0, tau0)
    bound = 10 * EPS / H * _row_scale(lin.a, y0)
    error = np.abs(lin.a - a)
    assert np.all(error <= bound[:, None]), float((error / bound[:, None]).max())
    np.testing.assert_allclose(lin.b, b, rtol=0, atol=1e-9 * np.abs(b).max())
    assert np.abs(lin.b).max() > 0


# ---------------------------------------------------------------- the gravity modes
def test_the_ur5_at_rest_has_its_gravity_modes(ur5: Plant) -> None:
    """Stiff drives: the slow modes of the linearized plant are those of the rigid arm,
    (M + J) δθ̈ + D δθ̇ + G δθ = 0 with G = ∂g/∂θ from Pinocchio and D the viscous friction;
    under gravity at this configuration, with no control, one of them is a real unstable root
    (≈ +4.85 /s, the arm falling), paired with a real stable one (≈ −4.92 /s). Linearized at the
    relaxed springs with zero torque, the unbalanced gravity gives a complex pair instead."""
    plant = dataclasses.replace(ur5, params=dataclasses.replace(ur5.params, ripple=None))
    assert np.array_equal(plant.model.T, np.eye(plant.n))  # motor coordinates are the joint angles
    slow = np.sort_complex([v for v in np.linalg.eigvals(linearize(plant, THETA).a) if abs(v) < 50])
    unstable = [v.real for v in slow if v.real > 1.0]  # 1/s
    assert len(unstable) == 1 and abs(slow[np.argmax(slow.real)].imag) < 1e-9, slow
    assert unstable[0] == pytest.approx(4.85, abs=0.01)
    assert min(slow.real) == pytest.approx(-4.92, abs=0.01)
    link, n = plant.link_model, plant.n
    gravity_stiffness = pin.computeGeneralizedGravityDerivatives(
        link.pin_model, link.pin_model.createData(), THETA
    )
    m_inv = np.linalg.inv(link.mass_matrix(THETA) + np.diag(plant.rotor_inertia))
    damping = np.diag(plant.params.friction.viscous)
    rigid = np.block([[np.zeros((n, n)), np.eye(n)], [-m_inv @ gravity_stiffness, -m_inv @ damping]])
    want = np.sort_complex(np.linalg.eigvals(rigid))
    assert len(slow) == len(want) == 2 * n
    nearest = np.abs(slow[:, None] - want[None, :]).min(axis=0)
    assert np.all(nearest <= 1e-4 * np.abs(want).max()), nearest  # the springs' compliance: ~G/K ≈ 1e-5
    # the old operating point: relaxed springs, zero torque, differenced without Coulomb friction
    relaxed, _ = _differences(_without_coulomb(plant), plant.initial_state(THETA), np.zeros(n))
    old = [v for v in np.linalg.eigvals(relaxed) if abs(v) < 50]
    assert not any(v.real > 1.0 and abs(v.imag) < 1e-6 for v in old), old


# ---------------------------------------------------------------- the Coulomb choice
def test_the_smoothed_coulomb_slope_is_its_closed_form(ur5: Plant) -> None:
    """The "smoothed" choice adds −F_c / (ω_s J) to each rotor's velocity on its own acceleration
    (drive reading: J θ̈r = τ − F_c tanh(θ̇r / ω_s) − …) and changes nothing else; "zero" is the
    default."""
    zero, smoothed = linearize(ur5, THETA), linearize(ur5, THETA, coulomb="smoothed")
    assert zero.coulomb == "zero"
    friction, n = ur5.params.friction, ur5.n
    want = np.zeros_like(zero.a)
    rotor = np.arange(2 * n, 3 * n)
    want[rotor, rotor] = -friction.coulomb / (friction.smoothing * ur5.rotor_inertia)
    assert np.abs(want).max() > 9000.0  # 1/s: the wrist's light rotor
    np.testing.assert_allclose(smoothed.a - zero.a, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(smoothed.b, zero.b)


def test_a_coulomb_choice_or_configuration_that_is_not_allowed_is_refused(ur5: Plant) -> None:
    with pytest.raises(InputError, match=r"^coulomb: 'tanh' is not allowed; one of 'zero', 'smoothed'$"):
        linearize(ur5, THETA, coulomb="tanh")
    with pytest.raises(
        InputError, match=r"^theta: \[0\.0, -1\.2\] is not allowed; give one value per motor \(6\)$"
    ):
        ur5.equilibrium(THETA[:2])


def test_a_robot_the_generated_dynamics_lack_falls_back_to_differences(
    ur5: Plant, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Joints the generated engine does not implement: central differences of ``Plant.rhs`` at the
    same equilibrium (``Plant.linearize``), said in ``method``."""
    automatic = linearize(ur5, THETA)
    assert ur5.linearize(THETA).method == "differences"

    def unsupported(plant: Plant) -> None:
        raise UnsupportedModel("robot.urdf: a joint the test says is unsupported")

    monkeypatch.setattr("ddrobot.engine.linearize.plant_kernel", unsupported)
    fallback = linearize(ur5, THETA)
    assert fallback.method == "differences" and automatic.method == "automatic"
    bound = 10 * EPS / H * _row_scale(automatic.a, automatic.y0)
    assert np.all(np.abs(fallback.a - automatic.a) <= bound[:, None])
    np.testing.assert_allclose(fallback.b, automatic.b, rtol=0, atol=1e-9 * np.abs(automatic.b).max())
