"""Tests of the structured static H∞ design (tandemarm.control.hinf) and the published data."""

from __future__ import annotations

import control
import numpy as np
import pytest

from tandemarm import published as pub
from tandemarm.control import hinf
from tandemarm.control.analysis import spectral_abscissa
from tandemarm.control.composite import design_inner
from tandemarm.control.hinf import synthesis
from tandemarm.control.hinf.channels import objective_channels
from tandemarm.control.hinf.plant import check_plant, reduce

KEEP = [0, 1, 2, 3, 4, 5, 6, 7]  # the paper's states without psi


def _paper_reduced():
    plant, keep = reduce(
        check_plant(pub.A, pub.B, pub.C, hinf.paper_disturbance_matrix()),
        ("psi",), pub.STATE_NAMES)
    assert keep == KEEP
    return plant


def _lqr_start(plant):
    Kf, Kb = synthesis._lqr_start(plant, np.ones(8), np.ones(4), 20.0)
    return Kf, Kb


# ----------------------------------------------------------------------------- published
def test_published_shapes_and_names():
    assert pub.A.shape == (9, 9) and pub.B.shape == (9, 4)
    assert pub.KB.shape == (4, 9) and pub.KF.shape == (4, 4) and pub.C.shape == (4, 9)
    P = pub.plant()
    assert list(P.state_labels) == list(pub.STATE_NAMES)
    assert list(P.input_labels) == list(pub.INPUT_NAMES)
    assert list(P.output_labels) == ["u", "v", "w", "r"]
    assert pub.plant("x").noutputs == 9
    assert np.array_equal(pub.C @ np.arange(9.0), [0, 1, 2, 5])
    # kinematic rows: phi' = p, theta' = q, psi' = r; the psi column is zero
    assert np.array_equal(pub.A[6:, 3:6], np.eye(3)) and not pub.A[:, 8].any()
    with pytest.raises(ValueError):
        pub.A[0, 0] = 1.0  # read-only


def test_printed_controller_does_not_stabilize_but_swapped_columns_do():
    ev = pub.printed_inner_loop_eigenvalues("printed")
    assert ev.real.max() == pytest.approx(0.9388, abs=1e-4)
    assert pub.printed_inner_loop_eigenvalues("swap_columns_13").real.max() < 0
    assert pub.printed_inner_loop_eigenvalues("swap_rows_13").real.max() < 0
    cl = pub.inner_closed_loop()
    assert np.allclose(np.sort_complex(np.linalg.eigvals(cl.A)), np.sort_complex(ev))
    with pytest.raises(ValueError, match="variant"):
        pub.kf_variant("nope")


def test_pd_controller_dc_and_high_frequency():
    pd = pub.pd_controller(0.05)
    assert np.allclose(pd.dcgain(), np.diag(pub.PD_KP))
    # well above the filter pole: kp + kd/tau
    assert np.allclose(np.asarray(pd.D), np.diag(pub.PD_KP + pub.PD_KD / 0.05))
    with pytest.raises(ValueError, match="tau_d"):
        pub.pd_controller(0.0)


