"""Tests of the frequency-domain identification toolkit (tandemarm.ident, paper section 2.4).

References used here are independent of the code under test: scipy's Welch/CSD estimates,
the Hilbert-transform instantaneous frequency, closed-form responses of first-order systems,
the exact frequency response ``C (jωI − A)⁻¹ B`` of the simulated truth, finite differences,
and numbers computed by hand.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.signal

from tandemarm.ident import (
    ModelStructure,
    chirp,
    cifer_cost,
    coherence_weight,
    cross_spectra,
    estimate_frf,
    filtered_square_wave,
    fit_points,
    fit_state_space,
    instantaneous_frequency,
    log_bands,
    model_cost,
    model_frf,
    piecewise_sweep,
    simulate_linear,
    theil_inequality,
    validate_time_domain,
)
from tandemarm.ident import fit as fitmod
from tandemarm.ident.fit import wrap_deg

# --------------------------------------------------------------------------- the test system
# Two coupled second-order axes: x = [a1, r1, a2, r2] (angles and rates), outputs the rates,
# kinematic rows fixed (a1' = r1, a2' = r2). Modes: ζ ≈ 0.5 at 1.9 and 3.1 rad/s.
A_TRUE = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-4.0, -2.0, 0.0, 0.5],
                   [0.0, 0.0, 0.0, 1.0],
                   [0.0, -0.6, -9.0, -3.0]])
B_TRUE = np.array([[0.0, 0.0], [2.0, 0.3], [0.0, 0.0], [-0.4, 1.5]])
C_TRUE = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
A_FREE = np.zeros((4, 4), bool)
for _ij in [(1, 0), (1, 1), (1, 3), (3, 1), (3, 2), (3, 3)]:
    A_FREE[_ij] = True
B_FREE = B_TRUE != 0
THETA_TRUE = np.concatenate([A_TRUE[A_FREE], B_TRUE[B_FREE]])
DT = 0.01
OMEGA = np.geomspace(0.6, 20.0, 100)  # inside the swept band (0.05–5 Hz) with margin


def _sweep_records(K, noise, seed, T=120.0):
    """One sweep per input channel through ``u = δ − K x``; returns the actual u and noisy y."""
    rng = np.random.default_rng(seed)
    Acl = A_TRUE - B_TRUE @ K
    us, ys = [], []
    for ch in range(2):
        t, d = chirp(0.05, 5.0, T, DT, amplitude=1.0, n_dwell=1.0, pad=5.0)
        D = np.zeros((t.size, 2))
        D[:, ch] = d
        _, _, x = scipy.signal.lsim((Acl, B_TRUE, np.eye(4), np.zeros((4, 2))), D, t)
        u = D - x @ K.T
        y = x @ C_TRUE.T
        y = y + noise * np.std(y, axis=0) * rng.standard_normal(y.shape)
        us.append(u)
        ys.append(y)
    return us, ys


def _structure():
    A0, B0 = A_TRUE.copy(), B_TRUE.copy()
    A0[A_FREE] *= 1.3  # start 30 % off
    B0[B_FREE] *= 0.7
    return ModelStructure(A0, B0, C_TRUE, A_free=A_FREE, B_free=B_FREE,
                          state_names=("a1", "r1", "a2", "r2"), input_names=("d1", "d2"),
                          output_names=("r1", "r2"))


@pytest.fixture(scope="module")
def open_loop_fit():
    us, ys = _sweep_records(np.zeros((2, 4)), noise=0.3, seed=0)
    frf = estimate_frf(us, ys, DT, OMEGA, input_names=("d1", "d2"), output_names=("r1", "r2"))
    return frf, fit_state_space(frf, _structure())


# --------------------------------------------------------------------------- excitation
def test_chirp_frequency_range_and_amplitude():
    f0, f1, T, A = 0.2, 4.0, 60.0, 0.7
    t, u = chirp(f0, f1, T, DT, amplitude=A, sweep="log", n_dwell=2.0, taper=0.05)
    assert t.size == u.size == round(T / DT) + 1 and np.allclose(np.diff(t), DT)
    assert np.max(np.abs(u)) <= A and np.max(np.abs(u)) > 0.99 * A
    assert u[0] == 0.0 and abs(u[-1]) < 1e-12  # starts and ends at trim
    # instantaneous frequency from the phase of the analytic signal (independent of the law)
    phase = np.unwrap(np.angle(scipy.signal.hilbert(u)))
    f_inst = np.gradient(phase, DT) / (2 * np.pi)
    core = (t > 0.1 * T) & (t < 0.98 * T)  # away from the ends of the Hilbert transform
    law = instantaneous_frequency(t, f0, f1, T, sweep="log", n_dwell=2.0)
    assert np.allclose(f_inst[core], law[core], rtol=0.03)
    dwell = (t > 4.0) & (t < 8.0)  # inside the 10 s dwell, after the taper
    assert np.allclose(f_inst[dwell], f0, rtol=0.05)
    assert law[0] == f0 and law[-1] == pytest.approx(f1, rel=1e-12)
    assert f_inst[core].max() == pytest.approx(law[core].max(), rel=0.03)
    assert law[core].max() > 0.9 * f1 and f_inst[core].max() <= 1.03 * f1
    # the other laws meet the requested endpoints exactly
    for kind in ("linear", "tischler"):
        f_end = instantaneous_frequency([2.0 / f0, T], f0, f1, T, sweep=kind)
        assert f_end == pytest.approx([f0, f1], rel=1e-12)
        _, uk = chirp(f0, f1, T, DT, amplitude=A, sweep=kind)
        assert np.max(np.abs(uk)) <= A


def test_chirp_padding_and_piecewise_sweep():
    t, u = chirp(0.5, 2.0, 10.0, DT, pad=2.0)
    n_pad = round(2.0 / DT)
    assert t.size == round(10.0 / DT) + 1 + 2 * n_pad
    assert not np.any(u[:n_pad]) and not np.any(u[-n_pad:])
    bands = log_bands(0.1, 8.0, 3, overlap=0.1)
    assert bands[0][0] == pytest.approx(0.1) and bands[-1][1] == pytest.approx(8.0)
    for (lo0, hi0), (lo1, hi1) in itertools.pairwise(bands):
        assert lo1 < hi0 and lo0 < lo1 and hi0 < hi1  # contiguous, slightly overlapping
    t, u = piecewise_sweep(bands, [40.0, 20.0, 10.0], DT, amplitudes=[1.0, 0.5, 0.25], gap=1.0)
    assert t.size == sum(round(d / DT) + 1 for d in (40, 20, 10)) + 2 * round(1.0 / DT)
    assert np.max(np.abs(u)) <= 1.0
    f, P = scipy.signal.welch(u, fs=1 / DT, nperseg=4096)
    inside = (f >= 0.05) & (f <= 12.0)
    assert P[inside].sum() > 0.99 * P.sum()
    # each segment sweeps its own band: the last one has no energy below its band
    seg3 = u[-(round(10.0 / DT) + 1):]
    f3, P3 = scipy.signal.welch(seg3, fs=1 / DT, nperseg=512)
    assert P3[f3 < 0.5 * bands[2][0]].sum() < 0.02 * P3.sum()


def test_filtered_square_waves_are_bipolar_band_limited_and_seeded():
    f_cut = 1.5
    _, u = filtered_square_wave(20.0, DT, f_cut, amplitude=0.4, kind="multistep",
                                steps=(3, 2, 1, 1), pulse_width=1.0, pad=2.0)
    assert np.max(np.abs(u)) == pytest.approx(0.4)
    # signs at the pulse centres follow + − + −
    centres = 2.0 + np.array([1.5, 4.0, 5.5, 6.5])
    assert np.array_equal(np.sign(u[np.round(centres / DT).astype(int)]), [1, -1, 1, -1])
    assert abs(u[0]) < 1e-3 and abs(u[-1]) < 1e-3
    for seed in (1, 2):
        _, r = filtered_square_wave(200.0, DT, f_cut, kind="random", seed=seed)
        assert r.max() > 0.6 and r.min() < -0.6 and np.max(np.abs(r)) == pytest.approx(1.0)
        assert 0.3 < np.mean(r > 0) < 0.7
        f, P = scipy.signal.welch(r, fs=1 / DT, nperseg=2048)
        assert P[f > 3 * f_cut].sum() < 1e-4 * P.sum()  # band-limited by the Butterworth
    a = filtered_square_wave(30.0, DT, f_cut, kind="random", seed=7)[1]
    b = filtered_square_wave(30.0, DT, f_cut, kind="random", seed=7)[1]
    c = filtered_square_wave(30.0, DT, f_cut, kind="random", seed=8)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(f_min=2.0, f_max=1.0), "below f_max"),
        (dict(f_min=1.0, f_max=1.0), "below f_max"),
        (dict(f_max=60.0), "Nyquist"),
        (dict(duration=0.0), "duration"),
        (dict(duration=-5.0), "duration"),
        (dict(dt=0.0), "dt"),
        (dict(amplitude=-1.0), "amplitude"),
        (dict(n_dwell=20.0), "dwell"),
        (dict(taper=0.5), "taper"),
        (dict(sweep="cubic"), "sweep"),
        (dict(f_min=-0.1), "f_min"),
    ],
)
def test_chirp_bad_arguments(kwargs, match):
    args = dict(f_min=0.1, f_max=5.0, duration=30.0, dt=DT)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        chirp(args.pop("f_min"), args.pop("f_max"), args.pop("duration"), args.pop("dt"),
              **args)


def test_other_excitation_bad_arguments():
    with pytest.raises(ValueError, match="Nyquist"):
        filtered_square_wave(10.0, DT, 60.0)
    with pytest.raises(ValueError, match="kind"):
        filtered_square_wave(10.0, DT, 1.0, kind="sine")
    with pytest.raises(ValueError, match="longer than duration"):
        filtered_square_wave(5.0, DT, 1.0, pulse_width=1.0)
    with pytest.raises(ValueError, match="min_hold"):
        filtered_square_wave(5.0, DT, 1.0, kind="random", min_hold=2.0, max_hold=1.0)
    with pytest.raises(ValueError, match="band 1"):
        piecewise_sweep([(0.1, 1.0), (1.0, 80.0)], 30.0, DT)
    with pytest.raises(ValueError, match="durations"):
        piecewise_sweep([(0.1, 1.0), (1.0, 2.0)], [10.0, 10.0, 10.0], DT)
    with pytest.raises(ValueError, match="n_bands"):
        log_bands(0.1, 1.0, 0)


# --------------------------------------------------------------------------- spectra, FRF
def test_cross_spectra_match_scipy_welch_and_csd():
    rng = np.random.default_rng(3)
    N, L = 6000, 400
    u = rng.standard_normal((N, 2))
    y = np.column_stack([u[:, 0] + 0.5 * np.roll(u[:, 1], 4), rng.standard_normal(N)])
    f, Pxy = scipy.signal.csd(u[:, 1], y[:, 0], fs=1 / DT, nperseg=L, noverlap=L // 2)
    _, Puu = scipy.signal.welch(u[:, 0], fs=1 / DT, nperseg=L, noverlap=L // 2)
    sel = slice(3, 120)
    sp = cross_spectra(u, y, DT, 2 * np.pi * f[sel], L * DT, overlap=0.5)
    assert np.allclose(sp.S_yu[:, 0, 1], Pxy[sel], rtol=1e-10, atol=1e-12)
    assert np.allclose(sp.S_uu[:, 0, 0].real, Puu[sel], rtol=1e-10)
    assert sp.n_segments == 1 + (N - L) // (L // 2)
    assert 0.9 * sp.n_segments < sp.n_eff <= sp.n_segments  # Welch: 50 % Hann ≈ 0.95 K


def test_conditioned_frf_in_closed_loop_beats_siso_ratios():
    """Correlated inputs (feedback): H = S_yu S_uu⁻¹ recovers the plant, ratios do not."""
    K = np.array([[0.5, 0.8, 0.0, 0.3], [0.2, 0.3, 0.0, 0.6]])
    us, ys = _sweep_records(K, noise=0.0, seed=0)
    om = np.geomspace(0.8, 15.0, 40)
    frf = estimate_frf(us, ys, DT, om)
    H_true = model_frf(A_TRUE, B_TRUE, C_TRUE, None, om)
    err = np.abs(frf.H - H_true) / np.abs(H_true)
    assert np.nanmax(err) < 0.05
    sp = cross_spectra(us, ys, DT, om, frf.windows[0])
    H_siso = (sp.S_yu / np.einsum("fjj->fj", sp.S_uu)[:, None, :]).transpose(1, 2, 0)
    assert np.max(np.abs(H_siso - H_true) / np.abs(H_true)) > 0.3
    # multiple coherence ≥ every ordinary coherence of that output (a property of γ²)
    assert np.all(frf.multiple_coherence + 1e-9 >= np.nanmax(frf.ordinary_coherence, axis=1))
    # per-window use respects the minimum number of periods in a window
    for k, w in enumerate(frf.windows):
        periods = 2.0 if k == 0 else 4.0
        assert not np.any(frf.window_valid[k] & (om < 2 * np.pi * periods / w))
    assert np.all(np.isnan(frf.window_H[-1][..., om < 2 * np.pi * 4.0 / frf.windows[-1]]))
    # helpers
    assert np.allclose(frf.magnitude_db(), 20 * np.log10(np.abs(frf.H)))
    assert np.allclose(frf.phase_deg(), np.angle(frf.H, deg=True))
    assert frf.index("y1", "u0") == (1, 0)
    for comp in ("weighted", "min_error"):
        other = estimate_frf(us, ys, DT, om, composite=comp)
        assert np.nanmax(np.abs(other.H - H_true) / np.abs(H_true)) < 0.06


def test_coherence_drops_where_noise_dominates():
    """Strong measurement noise above 4 Hz: γ² (and W_γ) fall there, the fit points avoid it."""
    rng = np.random.default_rng(5)
    t, u = chirp(0.05, 8.0, 100.0, DT, pad=5.0, n_dwell=1.0)
    y = simulate_linear(([[-2.0]], [[4.0]], [[1.0]], [[0.0]]), t, u)[:, 0]
    sos = scipy.signal.butter(6, 4.0, btype="high", fs=1 / DT, output="sos")
    y_noisy = y + 5.0 * np.std(y) * scipy.signal.sosfilt(sos, rng.standard_normal(t.size))
    om = np.geomspace(0.6, 45.0, 80)
    frf = estimate_frf(u, y_noisy, DT, om)
    g2 = frf.coherence[0, 0]
    low, high = om < 12.0, om > 35.0
    assert np.allclose(frf.coherence, frf.ordinary_coherence, atol=1e-9)  # one input
    assert np.nanmin(g2[low]) > 0.9
    assert np.nanmean(g2[high]) < 0.3
    w = coherence_weight(g2)
    assert np.nanmean(w[high]) < 0.25 * np.nanmean(w[low])
    assert np.all(frf.random_error[0, 0, high] > 5 * np.nanmax(frf.random_error[0, 0, low]))
    idx = fit_points(om, g2, min_coherence=0.6, n_points=20)
    assert om[idx].max() < 35.0 and idx.size >= 15
    clean = estimate_frf(u, y, DT, om)  # without the noise the coherence stays high
    assert np.nanmean(clean.coherence[0, 0, high]) > 0.9


def test_frf_bad_arguments():
    u = np.zeros((1000, 2))
    y = np.zeros((999, 1))
    with pytest.raises(ValueError, match="samples"):
        estimate_frf(u, y, DT, [1.0])
    with pytest.raises(ValueError, match="Nyquist"):
        estimate_frf(u, np.zeros((1000, 1)), DT, [400.0])
    with pytest.raises(ValueError, match="longer than every record"):
        cross_spectra(u, np.zeros((1000, 1)), DT, [1.0], 20.0)
    with pytest.raises(ValueError, match="composite"):
        estimate_frf(u, np.zeros((1000, 1)), DT, [1.0], composite="mean")
    with pytest.raises(ValueError, match="records"):
        estimate_frf([u, u], [np.zeros((1000, 1))], DT, [1.0])
    with pytest.raises(ValueError, match="NaN"):
        estimate_frf(np.full(1000, np.nan), np.zeros(1000), DT, [1.0])


# --------------------------------------------------------------------------- cost, fit
def test_coherence_weight_and_cifer_cost_by_hand():
    # W_γ = [1.58 (1 − e^(−γ²))]²: γ² = 0.5 → (1.58 × 0.3934693)² = 0.3864880
    # (the e^(−γ⁴) bug would give (1.58 × 0.2211992)² = 0.1221449)
    assert coherence_weight(0.5) == pytest.approx(0.3864880, rel=1e-6)
    assert coherence_weight(1.0) == pytest.approx(0.9975025, rel=1e-6)
    assert wrap_deg(340.0) == pytest.approx(-20.0) and wrap_deg(-190.0) == pytest.approx(170.0)

    def h(db, deg):
        return 10 ** (db / 20) * np.exp(1j * np.deg2rad(deg))

    data = [h(0, -90), h(-6, -170), h(-20, 150)]
    model = [h(2, -80), h(-7, 170), h(-17, 155)]
    g2 = [1.0, 0.8, 0.6]
    # by hand: Δ|G| = 2, −1, 3 dB; Δ∠G = 10, −20 (340 wrapped), 5 deg
    #   W_γ = 0.9975025, 0.7570048, 0.5081945
    #   terms: 0.9975025 (4 + 0.01745·100) = 5.730652
    #          0.7570048 (1 + 0.01745·400) = 6.040898
    #          0.5081945 (9 + 0.01745·25)  = 4.795450
    #   J = 20/3 × 16.567000 = 110.4467
    assert cifer_cost(data, model, g2) == pytest.approx(110.4467, rel=1e-5)
    assert cifer_cost(data, data, g2) == 0.0
    with pytest.raises(ValueError, match="equal"):
        cifer_cost(data, model[:2], g2)


def test_fit_jacobian_matches_finite_differences(open_loop_fit):
    frf, _ = open_loop_fit
    st = ModelStructure(A_TRUE, B_TRUE, C_TRUE, A_free=A_FREE, B_free=B_FREE,
                        delay_free=[True, False], delays=[0.01, 0.0],
                        input_names=("d1", "d2"), output_names=("r1", "r2"))
    sel = fitmod._select_pairs(frf, st.output_names, st.input_names, None, min_coherence=0.6,
                               n_points=20, min_points=5, omega_range=None)
    prob = fitmod._Problem(frf, st, sel, 1.0, 0.01745)
    th = st.theta0() * 1.1 + 0.01
    J = prob.jacobian(th)
    h = 1e-6
    J_fd = np.column_stack([
        (prob.residuals(th + h * e) - prob.residuals(th - h * e)) / (2 * h)
        for e in np.eye(th.size)])
    assert np.allclose(J, J_fd, rtol=1e-5, atol=1e-6 * np.abs(J).max())


def test_fit_recovers_known_mimo_system_within_cramer_rao(open_loop_fit):
    frf, res = open_loop_fit
    assert res.success
    assert set(res.pairs) == {("r1", "d1"), ("r1", "d2"), ("r2", "d1"), ("r2", "d2")}
    err = res.theta - THETA_TRUE
    assert np.all(np.isfinite(res.cramer_rao)) and res.fisher_well_conditioned
    assert np.all(np.abs(err) < 3.0 * res.cramer_rao), (err / res.cramer_rao)
    # the bounds are tight enough to mean something, and within Tischler's guidelines
    assert np.all(res.cramer_rao_percent < 10.0) and res.flagged() == ()
    assert np.all(res.insensitivity <= res.cramer_rao * (1 + 1e-9))  # I ≤ CR always
    # costs: per pair eq. (18), overall; a correct structure fits well (J_ave ≤ 50)
    assert res.J_total == pytest.approx(sum(res.J_pairs.values()))
    assert res.J_ave == pytest.approx(res.J_total / 4) and res.J_ave < 50.0
    J_pairs, J_total, _ = model_cost(frf, res)
    assert J_total == pytest.approx(res.J_total, rel=1e-9)
    assert all(J_pairs[p] == pytest.approx(res.J_pairs[p], rel=1e-9) for p in res.pairs)
    # the optimum is at least as good as the truth on the same points
    _, J_truth, _ = model_cost(frf, (A_TRUE, B_TRUE, C_TRUE, np.zeros((2, 2))))
    assert res.J_total <= J_truth + 1e-9
    for pr in res.pairs:
        assert 5 <= res.pair_omega[pr].size <= 20
    sys = res.system()
    assert np.allclose(sys.A, res.A) and list(sys.output_labels) == ["r1", "r2"]
    assert "J_ave" in res.table()


def test_fit_estimates_an_input_delay():
    rng = np.random.default_rng(11)
    tau, a, b = 0.06, 2.0, 3.0
    t, u = chirp(0.05, 5.0, 100.0, DT, pad=5.0, n_dwell=1.0)
    y = simulate_linear(([[-a]], [[b]], [[1.0]], [[0.0]]), t, u, delays=[tau])[:, 0]
    y = y + 0.2 * np.std(y) * rng.standard_normal(y.size)
    frf = estimate_frf(u, y, DT, np.geomspace(0.6, 25.0, 80))
    st = ModelStructure([[-1.0]], [[1.0]], [[1.0]], A_free=[[True]], B_free=[[True]],
                        delay_free=[True])
    res = fit_state_space(frf, st)
    # over 30 seeds the errors reach 10–14 % (the phase of the noisy high-frequency points
    # carries the delay, and W_γ does not down-weight them as much as their random error
    # would: the CR bound of τ is optimistic there, rms error/CR ≈ 1.9), so no CR check here
    assert res.param_names == ("A[x0,x0]", "B[x0,u0]", "tau[u0]")
    assert res.theta[:2] == pytest.approx([-a, b], rel=0.15)
    assert res.delays[0] == pytest.approx(tau, rel=0.2)
    assert np.isfinite(res.cramer_rao).all() and res.cramer_rao[2] < 0.1 * tau
    # without the delay parameter the fit is much worse (the phase cannot be matched)
    st0 = ModelStructure([[-1.0]], [[1.0]], [[1.0]], A_free=[[True]], B_free=[[True]])
    assert fit_state_space(frf, st0).J_total > 3 * res.J_total


def test_unidentifiable_parameter_gets_infinite_bound(open_loop_fit):
    frf, _ = open_loop_fit
    # only the d1 pairs are fitted, so B[r2,d2] is not informed by the data at all
    B_free = B_FREE.copy()
    st = ModelStructure(A_TRUE, B_TRUE, C_TRUE, A_free=A_FREE, B_free=B_free,
                        input_names=("d1", "d2"), output_names=("r1", "r2"))
    res = fit_state_space(frf, st, pairs=[("r1", "d1"), ("r2", "d1")])
    k = res.param_names.index("B[x3,d2]")
    assert np.isinf(res.cramer_rao[k]) and np.isinf(res.insensitivity[k])
    assert not res.fisher_well_conditioned and "B[x3,d2]" in res.flagged()
    others = np.delete(np.arange(res.theta.size), [k, res.param_names.index("B[x1,d2]")])
    assert np.all(np.isfinite(res.cramer_rao[others]))


def test_structure_and_fit_bad_arguments(open_loop_fit):
    frf, _ = open_loop_fit
    with pytest.raises(ValueError, match="square"):
        ModelStructure(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="A_free"):
        ModelStructure(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 2)),
                       A_free=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="no free parameter"):
        ModelStructure(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="coherent points"):
        fit_state_space(frf, _structure(), pairs=[("r1", "d1")], min_coherence=0.9999)
    with pytest.raises(ValueError, match="theta0"):
        fit_state_space(frf, _structure(), theta0=np.zeros(3))
    with pytest.raises(ValueError, match="cannot match"):
        st = ModelStructure(np.eye(1), np.ones((1, 3)), np.ones((1, 1)), A_free=[[True]])
        fit_state_space(frf, st)


# --------------------------------------------------------------------------- validation
def test_theil_inequality_definitions():
    rng = np.random.default_rng(2)
    y = rng.standard_normal((500, 3))
    assert theil_inequality(y, y) == 0.0
    assert theil_inequality(y, -y) == pytest.approx(1.0)
    assert theil_inequality(y, -y, definition="printed") == pytest.approx(np.sqrt(2.0))
    assert theil_inequality(y, np.zeros_like(y)) == pytest.approx(1.0)
    y2 = y + 0.3 * rng.standard_normal(y.shape)
    for c in (1e-3, 7.0):
        assert theil_inequality(c * y, c * y2) == pytest.approx(theil_inequality(y, y2))
    std, prt = theil_inequality(y, y2), theil_inequality(y, y2, definition="printed")
    assert std < prt < np.sqrt(2) * std * (1 + 1e-12)
    # by hand: e² = mean(0, 1) = 0.5, ‖y_sim‖² = 1, ‖y_test‖² = 2.5
    #   standard 0.7071068 / (1 + 1.5811388) = 0.2739515; printed 0.7071068 / 1.8708287 = 0.3779645
    assert theil_inequality([1.0, 2.0], [1.0, 1.0]) == pytest.approx(0.2739515, rel=1e-6)
    assert theil_inequality([1.0, 2.0], [1.0, 1.0], definition="printed") == pytest.approx(
        0.3779645, rel=1e-6)
    with pytest.raises(ValueError, match="same shape"):
        theil_inequality(y, y[:, :2])
    with pytest.raises(ValueError, match="definition"):
        theil_inequality(y, y, definition="paper")
    with pytest.raises(ValueError, match="undefined"):
        theil_inequality(np.zeros(4), np.zeros(4))


def test_simulate_linear_against_closed_forms():
    a, b = 1.5, 2.0
    t = np.arange(0, 5.0, 0.05)
    model = ([[-a]], [[b]], [[1.0]], [[0.0]])
    step = simulate_linear(model, t, np.ones_like(t), hold="zoh")[:, 0]
    assert np.allclose(step, b / a * (1 - np.exp(-a * t)), atol=1e-12)
    ramp = simulate_linear(model, t, t, hold="foh")[:, 0]
    assert np.allclose(ramp, b * (t / a - (1 - np.exp(-a * t)) / a**2), atol=1e-12)
    delayed = simulate_linear(model, t, np.ones_like(t), hold="zoh", delays=[0.5])[:, 0]
    late = t >= 0.5 - 1e-9
    assert np.allclose(delayed[late], b / a * (1 - np.exp(-a * (t[late] - 0.5))), atol=1e-12)
    assert not np.any(delayed[t < 0.5])
    with pytest.raises(ValueError, match="uniformly"):
        simulate_linear(model, np.array([0.0, 0.1, 0.3]), np.zeros(3))
    with pytest.raises(ValueError, match="hold"):
        simulate_linear(model, t, t, hold="cubic")
    with pytest.raises(ValueError, match="shape"):
        simulate_linear(model, t, np.zeros((t.size, 2)))


def test_time_domain_validation_with_square_waves(open_loop_fit):
    """The identified model predicts a filtered square-wave record as well as the truth does."""
    _, res = open_loop_fit
    rng = np.random.default_rng(9)
    t, s1 = filtered_square_wave(40.0, DT, 1.0, kind="multistep", pulse_width=2.0)
    _, s2 = filtered_square_wave(40.0, DT, 1.0, kind="random", seed=4)
    u = np.column_stack([s1, s2])
    truth = (A_TRUE, B_TRUE, C_TRUE, np.zeros((2, 2)))
    y_clean = simulate_linear(truth, t, u)
    y = y_clean + 0.1 * np.std(y_clean, axis=0) * rng.standard_normal(y_clean.shape)
    v_fit = validate_time_domain(res, t, u, y)
    v_true = validate_time_domain(truth, t, u, y)
    assert v_true.tic < 0.08 and v_fit.tic < 0.25
    assert v_fit.tic == pytest.approx(v_true.tic, abs=0.02)
    assert set(v_fit.tic_per_output) == {"r1", "r2"}
    v_prt = validate_time_domain(res, t, u, y, definition="printed")
    assert v_fit.tic < v_prt.tic < np.sqrt(2) * v_fit.tic * (1 + 1e-12)
    v_bias = validate_time_domain(res, t, u, y + 0.05, fit_bias=True)
    assert np.allclose(v_bias.bias, np.mean(y + 0.05 - v_fit.y_sim, axis=0))
