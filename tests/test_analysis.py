"""Tests of tandemarm.control.analysis against python-control/slycot and analytic results."""

from __future__ import annotations

import control
import numpy as np
import pytest

from tandemarm.control.analysis import (
    disk_gain_phase,
    hinf_norm,
    loop_margins,
    sigma_max,
    spectral_abscissa,
)


def _random_stable(rng, n, p, m, *, damping="any", feedthrough=True):
    """Random stable (A, B, C, D): real and complex poles, optionally lightly damped."""
    blocks = []
    k = 0
    while k < n:
        if k + 1 < n and rng.random() < 0.6:
            wn = 10 ** rng.uniform(-1, 1.5)
            zeta = 10 ** rng.uniform(-3, -1) if damping == "light" else rng.uniform(0.01, 1.0)
            s, w = -zeta * wn, wn * np.sqrt(max(1 - zeta**2, 1e-6))
            blocks.append(np.array([[s, w], [-w, s]]))
            k += 2
        else:
            blocks.append(np.array([[-(10 ** rng.uniform(-1.5, 1.5))]]))
            k += 1
    Ad = np.zeros((n, n))
    i = 0
    for b in blocks:
        Ad[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    T = rng.standard_normal((n, n)) + 3 * np.eye(n)
    A = T @ Ad @ np.linalg.inv(T)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    D = rng.standard_normal((p, m)) if feedthrough and rng.random() < 0.5 else np.zeros((p, m))
    return A, B, C, D


@pytest.mark.parametrize("seed", range(24))
def test_hinf_norm_matches_slycot_ab13dd(seed):
    rng = np.random.default_rng(seed)
    n, p, m = int(rng.integers(1, 13)), int(rng.integers(1, 5)), int(rng.integers(1, 5))
    A, B, C, D = _random_stable(rng, n, p, m, damping="light" if seed % 3 == 0 else "any")
    sys = control.ss(A, B, C, D)
    gamma, w = hinf_norm(sys)
    ref = control.norm(sys, "inf", tol=1e-12)  # slycot ab13dd
    assert abs(gamma - ref) <= 1e-6 * ref
    # the peak frequency is where the norm is reached
    assert sigma_max(sys, w) == pytest.approx(gamma, rel=1e-9)


def test_hinf_norm_analytic_second_order():
    wn, zeta = 2.0, 0.05
    sys = control.tf([wn**2], [1, 2 * zeta * wn, wn**2])
    gamma, w = hinf_norm(sys)
    assert gamma == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-10)
    assert w == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-6)


def test_hinf_norm_first_order_and_feedthrough():
    assert hinf_norm(control.tf([3.0], [1.0, 2.0]))[0] == pytest.approx(1.5, rel=1e-12)
    # high-pass: the supremum is D, reached at infinite frequency
    g, w = hinf_norm(control.tf([2.0, 0.0], [1.0, 1.0]))
    assert g == pytest.approx(2.0, rel=1e-9)
    assert w == np.inf or w > 1e3
    # a static gain
    assert hinf_norm((np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)),
                      np.diag([1.0, 4.0])))[0] == pytest.approx(4.0)


def test_hinf_norm_unstable_is_inf_unlike_control_norm():
    sys = control.tf([1.0], [1.0, -1.0])  # pole at +1
    assert hinf_norm(sys)[0] == np.inf
    # python-control returns the L-infinity norm (1.0) here: the pitfall we avoid
    assert np.isfinite(control.norm(sys, "inf"))
    assert hinf_norm(control.tf([1.0], [1.0, 0.0, 1.0]))[0] == np.inf  # poles on the axis


def test_spectral_abscissa():
    assert spectral_abscissa(np.diag([-1.0, -3.0])) == pytest.approx(-1.0)
    assert spectral_abscissa([[0.0, 1.0], [-1.0, 0.1]]) == pytest.approx(0.05)
    assert spectral_abscissa(np.zeros((0, 0))) == -np.inf
    with pytest.raises(ValueError, match="square"):
        spectral_abscissa(np.zeros((2, 3)))


def test_loop_margins_third_order_analytic():
    # L = 2/(s+1)^3: phase crossover at sqrt(3) with |L| = 1/4 (12.04 dB),
    # gain crossover at sqrt(2^(2/3) - 1) with PM = 180 - 3 atan(w).
    L = control.ss(control.tf([2.0], [1, 3, 3, 1]))
    m = loop_margins(L)
    c = m.channels[0]
    assert m.closed_loop_stable
    assert c.phase_crossover_freqs == pytest.approx([np.sqrt(3.0)], rel=1e-9)
    assert c.gm_upper_db == pytest.approx(20 * np.log10(4.0), rel=1e-9)
    wgc = np.sqrt(2 ** (2 / 3) - 1)
    assert c.gain_crossover_freqs == pytest.approx([wgc], rel=1e-9)
    assert c.pm_deg == pytest.approx(180 - 3 * np.degrees(np.arctan(wgc)), rel=1e-9)
    gm, pm = control.stability_margins(L)[:2]
    assert 20 * np.log10(gm) == pytest.approx(c.gm_upper_db, rel=1e-6)
    assert pm == pytest.approx(c.pm_deg, rel=1e-6)