# ----------------------------------------------------------------------------- gradients
def test_subgradient_matches_central_differences_at_simple_peak():
    plant = _paper_reduced()
    weights = hinf.default_weights()
    chans = objective_channels(plant, weights, "stacked")
    Kf, Kb = _lqr_start(plant)
    K = np.hstack([Kf, -Kb])
    for ch in chans:
        _, w, G = ch.value_grad(K)
        A, B, C, D = ch.closed(K)
        # the peak is simple: a gap to the second singular value at w
        Tw = C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D
        s = np.linalg.svd(Tw, compute_uv=False)
        assert s[0] - s[1] > 1e-3 * s[0]
        rng = np.random.default_rng(1)
        h = 1e-6
        fd = np.zeros_like(K)
        for i in range(K.shape[0]):
            for j in range(K.shape[1]):
                E = np.zeros_like(K)
                E[i, j] = h
                fd[i, j] = (ch.value_grad(K + E, False)[0] - ch.value_grad(K - E, False)[0]) / (
                    2 * h)
        assert np.allclose(G, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
        d = rng.standard_normal(K.shape)
        dd = (ch.value_grad(K + h * d, False)[0] - ch.value_grad(K - h * d, False)[0]) / (2 * h)
        assert np.sum(G * d) == pytest.approx(dd, rel=1e-5)


def test_objective_gradient_with_pole_penalty_active():
    plant = _paper_reduced()
    chans = objective_channels(plant, hinf.default_weights(), "stacked")
    kf_mask, kb_mask = np.ones((4, 4), bool), np.ones((4, 8), bool)
    # max_pole small enough that the penalty is active at the LQR start
    prob = synthesis._Problem(plant, chans, kf_mask, kb_mask, max_pole=2.0, min_decay=1e-2,
                              pole_penalty=10.0)
    Kf, Kb = _lqr_start(plant)
    assert np.abs(prob.poles(Kf, Kb)).max() > 2.0
    th = prob.pack(Kf, Kb)
    _, g = prob.fg(th)
    rng = np.random.default_rng(2)
    for _ in range(3):
        d = rng.standard_normal(th.size)
        h = 1e-6
        dd = (prob.fg(th + h * d, False)[0] - prob.fg(th - h * d, False)[0]) / (2 * h)
        assert g @ d == pytest.approx(dd, rel=1e-4)


# ----------------------------------------------------------------------------- synthesis
@pytest.fixture(scope="module")
def paper_design():
    return design_inner(n_starts=3, seed=0, max_iter=150)


@pytest.mark.slow
def test_paper_design_stabilizes_and_meets_what_it_reports(paper_design):
    r = paper_design
    assert r.Kb.shape == (4, 9) and r.Kf.shape == (4, 4)
    assert not r.Kb[:, 8].any()  # psi is left to the outer loop
    Acl = (pub.A - pub.B @ (r.Kb + r.Kf @ pub.C))[np.ix_(KEEP, KEEP)]
    assert spectral_abscissa(Acl) < -1e-2
    assert np.allclose(np.sort_complex(np.linalg.eigvals(Acl)), np.sort_complex(r.poles))
    # re-evaluate every constraint independently: stability first, then control.norm
    T = hinf.closed_loop_channels(pub.A[np.ix_(KEEP, KEEP)], pub.B[KEEP], pub.C[:, KEEP],
                                  r.Kb[:, KEEP], r.Kf,
                                  Bf=hinf.paper_disturbance_matrix()[KEEP])
    W = hinf.default_weights()
    for name, _, _, wname in hinf.CONSTRAINTS:
        WT = getattr(W, wname) * T["T_" + name.split("_")[1]]
        assert np.all(np.linalg.eigvals(WT.A).real < 0)
        ref = control.norm(WT, "inf", tol=1e-10)  # slycot ab13dd
        # ab13dd can miss a flat peak near infinite frequency by ~1e-5 (seen on Wu*T_ru):
        # take the larger of it and a dense frequency sweep as the reference
        grid = np.logspace(-3, 3, 3001)
        sweep = np.max(np.linalg.svd(WT(1j * grid).transpose(2, 0, 1), compute_uv=False))
        assert r.norms[name] >= max(ref, sweep) * (1 - 1e-9)
        assert r.norms[name] == pytest.approx(max(ref, sweep), rel=1e-6)
        if r.constraints_met[name]:
            assert max(ref, sweep) < 1.0
    # the objective bounds each constraint (they are sub-blocks of its channels)
    assert max(r.norms.values()) <= r.gamma * (1 + 1e-9)
    # the full-order bound is below the structured value on the same problem
    assert r.gamma_full <= r.gamma_reg * (1 + 1e-6)
    assert r.ratio >= 1 - 1e-6
    assert r.n_starts == 3 and len(r.start_gammas) == 3


@pytest.mark.slow
def test_paper_design_margins(paper_design):
    from tandemarm.control.analysis import loop_margins

    r = paper_design
    L = hinf.loop_transfer(pub.A[np.ix_(KEEP, KEEP)], pub.B[KEEP], pub.C[:, KEEP],
                           r.Kb[:, KEEP], r.Kf, input_names=pub.INPUT_NAMES)
    m = loop_margins(L)
    assert m.closed_loop_stable
    assert all(c.disk_alpha > 0 for c in m.channels)


def test_first_order_plant_structured_reaches_full_order():
    # SISO unstable first-order plant, first-order tracking and roll-off weights.
    W = hinf.Weights.diagonal(
        We=[hinf.tracking_weight(1.0, 2.0, 0.1)], Wb=[hinf.rolloff_weight(4.0, 1.25, 0.2)],
        Wf=[hinf.lowpass_weight(1.0, 2.0)], Wu=[0.4])
    r = hinf.synthesize([[0.5]], [[2.0]], [[1.0]], W, n_starts=3, hinfsyn_check=True)
    assert r.gamma_full <= r.gamma_reg * (1 + 1e-6)
    assert r.gamma <= 1.02 * r.gamma_full
    # independent full-order value from SLICOT SB10AD (noise-regularized)
    assert r.gamma_hinfsyn == pytest.approx(r.gamma_full, rel=1e-4)


@pytest.mark.slow
def test_full_information_bound_matches_hinfsyn_on_paper_plant():
    kw = dict(Bf=hinf.paper_disturbance_matrix(), outer_states=("psi",),
              state_names=pub.STATE_NAMES, gamma_hint=[1.0, 1.0])
    W = hinf.default_weights()
    g_fi = hinf.full_order_gamma(pub.A, pub.B, pub.C, W, method="fi", **kw)
    g_hs = hinf.full_order_gamma(pub.A, pub.B, pub.C, W, method="hinfsyn", **kw)
    # hinfsyn solves a slightly harder (noise-regularized) problem: at or above, and close
    assert g_fi <= g_hs * (1 + 1e-6)
    assert g_hs == pytest.approx(g_fi, rel=1e-4)


def test_max_objective_is_the_largest_constraint():
    W = hinf.Weights.diagonal(
        We=[hinf.tracking_weight(1.0, 2.0, 0.1)], Wb=[hinf.rolloff_weight(4.0, 1.25, 0.2)],
        Wf=[hinf.lowpass_weight(1.0, 2.0)], Wu=[0.4])
    A, B, C = [[0.0, 1.0], [2.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]]
    r = hinf.synthesize(A, B, C, W, n_starts=2, objective="max", full_order=False)
    assert r.gamma == pytest.approx(max(r.norms.values()), rel=1e-8)
    assert set(r.channel_norms) == {c[0] for c in hinf.CONSTRAINTS}


def test_generalized_plants_signals():
    P = hinf.generalized_plants(pub.A, pub.B, pub.C, hinf.default_weights(),
                                Bf=hinf.paper_disturbance_matrix())
    assert len(P) == 2
    assert P[0].ninputs == 4 + 4 and P[1].ninputs == 6 + 4
    assert P[0].noutputs == 12 + 4 + 9
    assert "We*e[0]" in P[0].output_labels and "u[3]" in P[0].input_labels


# ----------------------------------------------------------------------------- bad input
def test_bad_weight_dimensions():
    W = hinf.default_weights()
    bad = hinf.Weights(We=control.ss(control.tf([1.0], [1.0, 1.0])) * np.eye(3), Wb=W.Wb,
                       Wf=W.Wf, Wu=W.Wu)
    with pytest.raises(ValueError, match=r"weight We must be 4×4"):
        hinf.synthesize(pub.A, pub.B, pub.C, bad, n_starts=1)
    unstable = hinf.Weights(We=W.We, Wb=W.Wb, Wf=W.Wf,
                            Wu=control.ss(control.tf([1.0], [1.0, -1.0])))
    with pytest.raises(ValueError, match="weight Wu must be stable"):
        hinf.synthesize(pub.A, pub.B, pub.C, unstable, n_starts=1)
    with pytest.raises(ValueError, match="weights must be"):
        hinf.synthesize(pub.A, pub.B, pub.C, "weights", n_starts=1)


def test_unstabilizable_plant_is_rejected():
    A = np.diag([1.0, -2.0])
    B = np.array([[0.0], [1.0]])  # the unstable mode at +1 is not reachable
    W = hinf.Weights.diagonal(We=[0.5], Wb=[0.5], Wf=[0.5], Wu=[0.5])
    with pytest.raises(ValueError, match="not stabilizable"):
        hinf.synthesize(A, B, [[1.0, 1.0]], W, n_starts=1)


def test_bad_plant_dimensions_and_outer_state():
    W = hinf.default_weights()
    with pytest.raises(ValueError, match="B must have 9 rows"):
        hinf.synthesize(pub.A, pub.B[:8], pub.C, W)
    with pytest.raises(ValueError, match="C must have 9 columns"):
        hinf.synthesize(pub.A, pub.B, pub.C[:, :8], W)
    with pytest.raises(ValueError, match="outer loop"):
        hinf.synthesize(pub.A, pub.B, pub.C, W, outer_states=("theta",),
                        state_names=pub.STATE_NAMES)
    with pytest.raises(ValueError, match="not a state name"):
        hinf.synthesize(pub.A, pub.B, pub.C, W, outer_states=("yaw",),
                        state_names=pub.STATE_NAMES)
    with pytest.raises(ValueError, match="objective"):
        hinf.synthesize(pub.A, pub.B, pub.C, W, objective="sum", outer_states=(8,))
