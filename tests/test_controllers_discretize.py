"""Bilinear discretization against scipy and the continuous response; the LTI stepping helper."""

import json

import numpy as np
import pytest
from scipy import signal

from controllers import DiscreteSystem, bilinear, bilinear_tf, connect

DT = 5e-4
NYQUIST = np.pi / DT


def stable_system(seed: int, nx: int = 3, nu: int = 2, ny: int = 2):
    rng = np.random.default_rng(seed)
    A = 200.0 * rng.standard_normal((nx, nx))
    A -= (np.linalg.eigvals(A).real.max() + 50.0) * np.eye(nx)
    return (
        A,
        rng.standard_normal((nx, nu)),
        rng.standard_normal((ny, nx)),
        rng.standard_normal((ny, nu)),
    )


# a third-order low-pass-like transfer function with a zero (rad/s scale ~ 100)
NUM = [30.0, 4.0e4, 2.0e6]
DEN = [1.0, 310.0, 5.2e4, 2.0e6]


def test_matrices_match_scipy_cont2discrete_bilinear():
    A, B, C, D = stable_system(1)
    ours = bilinear(A, B, C, D, DT)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), DT, method="bilinear")
    for mine, ref in zip((ours.Ad, ours.Bd, ours.Cd, ours.Dd), (Ad, Bd, Cd, Dd), strict=True):
        np.testing.assert_allclose(mine[0], ref, rtol=1e-12, atol=1e-12)


def test_frequency_response_matches_scipy_discrete_response():
    A, B, C, D = stable_system(2)
    ours = bilinear(A, B, C, D, DT)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), DT, method="bilinear")
    omega = np.linspace(1.0, 0.99 * NYQUIST, 60)
    resp = ours.frequency_response(omega)
    assert resp.shape == (1, 2, 2, omega.size)
    for i in range(2):
        for j in range(2):
            siso = signal.dlti(Ad, Bd[:, [j]], Cd[[i]], Dd[[i]][:, [j]], dt=DT)
            _, ref = signal.dfreqresp(siso, w=omega * DT)
            np.testing.assert_allclose(resp[0, i, j], ref, rtol=1e-9, atol=1e-12)


def test_tf_matches_scipy_bilinear_coefficients():
    ours = bilinear_tf(NUM, DEN, DT)
    b_ref, a_ref = signal.bilinear(NUM, DEN, fs=1.0 / DT)
    np.testing.assert_allclose(ours.a[0], a_ref / a_ref[0], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(ours.b[0, 0, 0], b_ref / a_ref[0], rtol=1e-8, atol=1e-13)
    assert ours.a[0, 0] == 1.0


def test_response_is_the_continuous_one_at_the_warped_frequency():
    # bilinear: H_d(exp(j w dt)) = H(j (2/dt) tan(w dt / 2)) at every frequency below Nyquist
    omega = np.linspace(1.0, 0.95 * NYQUIST, 200)
    resp = bilinear_tf(NUM, DEN, DT).frequency_response(omega)[0, 0, 0]
    _, ref = signal.freqs(NUM, DEN, worN=2.0 / DT * np.tan(omega * DT / 2.0))
    np.testing.assert_allclose(resp, ref, rtol=1e-9)


def test_low_frequency_response_matches_continuous_design():
    # warping shifts frequencies by (w dt)^2 / 12 relative; |d ln H / d ln w| <= 3 for this
    # third-order system, so the relative response error stays below 3 (w dt)^2 / 12
    omega = np.linspace(1.0, 0.05 * NYQUIST, 100)
    resp = bilinear_tf(NUM, DEN, DT).frequency_response(omega)[0, 0, 0]
    _, ref = signal.freqs(NUM, DEN, worN=omega)
    assert np.all(np.abs(resp - ref) / np.abs(ref) <= 3.0 * (omega * DT) ** 2 / 12.0)
    # ... but not at high frequency, where pre-warping is needed
    _, ref_high = signal.freqs(NUM, DEN, worN=[0.6 * NYQUIST])
    high = bilinear_tf(NUM, DEN, DT).frequency_response(0.6 * NYQUIST)[0, 0, 0, 0]
    assert abs(high - ref_high[0]) / abs(ref_high[0]) > 1e-2


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9])
def test_prewarping_makes_the_response_exact_at_the_warp_frequency(fraction):
    w0 = fraction * NYQUIST
    _, ref = signal.freqs(NUM, DEN, worN=[w0])
    warped = bilinear_tf(NUM, DEN, DT, prewarp=w0).frequency_response(w0)[0, 0, 0, 0]
    plain = bilinear_tf(NUM, DEN, DT).frequency_response(w0)[0, 0, 0, 0]
    assert abs(warped - ref[0]) < 1e-10 * abs(ref[0])
    assert abs(plain - ref[0]) > 1e-4 * abs(ref[0])
    A, B, C, D = stable_system(3)
    ss = bilinear(A, B, C, D, DT, prewarp=w0).frequency_response(w0)[0, :, :, 0]
    np.testing.assert_allclose(ss, C @ np.linalg.solve(1j * w0 * np.eye(3) - A, B) + D, rtol=1e-9)