def test_loop_margins_finds_every_crossing():
    # A lightly damped resonance makes |L| cross 1 three times and the phase cross -180 twice.
    L = control.ss(control.tf([2.0], [1.0, 1.0]) * control.tf([1.0, 0.02, 4.0], [1, 0.4, 4])
                   * control.tf([25.0], [1.0, 0.5, 25.0]) * control.tf([1.0], [0.05, 1.0]))
    m = loop_margins(L)
    c = m.channels[0]
    wd = np.logspace(-3, 3, 20001)
    resp = np.asarray(L(1j * wd))
    g = np.abs(resp) - 1
    ref_gc = wd[:-1][np.sign(g[:-1]) != np.sign(g[1:])]
    assert len(c.gain_crossover_freqs) == len(ref_gc) >= 2
    assert np.allclose(c.gain_crossover_freqs, ref_gc, rtol=2e-3)
    h = resp.imag
    pc = (np.sign(h[:-1]) != np.sign(h[1:])) & (resp[:-1].real < 0)
    ref_pc = wd[:-1][pc]
    assert len(c.phase_crossover_freqs) == len(ref_pc)
    assert np.allclose(c.phase_crossover_freqs, ref_pc, rtol=2e-3)
    for wc, pmv in zip(c.gain_crossover_freqs, c.phase_margins_deg, strict=True):
        assert np.abs(L(1j * wc)) == pytest.approx(1.0, rel=1e-8)
        assert pmv == pytest.approx(np.degrees(np.angle(-L(1j * wc))), abs=1e-8)


@pytest.mark.heavy
def test_disk_margin_matches_formula_and_control():
    L = control.ss(control.tf([4.0], [1, 2, 3, 1]))
    m = loop_margins(L)
    c = m.channels[0]
    w = np.logspace(-3, 3, 200001)
    Lw = np.array(L(1j * w))
    alpha_grid = 1 / np.max(np.abs((1 - Lw) / (2 * (1 + Lw))))
    assert c.disk_alpha == pytest.approx(alpha_grid, rel=1e-6)
    assert c.disk_alpha <= alpha_grid * (1 + 1e-12)  # exact peak is never below the grid's
    dm, dgm, dpm = control.disk_margins(L, np.logspace(-3, 3, 20001))
    assert c.disk_alpha == pytest.approx(dm, rel=1e-4)
    assert c.disk_gm_db == pytest.approx(dgm, rel=1e-3)
    assert c.disk_pm_deg == pytest.approx(dpm, rel=1e-3)
    assert m.multiloop_disk_alpha == pytest.approx(dm, rel=1e-3)


def test_disk_gain_phase_formula():
    gm, pm = disk_gain_phase(1.0)
    assert gm == pytest.approx(20 * np.log10(3.0))
    assert pm == pytest.approx(2 * np.degrees(np.arctan(0.5)))
    assert disk_gain_phase(2.0)[0] == np.inf


def test_loop_at_a_time_on_diagonal_loop_equals_siso():
    L1 = control.tf([2.0], [1, 3, 3, 1])
    L2 = control.tf([5.0], [1, 2, 0])
    L = control.ss(control.append(control.ss(L1), control.ss(L2)))
    m = loop_margins(L, names=["a", "b"])
    for c, Li in zip(m.channels, (L1, L2), strict=True):
        ci = loop_margins(control.ss(Li)).channels[0]
        assert c.name in ("a", "b")
        assert c.pm_deg == pytest.approx(ci.pm_deg, rel=1e-8)
        assert c.gm_upper_db == pytest.approx(ci.gm_upper_db, rel=1e-8) or (
            c.gm_upper_db == ci.gm_upper_db == np.inf)
        assert c.disk_alpha == pytest.approx(ci.disk_alpha, rel=1e-8)
    # multiloop (μ upper bound on a grid) ≤ loop-at-a-time; equal for a diagonal loop
    assert m.multiloop_disk_alpha == pytest.approx(min(c.disk_alpha for c in m.channels),
                                                   rel=1e-6)


def test_loop_margins_coupled_loop_at_a_time():
    # Loop broken at input 0 with input 1 closed: compare with an explicit feedback() build.
    P = control.ss(control.tf([[[1.0], [0.5]], [[0.3], [2.0]]],
                              [[[1, 1], [1, 2]], [[1, 3], [1, 1, 1]]]))
    K = control.ss([], [], [], np.diag([3.0, 1.5]))
    L = control.ss(K * P)
    m = loop_margins(L)
    one = control.ss([], [], [], [[1.0]])
    L0 = control.ss(L[0, 0] - L[0, 1] * control.feedback(one, L[1, 1]) * L[1, 0])
    ref = loop_margins(L0).channels[0]
    c = m.channels[0]
    assert c.pm_deg == pytest.approx(ref.pm_deg, rel=1e-6)
    assert c.disk_alpha == pytest.approx(ref.disk_alpha, rel=1e-6)


def test_loop_margins_bad_input():
    with pytest.raises(ValueError, match="square"):
        loop_margins(control.ss(control.tf([[[1.0]], [[1.0]]], [[[1, 1]], [[1, 2]]])))
    with pytest.raises(ValueError, match="omega"):
        loop_margins(control.ss(control.tf([1.0], [1, 1])), omega=[1.0, 0.5])
    with pytest.raises(TypeError):
        hinf_norm("not a system")


def test_siso_response_by_schur_equals_python_control():
    """The Schur back substitution of the loop response equals python-control's frequency
    response of the same system (a random stable one with a lightly damped pair)."""
    from tandemarm.control.analysis import _siso_response

    rng = np.random.default_rng(7)
    n = 30
    A = rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    A[:2, :2] = [[-0.02, 3.0], [-3.0, -0.02]]  # a resonance at 3 rad/s, ζ ≈ 0.007
    b, c, d = rng.standard_normal(n), rng.standard_normal(n), 0.3
    w = np.logspace(-2, 2, 400)
    ref = control.ss(A, b[:, None], c[None, :], [[d]])(1j * w)
    got = _siso_response(A, b, c, d, w)
    np.testing.assert_allclose(got, np.ravel(ref), rtol=1e-10, atol=1e-12)
    assert _siso_response(np.zeros((0, 0)), b[:0], c[:0], d, w).tolist() == [d] * w.size
