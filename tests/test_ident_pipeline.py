"""Tests of the simulated flight tests and the identification pipeline (paper section 2.4).

Independent references: pole placement checked by eigenvalues, the continuous-time closed loop
(``scipy.signal.lsim``) for the discrete one, the PID law recomputed by hand from the recorded
measurements, the noise levels computed from the datasheet figures, a known linear plant for
the identified parameters, and (negative control) the same fit on the sweep signal instead of
the actual inputs, which must fail.

The JAX flights are compiled once per plant kind and batch shape; the fixtures share them.
The tests that fly are marked slow: the compilations (trim, Jacobian, two flight programs)
take most of their ~80 s on the 2-core machine.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal

from tandemarm import published
from tandemarm.ident import (
    FlightDeparted,
    FlightRecord,
    IdentConfig,
    analyze_records,
    coherence_weight,
    design_pid,
    estimate_frf,
    fit_state_space,
    fly,
    identify,
    load_record,
    model_structure,
    save_record,
    simulate_linear_flight,
    write_summary,
)
from tandemarm.ident.flight import DEFAULT_POLES, closed_loop_matrices, noise_sigmas
from tandemarm.ident.frf import FrequencyResponse
from tandemarm.ident.pipeline import FIT_OUTPUTS, pair_ranges
from tandemarm.sim.integrate import SimulationDiverged

S, U = published.STATE_NAMES, published.INPUT_NAMES
TS = 0.01
#: Short nonlinear flights for the end-to-end test: 64 s sweeps from 0.1 Hz, fit from 0.3 Hz.
SHORT = IdentConfig(f_min=0.1, sweep_duration=60.0, pad=2.0, validation_segment=12.0)


def _decoupled_model():
    """A hover-like model whose axes do not couple (so the loop's poles are the axes' poles)."""
    A = np.zeros((9, 9))
    A[0, 0], A[0, 7] = -0.3, -9.81
    A[1, 1], A[1, 6] = -0.5, 9.81
    A[2, 2] = -0.6
    A[3, 1], A[3, 3] = -0.01, -0.2
    A[4, 0], A[4, 4] = 0.5, -1.0
    A[5, 5] = -1.2
    A[6, 3] = A[7, 4] = A[8, 5] = 1.0
    B = np.zeros((9, 4))
    B[2, 0], B[3, 1], B[4, 2], B[5, 3] = -21.0, 8.0, 10.0, 3.4
    return A, B


def _value(A, B, name):
    row, col = name[2:-1].split(",")
    return A[S.index(row), S.index(col)] if name[0] == "A" else B[S.index(row), U.index(col)]


# --------------------------------------------------------------------------- no plant needed
def test_design_pid_places_the_poles_per_axis():
    A, B = _decoupled_model()
    g = design_pid((A, B))
    As, Bs = closed_loop_matrices(A, B)
    want = np.concatenate([np.asarray(v, complex) for v in DEFAULT_POLES.values()])

    def same(a, b):  # equal as multisets (greedy nearest matching)
        b = list(b)
        for x in a:
            k = int(np.argmin(np.abs(np.asarray(b) - x)))
            if abs(b.pop(k) - x) > 1e-8:
                return False
        return not b

    assert same(np.linalg.eigvals(As - Bs @ g.K), want)
    assert same(g.closed_loop_eigenvalues, want)
    # each channel feeds back only its own axis: u_pit ← [u θ q x_h ∫x_h], u_yaw ← [ψ r]
    assert set(np.flatnonzero(g.K[2])) == {0, 7, 4, 9, 12}
    assert set(np.flatnonzero(g.K[3])) == {8, 5}
    # attitude, rate, velocity and position all damp the pitch axis (signs of a stable PID)
    assert g.axis_gains["longitudinal"][3] > 0 and g.axis_gains["longitudinal"][4] > 0
    d = g.as_dict()
    assert len(d["K"]) == 4 and len(d["state_order"]) == 15
    with pytest.raises(ValueError, match="directional"):
        design_pid((A, B), poles={"directional": (-1.0,)})
    with pytest.raises(ValueError, match="left half-plane"):
        design_pid((A, B), poles={"vertical": (-1.0, -2.0, 0.5)})
    with pytest.raises(ValueError, match="unknown axes"):
        design_pid((A, B), poles={"heave": (-1.0,)})
    B0 = B.copy()
    B0[5, 3] = 0.0
    with pytest.raises(ValueError, match="not controllable"):
        design_pid((A, B0))


def test_discrete_flight_converges_to_the_continuous_closed_loop():
    """`simulate_linear_flight` (exact ZOH discretization) → continuous loop as T_s → 0."""
    A, B = _decoupled_model()
    g = design_pid((A, B))
    As, Bs = closed_loop_matrices(A, B)
    errs = []
    for Ts in (0.01, 0.001):
        t = np.arange(0.0, 20.0, Ts)
        d = np.zeros((t.size, 4))
        d[:, 2] = 0.1 * np.sin(1.3 * t) * (t < 10)
        y, du = simulate_linear_flight(A, B, g, d, Ts)
        # continuous loop: ṡ = (A_s − B_s K) s + B_s d (the integrals integrate exactly)
        _, _, s = scipy.signal.lsim((As - Bs @ g.K, Bs, np.eye(15), np.zeros((15, 4))), d, t,
                                    interp=False)
        assert np.allclose(du, d - s @ g.K.T, atol=2e-3)
        errs.append(np.max(np.abs(y - s[:, :9])) / np.max(np.abs(s[:, :9])))
    assert errs[1] < 2e-3 and errs[1] < 0.2 * errs[0]  # first order in T_s


def test_model_structures_follow_eq19():
    st = model_structure("eq19", 9.80665, TS)
    A19, B19 = np.asarray(published.A), np.asarray(published.B)
    free = A19 != 0
    free[6:] = False
    free[0, 7] = free[1, 6] = False
    assert np.array_equal(st.A_free, free) and np.array_equal(st.B_free, B19 != 0)
    assert st.n_params == 24
    assert st.A[0, 7] == -9.80665 and st.A[1, 6] == 9.80665
    assert np.array_equal(st.A[6:], np.eye(9)[[3, 4, 5]])
    assert np.allclose(st.delays, TS / 2) and not np.any(st.delay_free)
    hv = model_structure("hover", 9.80665, TS)
    assert hv.n_params == 30
    extra = set(hv.param_names) - set(st.param_names)
    assert extra == {"A[u,q]", "A[v,p]", "A[p,p]", "A[r,r]", "B[u,u_pit]", "B[v,u_rol]"}
    assert hv.output_names == FIT_OUTPUTS
    with pytest.raises(ValueError, match="structure"):
        model_structure("full", 9.81, TS)


@pytest.mark.parametrize(("field", "value", "match"), [
    ("f_min", -1.0, "f_min"), ("f_max", 60.0, "Nyquist"), ("sweep_duration", 5.0, "dwell"),
    ("min_coherence", 1.0, "min_coherence"), ("structure", "x", "structure"),
    ("fit_low_factor", 0.5, "fit_low_factor"), ("validation_segment", 3.0, "validation_segment"),
    ("n_frequencies", 5, "n_frequencies"), ("max_amplitude", 2.0, "max_amplitude"),
])
def test_config_errors_name_the_field(field, value, match):
    cfg = IdentConfig(**{field: value})
    with pytest.raises(ValueError, match=match):
        cfg.check(TS)


def test_pair_ranges_take_the_longest_coherent_run():
    om = np.geomspace(1.0, 50.0, 100)
    g2 = np.full((1, 2, 100), 0.2)
    g2[0, 0, 10:60] = 0.95  # the run
    g2[0, 0, 80] = 0.99  # a spurious coherent point far out
    g2[0, 1, 30:35] = 0.95  # too short to count
    H = np.ones((1, 2, 100), complex)
    frf = FrequencyResponse(omega=om, H=H, coherence=g2, ordinary_coherence=g2,
                            multiple_coherence=g2[:, 0], random_error=0.1 * H.real,
                            input_names=("a", "b"), output_names=("y",))
    r = pair_ranges(frf, (1.0, 50.0), 0.8)
    assert r[("y", "a")] == (om[10], om[59])
    assert r[("y", "b")] == (0.0, 0.0)
    r = pair_ranges(frf, (om[20], 50.0), 0.8)  # the band clips the run
    assert r[("y", "a")] == (om[20], om[59])


def test_record_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n = 50
    rec = FlightRecord(name="sweep_u_pit", kind="sweep", channel="u_pit",
                       t=np.arange(n) * TS, u_b=rng.random((n, 4)), y=rng.random((n, 9)),
                       position=rng.random((n, 3)), excitation=rng.random((n, 4)),
                       x_true=rng.random((n, 18)), u_trim=rng.random(4), y_trim=np.zeros(9),
                       sample_time=TS, seed=7, meta={"excitation": {"f_min_hz": 0.1}})
    npz, js = save_record(rec, tmp_path / "logs")
    assert npz.exists() and js.exists()
    meta = json.loads(js.read_text())
    assert meta["channel"] == "u_pit" and meta["output_names"][6:] == ["phi", "theta", "psi"]
    back = load_record(npz)
    for k in ("t", "u_b", "y", "position", "excitation", "x_true", "u_trim", "y_trim"):
        assert np.array_equal(getattr(back, k), getattr(rec, k))
    assert (back.name, back.kind, back.channel, back.seed) == ("sweep_u_pit", "sweep",
                                                               "u_pit", 7)
    assert back.meta["excitation"] == {"f_min_hz": 0.1}
    assert np.allclose(back.du, rec.u_b - rec.u_trim)


def test_fly_bad_arguments(params):
    with pytest.raises(ValueError, match="plant_kind"):
        fly(params, [np.zeros((10, 4))], plant_kind="quadratic")
    with pytest.raises(ValueError, match=r"excitations\[1\]"):
        fly(params, [np.zeros((10, 4)), np.zeros((10, 3))])
    with pytest.raises(ValueError, match="finite"):
        fly(params, [np.full((10, 4), np.nan)])
    with pytest.raises(ValueError, match="names"):
        fly(params, [np.zeros((10, 4))], names=["a", "b"])


# --------------------------------------------------------------------------- linear plant
@pytest.fixture(scope="module")
def linear_run(params):
    """Stage-1 identification of a known linear plant (the hover Jacobian) in the PID loop."""
    return identify(params, IdentConfig(prune=False), seed=0, plant_kind="linear")


@pytest.mark.slow
def test_known_linear_system_is_recovered_within_its_cramer_rao_bounds(linear_run):
    """The closed-loop pipeline recovers a known linear plant with sensor noise.

    The structure contains the truth, so every parameter the data determine (CR% < 20) is
    compared with it in units of its own Cramér–Rao bound. The bounds are lower bounds
    (Cramér–Rao inequality; the fit also pools one residual variance over all pairs, while the
    velocity pairs are noisier than the rate pairs), so the tolerance is 4.5 bounds on each
    parameter and an RMS of 2: over six noise seeds the RMS was 0.7–1.7 and the largest
    error 4.1 bounds (the lateral force derivative Y_rol).
    """
    res = linear_run
    fit = res.fit
    A, B = res.references["truth"]
    assert fit.success and len(fit.pairs) >= 6
    det = fit.cramer_rao_percent < 20.0
    assert det.sum() >= 12
    z = np.array([(fit.theta[k] - _value(A, B, n)) / fit.cramer_rao[k]
                  for k, n in enumerate(fit.param_names) if det[k]])
    assert np.max(np.abs(z)) < 4.5, dict(zip(np.array(fit.param_names)[det], z.round(2),
                                             strict=True))
    assert np.sqrt(np.mean(z**2)) < 2.0
    # the control derivatives, well determined, to within 2 %
    for name in ("B[w,u_alt]", "B[p,u_rol]", "B[q,u_pit]", "B[r,u_yaw]"):
        k = fit.param_names.index(name)
        assert fit.theta[k] == pytest.approx(_value(A, B, name), rel=0.02)
    # the fit is as good as the truth on its own points, and the truth fits the data well
    assert fit.J_total <= res.reference_costs["truth"]["J_total"] + 1e-9
    assert res.reference_costs["truth"]["J_ave"] < 10.0
    # the AD Jacobian *is* the truth here; the time-domain check sees the same noise floor
    tic = res.validation["tic"]
    assert tic["truth"]["standard"] == pytest.approx(tic["jacobian"]["standard"])
    assert 0.0 < tic["truth"]["standard"] < 0.2


@pytest.mark.slow
def test_closed_loop_bias_of_the_sweep_signal_as_input(linear_run):
    """Negative control: with the sweep (not the actual u_b) as input the fit is wrong.

    From the sweep to the outputs is the *closed* loop, so the same fit then attributes the
    PID's damping to the airframe (heave and roll damping several times too large) and fits
    the data much worse; the pipeline's use of the actual inputs is what makes the first test
    pass. (The control derivatives survive: above crossover the loop is open.)
    """
    res = linear_run
    sw = res.records[:4]
    frf = estimate_frf([r.excitation for r in sw], [r.dy[:, :6] for r in sw], TS,
                       res.frf.omega, input_names=U, output_names=FIT_OUTPUTS)
    st = model_structure("hover", 9.80665, TS)
    bad = fit_state_space(frf, st, min_coherence=0.8, omega_range=res.fit_ranges)
    A, B = res.references["truth"]
    assert bad.J_ave > 20 * res.fit.J_ave
    for name in ("A[w,w]", "A[p,p]"):
        k = bad.param_names.index(name)
        assert bad.theta[k] < 3.0 * _value(A, B, name) < 0.0
    z = [(bad.theta[k] - _value(A, B, n)) / bad.cramer_rao[k]
         for k, n in enumerate(bad.param_names) if bad.cramer_rao_percent[k] < 50.0]
    assert np.max(np.abs(z)) > 8.0
    k = bad.param_names.index("B[q,u_pit]")
    assert bad.theta[k] == pytest.approx(_value(A, B, "B[q,u_pit]"), rel=0.05)


@pytest.mark.slow
def test_coherence_falls_where_noise_dominates_and_the_weights_follow(params, linear_run):
    """Same flights without sensor noise: the coherence stays high; with it, it falls where
    the u response to u_pit sinks below the velocity noise (above ~10 rad/s, the response
    falls like 1/ω³), W_γ follows and the fit range of the pair stops there."""
    res = linear_run
    clean = fly(params, [r.excitation for r in res.records], gains=res.gains, seed=0,
                noise=False, plant_kind="linear", linear_model=res.references["truth"],
                kinds=["sweep"] * 4 + ["validation"])
    sw = clean[:4]
    frf0 = estimate_frf([r.du for r in sw], [r.dy[:, :6] for r in sw], TS, res.frf.omega,
                        input_names=U, output_names=FIT_OUTPUTS)
    om = res.frf.omega
    i, j = res.frf.index("u", "u_pit")
    high = (om > 20.0) & (om < 40.0)
    low = (om > 1.0) & (om < 5.0)
    g2, g20 = res.frf.coherence[i, j], frf0.coherence[i, j]
    assert np.nanmin(g20[low | high]) > 0.97
    assert np.nanmin(g2[low]) > 0.9 and np.nanmean(g2[high]) < 0.4
    w, w0 = coherence_weight(g2), coherence_weight(g20)
    assert np.nanmean(w[high]) < 0.3 * np.nanmean(w0[high])
    r_noisy = res.fit_ranges[("u", "u_pit")]
    r_clean = pair_ranges(frf0, (om[0], om[-1]), 0.8)[("u", "u_pit")]
    assert r_noisy[1] < 15.0 < r_clean[1]


@pytest.mark.slow
def test_unstable_flight_fails_clearly(params, linear_run):
    """A roll control of the wrong sign (a mixer sign error): the loop diverges, and the
    flight stops with the time and state instead of returning garbage. It tips over
    (FlightDeparted, a SimulationDiverged) long before the state overflows (t ≈ 79 s)."""
    res = linear_run
    A, B = res.references["truth"]
    B_wrong = B.copy()
    B_wrong[3, 1] *= -1.0
    with pytest.raises(FlightDeparted, match="tilt") as info:
        fly(params, [r.excitation for r in res.records], gains=res.gains, seed=0,
            plant_kind="linear", linear_model=(A, B_wrong))
    assert isinstance(info.value, SimulationDiverged)
    assert 0.0 < info.value.time < 30.0
    assert "t = " in str(info.value) and info.value.state.shape == (18,)
    assert abs(info.value.state[3]) > np.radians(45.0)  # the roll angle at departure


# --------------------------------------------------------------------------- nonlinear plant
@pytest.fixture(scope="module")
def short_run(params, tmp_path_factory):
    out = tmp_path_factory.mktemp("identify")
    lines = []
    res = identify(params, SHORT, seed=3, out=out, progress=lines.append)
    return res, out, lines


@pytest.mark.slow
def test_flight_records_are_flight_logs_near_hover(params, short_run):
    res, out, lines = short_run
    recs = res.records
    assert [r.name for r in recs] == ["sweep_u_alt", "sweep_u_rol", "sweep_u_pit",
                                      "sweep_u_yaw", "validation"]
    assert [r.channel for r in recs] == [*U, "all"]
    sig = noise_sigmas(params)
    for k, r in enumerate(recs):
        n = r.t.size
        assert r.u_b.shape == (n, 4) and r.y.shape == (n, 9) and r.position.shape == (n, 3)
        assert r.excitation.shape == (n, 4) and r.x_true.shape == (n, 18)
        assert np.allclose(np.diff(r.t), TS)
        if k < 4:  # one channel at a time
            assert np.count_nonzero(np.any(r.excitation != 0, axis=0)) == 1
            assert np.any(r.excitation[:, k] != 0)
        # the PID kept it near hover: tilt, speed and drift small
        assert np.max(np.abs(r.x_true[:, 3:5])) < np.radians(8.0)
        assert np.max(np.abs(r.x_true[:, 6:9])) < 1.0
        assert np.max(np.linalg.norm(r.x_true[:, 0:3], axis=1)) < 1.0
        # u_b = u_trim − K s(measured) + u_exc, recomputed by hand from the log
        psi = r.y[:, 8]
        c, s = np.cos(psi), np.sin(psi)
        pos = np.column_stack([c * r.position[:, 0] + s * r.position[:, 1],
                               -s * r.position[:, 0] + c * r.position[:, 1], r.position[:, 2]])
        integ = np.vstack([np.zeros(3), np.cumsum(TS * pos, axis=0)[:-1]])
        sv = np.column_stack([r.y, pos, integ])
        u_expect = r.u_trim - sv @ res.gains.K.T + r.excitation
        assert np.allclose(r.u_b, u_expect, rtol=0, atol=1e-10)
    # the measurements carry the documented noise (datasheet density · sqrt(bandwidth), …)
    r = recs[0]
    e = r.y - r.y_true
    gyro = float(params.sensor.gyro_noise_density) * np.sqrt(float(params.sensor.bandwidth))
    assert np.std(e[:, 3:6], axis=0) == pytest.approx([gyro] * 3, rel=0.05)
    assert np.std(e[:, 0:3], axis=0) == pytest.approx([params.sensor.velocity_noise] * 3,
                                                      rel=0.05)
    assert np.std(e[:, 6:9], axis=0) == pytest.approx([params.sensor.attitude_noise] * 3,
                                                      rel=0.05)
    assert np.allclose(sig[9:], gyro)
    # written like flight logs
    back = load_record(out / "records" / "sweep_u_rol.npz")
    assert np.array_equal(back.u_b, recs[1].u_b) and back.meta["plant"] == "nonlinear"
    assert any("validation" in ln for ln in lines)


@pytest.mark.slow
def test_flights_are_deterministic_per_seed(params, short_run):
    res, _, _ = short_run
    exc = [r.excitation for r in res.records]
    kw = dict(gains=res.gains, kinds=["sweep"] * 4 + ["validation"])
    again = fly(params, exc, seed=3, **kw)
    other = fly(params, exc, seed=4, **kw)
    for a, b, c in zip(res.records, again, other, strict=True):
        assert np.array_equal(a.y, b.y) and np.array_equal(a.u_b, b.u_b)
        assert not np.allclose(a.y, c.y)
        # a different noise draw, not a different flight: the truth differs only by the
        # noise fed back through the PID (velocities within a few cm/s)
        assert np.max(np.abs(a.x_true[:, 6:9] - c.x_true[:, 6:9])) < 0.1


@pytest.mark.slow
def test_pipeline_end_to_end_on_a_short_flight(short_run, tmp_path):
    """The nonlinear plant, 64 s sweeps: the paper's guidelines are met and the identified
    model is the simulator's small-perturbation response (the secant Jacobian), not its AD
    Jacobian where the two differ (audit finding 18)."""
    res, _, lines = short_run
    fit = res.fit
    assert fit.J_ave < 100.0 and max(fit.J_pairs.values()) < 200.0
    assert {("w", "u_alt"), ("p", "u_rol"), ("q", "u_pit"), ("r", "u_yaw")} <= set(fit.pairs)
    assert res.tic < 0.25
    assert res.validation["tic"]["identified"]["printed_eq20"] > res.tic
    assert res.removed  # stage 2 removed the parameters the data do not determine
    # every remaining parameter within the guidelines, unless the cost guard stopped it
    assert not fit.flagged() or any(ln.lstrip().startswith("kept") for ln in lines)
    assert np.all(fit.cramer_rao_percent[np.isfinite(fit.cramer_rao_percent)] < 50.0)
    ents = {e["name"]: e for e in res.comparison["entries"]}
    for name in ("B[w,u_alt]", "B[p,u_rol]", "B[q,u_pit]", "B[r,u_yaw]"):
        assert ents[name]["identified"] == pytest.approx(ents[name]["jacobian"], rel=0.03)
    for name in ("A[q,u]", "A[r,r]"):  # M_u, N_r: edgewise inflow, 1.41× the AD value
        e = ents[name]
        assert e["identified"] == pytest.approx(e["secant"], rel=0.08)
        assert abs(e["identified"] - e["jacobian"]) > 0.25 * abs(e["jacobian"])
    # the printed eq. (19) structure (no L_p, N_r, Y_rol, ...) fits the same data worse
    assert res.fit_eq19.J_ave > 2 * fit.J_ave
    assert res.fit_eq19.J_pairs[("r", "u_yaw")] > 3 * fit.J_pairs[("r", "u_yaw")]
    path = write_summary(res, tmp_path / "identify.json")
    summary = json.loads(path.read_text())
    assert summary["J_ave"] == pytest.approx(fit.J_ave)
    assert summary["tic"] == pytest.approx(res.tic)
    assert set(summary["J_pairs"]) == {f"{o}|{i}" for o, i in fit.pairs}  # files.jsonable


@pytest.mark.slow
def test_figures_are_written(short_run, tmp_path):
    from tandemarm.ident.plots import MAIN_PAIRS, plot_frequency_responses, plot_time_validation

    res, _, _ = short_run
    a = plot_frequency_responses(res, tmp_path / "frf.png", MAIN_PAIRS[:2])
    b = plot_time_validation(res, tmp_path / "val.png")
    assert a.stat().st_size > 20_000 and b.stat().st_size > 20_000


@pytest.mark.slow
def test_analyze_records_rejects_wrong_records(short_run):
    res, _, _ = short_run
    with pytest.raises(ValueError, match="four sweeps"):
        analyze_records(res.records[:4], res.gains, res.references, SHORT, g=9.80665)


@pytest.mark.slow
def test_departure_is_reported(params, short_run):
    """A runaway throttle (u_alt + 3 from 5 s on) climbs away faster than the PID can pull it
    back: FlightDeparted (distance from hover), with the time."""
    res, _, _ = short_run
    exc = [r.excitation.copy() for r in res.records]
    exc[0][500:, 0] = 3.0
    with pytest.raises(FlightDeparted, match="distance") as info:
        fly(params, exc, gains=res.gains, seed=3, kinds=["sweep"] * 4 + ["validation"])
    assert info.value.time >= 5.0 and isinstance(info.value, SimulationDiverged)