def test_prewarp_frequency_must_lie_below_nyquist():
    with pytest.raises(ValueError, match=r"prewarp must be > 0 and < 6283.19 rad/s.*got 7000"):
        bilinear_tf(NUM, DEN, DT, prewarp=7000.0)


def test_difference_equation_reproduces_the_state_space_run():
    system = bilinear_tf(NUM, DEN, DT)
    u = np.random.default_rng(4).standard_normal(500)
    y_ss = system.run(system.equilibrium(0.0), u)[:, 0, 0]
    y_de = signal.lfilter(system.b[0, 0, 0], system.a[0], u)
    np.testing.assert_allclose(y_ss, y_de, rtol=1e-9, atol=1e-12)


def test_coefficients_are_plain_json_lists():
    A, B, C, D = stable_system(5)
    system = bilinear(np.stack((A, 2 * A)), B, C, D, DT)
    coef = json.loads(json.dumps(system.coefficients()))
    assert coef["dt"] == DT
    assert np.array(coef["Ad"]).shape == (2, 3, 3)
    assert np.array(coef["b"]).shape == (2, 2, 2, 4)
    np.testing.assert_array_equal(np.array(coef["a"])[:, 0], 1.0)
    np.testing.assert_allclose(coef["Bd"], system.Bd)


def test_stacked_channels_equal_separate_discretizations():
    (A1, B, C, D), (A2, *_) = stable_system(6), stable_system(7)
    stacked = bilinear(np.stack((A1, A2)), B, C, D, DT, prewarp=[300.0, 900.0])
    for c, (A, w) in enumerate(((A1, 300.0), (A2, 900.0))):
        single = bilinear(A, B, C, D, DT, prewarp=w)
        np.testing.assert_allclose(stacked.Ad[c], single.Ad[0], rtol=1e-13)
        np.testing.assert_allclose(stacked.Dd[c], single.Dd[0], rtol=1e-13)
    # stepping two channels at once equals stepping each alone
    u = np.random.default_rng(8).standard_normal((50, 2, 2))
    both = stacked.run(stacked.equilibrium(0.0, 0.0), u[:, :, 0], u[:, :, 1])
    for c, A in enumerate((A1, A2)):
        single = bilinear(A, B, C, D, DT, prewarp=[300.0, 900.0][c])
        alone = single.run(single.equilibrium(0.0, 0.0), u[:, c, 0], u[:, c, 1])
        np.testing.assert_allclose(both[:, c], alone[:, 0], rtol=1e-12, atol=1e-14)


def test_shared_system_steps_any_number_of_channels():
    system = bilinear_tf(NUM, DEN, DT)
    state = system.equilibrium(np.zeros(3))
    assert state.x.shape == (3, system.nx)
    y = system.step(state, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(y[:, 0], system.Dd[0, 0, 0] * np.array([1.0, 2.0, 3.0]))


def test_connect_in_series_multiplies_responses():
    first = bilinear_tf(NUM, DEN, DT)
    second = bilinear_tf([1.0, 0.0], [1.0, 80.0], DT)
    # signals: 0 u, 1 first(u), 2 second(first(u)); outputs: [second(first(u)), u + first(u)]
    series = connect([first, second], [[[1.0]], [[0.0, 1.0]]], [[0, 0, 1.0], [1.0, 1.0, 0]], nu=1)
    omega = np.geomspace(1.0, 0.9 * NYQUIST, 50)
    h1 = first.frequency_response(omega)[0, 0, 0]
    h2 = second.frequency_response(omega)[0, 0, 0]
    resp = series.frequency_response(omega)[0, :, 0]
    np.testing.assert_allclose(resp[0], h1 * h2, rtol=1e-9)
    np.testing.assert_allclose(resp[1], 1.0 + h1, rtol=1e-9)


def test_equilibrium_holds_a_constant_input_at_the_dc_gain():
    system = bilinear_tf(NUM, DEN, DT)
    state = system.equilibrium([0.5, -2.0])
    y = system.run(state, np.tile([0.5, -2.0], (20, 1)))
    np.testing.assert_allclose(y[:, :, 0], np.tile([0.5, -2.0], (20, 1)) * NUM[-1] / DEN[-1])


def test_step_checks_the_number_of_inputs():
    A, B, C, D = stable_system(9)
    system = bilinear(A, B, C, D, DT)
    with pytest.raises(ValueError, match="expected 2 inputs, got 1"):
        system.step(system.equilibrium(0.0, 0.0), np.zeros(1))


def test_matrices_are_read_only():
    system = bilinear_tf(NUM, DEN, DT)
    with pytest.raises(ValueError, match="read-only"):
        system.Ad[0, 0, 0] = 1.0


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), "fast"])
def test_bad_sampling_period(dt):
    with pytest.raises(ValueError, match=r"bilinear: dt must be a finite sampling period > 0 s"):
        bilinear_tf(NUM, DEN, dt)
    with pytest.raises(ValueError, match=r"DiscreteSystem: dt must be .*got"):
        DiscreteSystem([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt)
