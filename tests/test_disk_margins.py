"""Disk margins (issue 31): ddrobot.disk against the spinning satellite's closed form and
python-control, and the multiloop margin never above a loop-at-a-time one."""

from __future__ import annotations

import numpy as np
import pytest

from ddrobot import scenario as sc
from ddrobot.analysis import (
    LinearLoop,
    _loop_frequencies,
    disk_margins_of,
    linear_system,
    loop_margins,
    loop_response,
)
from ddrobot.disk import disk_figures, disk_margin_multiloop, disk_margin_siso, mu_upper_bound

A = 10.0  # the satellite's spin parameter (Doyle; Skogestad & Postlethwaite Example 3.8)


def _satellite(w: np.ndarray) -> np.ndarray:
    """L(jω) = 1/(s² + a²) [[s − a², a(s + 1)], [−a(s + 1), s − a²]] with K = I, shape (F, 2, 2)."""
    s = 1j * w
    num = np.empty((len(w), 2, 2), dtype=complex)
    num[:, 0, 0] = num[:, 1, 1] = s - A**2
    num[:, 0, 1], num[:, 1, 0] = A * (s + 1), -A * (s + 1)
    return num / (s**2 + A**2)[:, None, None]


def test_spinning_satellite_multiloop_disk_margin_is_small_where_each_loop_is_large() -> None:
    # Closed form: the closed loop is T = C/(s + 1), C = I + aJ (J = [[0, 1], [-1, 0]]), so
    # S − I/2 = ((s − 1)/2 · I − aJ)/(s + 1), a normal matrix: μ = σ̄ = ρ, at s = jω
    # max |(jω − 1)/2 ± ja| / |jω + 1|, largest at ω² + 2aω − 1 = 0. Seiler, Packard and Gahinet
    # (2020), "An introduction to disk margins", Fig. 14: α ≈ 0.0998, ±0.87 dB, ±5.7°.
    w_star = -A + np.sqrt(A**2 + 1)
    alpha = 1 / np.sqrt((0.25 + (w_star / 2 + A) ** 2) / (1 + w_star**2))
    w = np.sort(np.concatenate((np.logspace(-3, 3, 3001), [w_star])))
    w = w[np.abs(w - A) > 1e-9]  # L is infinite at ω = a (S is 0 there)
    s_multi = np.linalg.inv(np.eye(2)[None] + _satellite(w))
    got, at = disk_margin_multiloop(s_multi, w / (2 * np.pi))
    assert got == pytest.approx(alpha, rel=1e-9)
    assert 2 * np.pi * at == pytest.approx(w_star, rel=1e-9)
    fig = disk_figures(got)
    assert fig["gain_upper_db"] == pytest.approx(0.867, abs=1e-3)
    assert fig["gain_lower_db"] == pytest.approx(-0.867, abs=1e-3)
    assert fig["phase_deg"] == pytest.approx(5.71, abs=1e-2)
    # loop-at-a-time: broken at one input with the other closed, L_i = 1/s: |S_i − 1/2| = 1/2, α = 2
    for i in range(2):
        h = 1 / s_multi[:, i, i] - 1  # S_ii is the sensitivity of loop i with the other closed
        assert np.allclose(h, 1 / (1j * w), rtol=1e-8)
        each, _ = disk_margin_siso(h, w / (2 * np.pi))
        assert each == pytest.approx(2.0, rel=1e-9)
        upper = disk_figures(each)["gain_upper"]
        assert (upper is None or upper > 1e6) and disk_figures(each)["phase_deg"] == pytest.approx(90)


def test_siso_disk_margin_equals_python_controls() -> None:
    control = pytest.importorskip("control")  # a dev dependency: the reference
    loop = control.tf([2.0], [1.0, 3.0, 2.0, 0.0])  # k / (s (s + 1) (s + 2)): stable at k = 2
    w = np.logspace(-2, 2, 2000)
    h = control.frequency_response(loop, w).complex.ravel()
    ours = disk_figures(disk_margin_siso(h, w / (2 * np.pi))[0])
    alpha, dgm, dpm = control.disk_margins(loop, w, skew=0.0)
    assert ours["alpha"] == pytest.approx(float(alpha), rel=1e-9)
    assert ours["gain_upper_db"] == pytest.approx(float(dgm), rel=1e-9)
    assert ours["phase_deg"] == pytest.approx(float(dpm), rel=1e-9)


def test_mu_bound_between_spectral_radius_and_largest_singular_value() -> None:
    rng = np.random.default_rng(3)
    for n in (2, 3, 4):
        for _ in range(20):
            m = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
            mu = mu_upper_bound(m)
            assert np.abs(np.linalg.eigvals(m)).max() <= mu * (1 + 1e-9)
            assert mu <= np.linalg.svd(m, compute_uv=False)[0] * (1 + 1e-9)
            assert np.abs(np.diag(m)).max() <= mu * (1 + 1e-9)


def _random_loop(seed: int, n: int, states: int) -> LinearLoop | None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(states, states)) / np.sqrt(states)
    b, c = rng.normal(size=(states, n)), rng.normal(size=(n, states)) * 0.3
    closed = a + b @ c
    radius = np.abs(np.linalg.eigvals(closed)).max()
    a = a * 0.9 / radius  # a stable closed loop (A + BC scaled, with its B C part)
    c = c * 0.9 / radius
    if np.abs(np.linalg.eigvals(a + b @ c)).max() >= 1:
        return None
    z = np.zeros((states, n))
    return LinearLoop(a, b, c, z, z, np.arange(n), np.zeros((2, n)), 1e-3, z, np.ones(n), np.ones(n),
                      np.zeros((n, n)))  # fmt: skip


def test_multiloop_never_above_loop_at_a_time_on_random_stable_loops() -> None:
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import strategies as st

    freqs = np.logspace(-1, np.log10(499.0), 200)

    @hypothesis.settings(max_examples=30, deadline=None)
    @hypothesis.given(st.integers(0, 10_000), st.integers(2, 3), st.integers(2, 6))
    def check(seed: int, n: int, states: int) -> None:
        loop = _random_loop(seed, n, states)
        hypothesis.assume(loop is not None)
        d = disk_margins_of(loop, freqs, refine=0)
        assert d["stable"]
        for each in d["loop_at_a_time"]:
            assert d["multiloop"]["alpha"] <= each["alpha"] * (1 + 1e-9)

    check()


def test_paper_scenario_disk_margins_are_below_the_classical_and_multiloop_below_each() -> None:
    s = sc.resolve(sc.load(sc.PAPER_SCENARIO), {"controller.feedback": "model-correction"})
    loop = linear_system(s)
    freqs = _loop_frequencies(s, 300)
    d = disk_margins_of(loop, freqs, refine=41)
    assert d["stable"]
    for m, each in enumerate(d["loop_at_a_time"]):
        h = loop_response(loop.a, loop.b, loop.c, loop.dt, m, freqs)
        # the disk's gain-held phase margin bounds the classical one from below (a disk is inside
        # the region a phase-only perturbation explores)
        assert each["phase_deg"] <= loop_margins(h, freqs)["phase_deg"] + 1e-6
        assert d["multiloop"]["alpha"] <= each["alpha"]
    # the coupled arm (M12/M11 = -0.45): perturbing both loops at once costs margin
    assert d["multiloop"]["phase_deg"] < min(e["phase_deg"] for e in d["loop_at_a_time"])
    unstable = disk_margins_of(linear_system(sc.resolve(s, {"controller.feedback": "conventional"})), freqs)
    assert not unstable["stable"] and unstable["multiloop"]["alpha"] == 0.0
