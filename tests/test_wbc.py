"""tandemarm's whole-body controller (issue 13): allocation, governor, feedforward, flight.

The fast tests check the parts alone against independent references; the slow ones fly the
nonlinear plant (sensor noise on where the targets ask for it).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tandemarm import load_params
from tandemarm.control import allocation as al
from tandemarm.control import governor as gov
from tandemarm.control.wbc import WbcGains, design_wbc, gains_with, pid_gains


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def design(params):
    return design_wbc(params)


@pytest.fixture(scope="module")
def wm(design):
    return al.WrenchModel(**{k: jnp.asarray(v) for k, v in design.wrench.items()})


@pytest.fixture(scope="module")
def alloc(params, wm):
    """The allocation compiled once (the property test calls it hundreds of times)."""
    return jax.jit(lambda fz, M, v: al.allocate(params, wm, fz, M, v))


# ------------------------------------------------------------------------- allocation


def test_vane_polar_peak_and_moment_curve(params):
    """The vanes' roll moment (both ducts, hover) peaks near the polar's lift peak and falls
    past it: the measured 0.92 N m near 8.5° of issue 13, 0.5 N m at 14°."""
    a_peak = math.degrees(al.stall_angle(params))
    assert 8.0 < a_peak < 9.0
    d = np.linspace(0.0, 25.0, 501)
    m = -al.vane_moment_curve(params, d)  # positive deflection rolls left: sign flipped
    k = int(np.argmax(m))
    assert abs(d[k] - a_peak) < 0.1
    assert 0.85 < m[k] < 1.0
    assert m[np.searchsorted(d, 14.0)] < 0.6 * m[k]


def test_wrench_model_matches_the_plant(params, design, wm):
    """The fitted model against the plant's own aerodynamics at hover, away from the fit's
    points: thrust (exact law), pitch and yaw moments, the vanes' roll moment."""
    from tandemarm.model.plant import Env, aero_wrench, mixer

    x = jnp.asarray(design.x_trim)

    def plant_w(ub):
        om, de = mixer(params, ub)
        return np.asarray(aero_wrench(params, x, om, de, Env.calm()).wrench)

    for ub in ([0.8, 0.2, 0.3, -0.2], [1.1, -0.4, -0.6, 0.3], [0.95, 0.0, 1.0, 0.0]):
        ub = jnp.asarray(ub)
        w_m = np.asarray(al.model_wrench(params, wm, ub))
        w_p = plant_w(ub)
        np.testing.assert_allclose(w_m[[2, 3, 4]], w_p[[2, 3, 4]], rtol=0.02, atol=0.02)
        # the yaw differential acts on the coaxial pair (the lower rotor in the upper's wake):
        # bilinear near the trim collective, within 20 % here (the observer takes the rest)
        assert abs(w_m[5] - w_p[5]) < 0.2 * max(abs(w_p[5]), 0.2)


@settings(max_examples=60, deadline=None)
@given(mx=st.floats(-3.0, 3.0), fz=st.floats(-90.0, -25.0), my=st.floats(-5.0, 5.0),
       mz=st.floats(-1.5, 1.5), v_exit=st.floats(-4.0, 4.0))
def test_allocation_never_commands_past_stall(params, alloc, wm, mx, fz, my, mz, v_exit):
    """Whatever is asked, both ducts' vane angle of attack α_e + δ stays inside ±α_lim
    (below the polar's peak) wherever a deflection can do it, the rotors inside their range,
    and a request inside the window is met."""
    a = alloc(jnp.asarray(fz), jnp.asarray([mx, my, mz]), jnp.asarray(v_exit))
    ub = np.asarray(a.ub)
    delta = -float(wm.delta_rol) * ub[1]
    # each duct's exit flow ∝ its rotors' speed (r ± dp); where no deflection keeps both
    # ducts' vanes unstalled (a pitch differential beyond the envelope) the best possible is
    # the deflection that stalls them least: max(|α_f + δ|, |α_r + δ|) is convex in δ
    r = ub[0] / float(wm.ub0[0])
    dp = float(al._dp(wm, jnp.asarray(ub[2])))
    a_f, a_r = (math.atan2(v_exit, float(wm.We0) * max(rr, 0.05)) for rr in (r + dp, r - dp))
    d_best = min(max(-0.5 * (a_f + a_r), -float(wm.delta_max)), float(wm.delta_max))
    bound = max(float(wm.alpha_lim), abs(a_f + d_best), abs(a_r + d_best))
    assert max(abs(a_f + delta), abs(a_r + delta)) <= bound + 1e-9
    assert abs(delta) <= float(wm.delta_max) + 1e-12
    from tandemarm.model.plant import mixer

    om, _ = mixer(params, jnp.asarray(ub))
    assert float(jnp.min(om)) >= float(wm.omega_min) - 1e-9
    assert float(jnp.max(om)) <= float(wm.omega_max) + 1e-9
    # a request inside the window is met; beyond it the shortfall is reported
    win = a.window
    if float(win.m_lo) + 1e-2 < mx < float(win.m_hi) - 1e-2:
        assert abs(float(a.short[1])) < 1e-4
    elif mx > float(win.m_hi) + 1e-2 or mx < float(win.m_lo) - 1e-2:
        assert abs(float(a.short[1])) > 5e-3


def test_pid_gains_place_the_poles():
    """The PID on a double integrator has the poles it was designed for."""
    kp, kd, ki = pid_gains(2.0, 0.9, 5.0)
    poles = np.roots([1.0, kd, kp, ki])
    want = np.concatenate([np.roots([1.0, 2 * 0.9 * 2.0, 4.0]), [-0.4]])
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(want), atol=1e-9)


# --------------------------------------------------------------------------- governor


def test_static_moment_against_the_rnea(params):
    """The governor's static moment equals the base moment the multibody model needs to
    hold the arm at rest (RNEA, gravity only, level), less the vehicle's own weight."""
    from tandemarm.model import multibody as mb

    for q in ([0.0, 1.0, -0.5], [0.7, 0.3, -1.2], [-1.2, 2.0, -2.0]):
        q = jnp.asarray(q)
        Q = mb.rnea(params, q, jnp.zeros(9), jnp.zeros(9), jnp.array([0.0, 0.0, params.env.g]),
                    0.2)
        # Q is the wrench the actuators must supply: minus the weights' moment
        np.testing.assert_allclose(-np.asarray(Q[3:6]),
                                   np.asarray(gov.static_moment(params, q, 0.2)), atol=1e-12)


@pytest.mark.slow
def test_trim_roll_moment_is_the_vanes_moment_at_the_hover_trim(params):
    """The governor's closed-form trim (roll φ and the vanes' roll moment) against the full
    nonlinear hover trim (Newton on the plant, tandemarm.trim) and the plant's own vane
    moment there; and it exceeds the level static moment when the arm hangs below."""
    from tandemarm.model.plant import Env, aero_wrench, mixer
    from tandemarm.trim import hover_trim

    for q, pl in (([0.0, 1.2, -0.6], 0.0), ([0.6, 0.65, -0.63], 0.0), ([-0.5, 1.0, -1.5], 0.1),
                  ([0.3, 2.2, -0.4], 0.0)):
        M, phi = gov.trim_roll_moment(params, jnp.asarray(q), pl)
        tr = hover_trim(params, np.asarray(q), pl)
        assert float(phi) == pytest.approx(tr.x[3], abs=2e-5), (q, float(phi), tr.x[3])
        om, de = mixer(params, jnp.asarray(tr.ub))
        aw = aero_wrench(params, jnp.asarray(tr.x), om, de, Env(jnp.zeros(3), jnp.asarray(pl)))
        m_vanes = float(aw.wrench[3])  # at hover the roll moment is the vanes'
        assert float(M) == pytest.approx(m_vanes, rel=2e-3, abs=1e-4), (q, float(M), m_vanes)
        level = float(gov.static_moment(params, jnp.asarray(q), pl)[0])
        assert abs(float(M)) > abs(level)


@pytest.mark.heavy
def test_governor_reshapes_an_untrimmable_posture_and_passes_a_feasible_one(params, design):
    """A reference sweeping the arm out sideways to a posture whose static roll moment is
    beyond the limit is held at the limit (flagged), moves no faster than its catch-up
    speed; a feasible reference passes bit for bit; back inside, it returns."""
    lim = jnp.asarray(design.governor_limit)
    q0 = jnp.asarray(params.arm.q0)
    ts = 0.01
    n = 300
    far = np.array([0.0, math.radians(5.0), 0.0])  # arm almost horizontal, sideways
    assert abs(float(gov.trim_roll_moment(params, jnp.asarray(far))[0])) > float(lim)
    path = [np.asarray(q0) + min(1.0, k / 100) * (far - np.asarray(q0)) for k in range(n)]
    path += [path[-1] + min(1.0, k / 100) * (np.asarray(q0) - path[-1]) for k in range(n)]
    state = gov.governor_init()
    step = jax.jit(lambda s, r: gov.governor_step(params, s, q0, r, jnp.asarray(0.0), lim,
                                                  jnp.asarray(2.0), ts))
    prev, devs, mom = None, [], []
    for k, qk in enumerate(path):
        rate = (path[k] - path[k - 1]) / ts if k else np.zeros(3)
        ref = jnp.concatenate([jnp.asarray(qk), jnp.asarray(rate), jnp.zeros(3)])
        state, out, dev = step(state, ref)
        g = np.asarray(out[:3])
        mom.append(abs(float(gov.trim_roll_moment(params, jnp.asarray(g))[0])))
        devs.append(float(dev))
        if prev is not None:
            assert np.all(np.abs(g - prev) <= (np.abs(rate) + 2.0) * ts + 1e-9)
        prev = g
        if float(dev) < 1e-9:
            np.testing.assert_array_equal(np.asarray(out), np.asarray(ref))
    assert max(mom) <= float(lim) + 1e-6
    assert max(devs) > 0.3  # flagged and reshaped
    assert devs[-1] < 1e-9  # back to the reference once it is feasible again


def test_governor_holds_its_edge_when_the_limit_moves_a_little(params, design):
    """A governed posture on the limit's edge stays put when the (online) limit falls by
    less than RETREAT_TOL, and retreats towards the rest posture at the catch-up speed
    when it falls by more (the retreat lost the vehicle when any change triggered it)."""
    lim = float(design.governor_limit)
    q0 = jnp.asarray(params.arm.q0)
    far = jnp.asarray([0.0, math.radians(5.0), 0.0])
    ts = 0.01
    step = jax.jit(lambda s, r, m: gov.governor_step(params, s, q0, r, jnp.asarray(0.0), m,
                                                     jnp.asarray(2.0), ts))
    ref = jnp.concatenate([far, jnp.zeros(6)])
    state = gov.GovState(q0, jnp.asarray(True))
    for _ in range(400):  # to the edge
        state, _, _ = step(state, ref, jnp.asarray(lim))
    edge = np.asarray(state.g)
    m_edge = abs(float(gov.trim_roll_moment(params, state.g)[0]))
    assert 0.97 * lim < m_edge <= lim + 1e-9
    small = 1.0 - 0.5 * gov.RETREAT_TOL
    s1, _, _ = step(state, ref, jnp.asarray(lim * small))
    np.testing.assert_allclose(np.asarray(s1.g), edge, atol=1e-12)  # held, not thrown back
    s2, _, _ = step(state, ref, jnp.asarray(lim * (1.0 - 2.0 * gov.RETREAT_TOL)))
    moved = np.asarray(s2.g) - edge
    toward = np.asarray(q0) - edge
    assert float(moved @ toward) > 0  # towards the rest posture
    np.testing.assert_allclose(np.abs(moved).max(), 2.0 * ts, rtol=1e-6)  # at catch-up speed


# ------------------------------------------------------------------ gripper, plant, loop


def test_gripper_wrench_is_the_jacobian_transpose(params):
    """Generalised force of a gripper force: the joints' share is Jᵀ f with J the AD
    Jacobian of the forward kinematics, and the power balance f·v_ee = Q·ν holds."""
    from tandemarm.model import multibody as mb

    rng = np.random.default_rng(1)
    for _ in range(5):
        q = jnp.asarray(rng.uniform(-1.0, 1.0, 3))
        f = jnp.asarray(rng.normal(size=3))
        nu = jnp.asarray(rng.normal(size=9))
        w, tau = mb.gripper_wrench(params.arm, q, f)
        J = jax.jacfwd(lambda z: mb.end_effector(params.arm, z))(q)
        np.testing.assert_allclose(np.asarray(tau), np.asarray(J.T @ f), atol=1e-13)
        p = mb.end_effector(params.arm, q)
        v_ee = nu[0:3] + jnp.cross(nu[3:6], p) + J @ nu[6:9]
        np.testing.assert_allclose(float(f @ v_ee),
                                   float(jnp.concatenate([w, tau]) @ nu), atol=1e-12)


def test_tustin_map_keeps_the_unit_circle_response():
    """The inverse bilinear map gives a continuous system whose response at ω_c equals the
    discrete one at e^{jω_d T}, ω_c = (2/T) tan(ω_d T/2)."""
    from tandemarm.sim.wbc_analysis import tustin_to_ct

    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6)) * 0.3
    B, C = rng.normal(size=(6, 2)), rng.normal(size=(2, 6))
    T = 0.01
    Ac, Bc, Cc, Dc = tustin_to_ct(A, B, C, np.zeros((2, 2)), T)
    for wd in (0.5, 10.0, 250.0):
        z = np.exp(1j * wd * T)
        s = 2j / T * math.tan(wd * T / 2)
        Gd = C @ np.linalg.solve(z * np.eye(6) - A, B)
        Gc = Cc @ np.linalg.solve(s * np.eye(6) - Ac, Bc) + Dc
        np.testing.assert_allclose(Gc, Gd, atol=1e-9)


def test_pd_prefilter_of_unit_gain_changes_nothing():
    """A fast unit-gain prefilter in the reference path leaves the outer loop's step
    response unchanged (to its own lag): the AC-retuning loop reduces to the BC's."""
    from tandemarm import published as pub
    from tandemarm.control.pd import _outer_abcd, _step_response

    Kf = pub.kf_variant("swap_columns_13")
    t = np.linspace(0.0, 10.0, 1001)
    base = _outer_abcd(pub.A, pub.B, pub.C, pub.KB, Kf, pub.PD_KP, pub.PD_KD, 0.05)
    fast = (-2000.0 * np.eye(4), 2000.0 * np.eye(4), np.eye(4))
    filt = _outer_abcd(pub.A, pub.B, pub.C, pub.KB, Kf, pub.PD_KP, pub.PD_KD, 0.05, fast)
    for axis in range(4):
        y0 = _step_response(*base, axis, t)[axis]
        y1 = _step_response(*filt, axis, t)[axis]
        assert np.max(np.abs(y1 - y0)) < 2e-3


def test_unknown_controller_is_named(params):
    from tandemarm.sim.scenarios import run_scenarios

    with pytest.raises(ValueError, match="allowed"):
        run_scenarios(["1"], params, controllers=("wbc", "lqr"))


# --------------------------------------------------------------------------- in flight


@pytest.mark.slow
def test_feedforward_cancels_the_arm_wrench(params):
    """A known arm motion (three joints swinging at 0.4-0.7 Hz, ±0.3-0.5 rad about the
    default posture, 10 s, no noise, no wind) with the disturbance observer off, so only the
    model-based feedforward can act: with the arm's motion in the whole-body inverse dynamics
    the vehicle's altitude deviation falls by more than 2.5x and the lateral one and the roll
    by more than a quarter. (Measured 1.6 against 26.8 mm, 47 against 476 mm, 5.3 against
    15.5 deg. The altitude is met through the thrust at once; the lateral reaction can only be
    met by tilting the thrust, through the attitude loop's lag, so there the cancellation is
    partial: docs/wbc.md, "Arm feedforward".) The arm follows its reference to 0.01 rad with
    the feedforward, and to 0.02 rad without it, the vehicle then rolling by 15 deg under it
    (measured 0.0074 and 0.0138 rad)."""
    from tandemarm.sim.wbc_loop import wbc_block_params, wbc_loop

    ts, n = 0.01, 1000
    t = np.arange(n) * ts
    q0 = np.asarray(params.arm.q0)
    amp, w = np.array([0.3, 0.4, 0.5]), 2 * math.pi * np.array([0.4, 0.5, 0.7])
    u = np.clip(t / 2.0, 0.0, 1.0)  # smoothstep ramp-in over 2 s, exact derivatives
    s, sd, sdd = u * u * (3 - 2 * u), np.where(t < 2, 3 * u * (1 - u), 0.0), np.where(
        t < 2, 1.5 - 3 * u, 0.0)
    sn, cs = np.sin(w * t[:, None]), np.cos(w * t[:, None])
    q = q0 + amp * s[:, None] * sn
    qd = amp * (sd[:, None] * sn + s[:, None] * w * cs)
    qdd = amp * (sdd[:, None] * sn + 2 * sd[:, None] * w * cs - s[:, None] * w * w * sn)
    bps, x0s = [], []
    for ff in (True, False):
        des = design_wbc(params, gains=WbcGains(observer=False, arm_feedforward=ff),
                         cache=False)
        bps.append(wbc_block_params(des))
        x0s.append(des.x_trim)
    p_ref = np.tile(np.r_[des.x_trim[0:3], des.x_trim[5]], (n, 1))
    exo = {"p_ref": p_ref, "q_ref": np.concatenate([q, qd, qdd], 1), "payload": np.zeros(n),
           "payload_est": np.zeros(n), "wind": np.zeros((n, 3)), "noise": np.zeros((n, 18))}
    bpb = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *bps)
    res = wbc_loop(ts).run(params, bpb, np.stack(x0s),
                           {k: np.stack([v, v]) for k, v in exo.items()}, batched=True)
    dev = []
    for i in range(2):
        x = res.x[i][:-1]
        assert np.abs(x[:, 12:15] - q).max() < (0.01, 0.02)[i]  # the arm follows
        dev.append((np.abs(x[:, 1] - p_ref[:, 1]).max(), np.abs(x[:, 2] - p_ref[:, 2]).max(),
                    np.abs(x[:, 3] - x0s[i][3]).max()))
    (y_ff, z_ff, r_ff), (y_no, z_no, r_no) = dev
    assert z_ff < z_no / 2.5, (z_ff, z_no)
    assert y_ff < 0.75 * y_no, (y_ff, y_no)
    assert r_ff < 0.85 * r_no, (r_ff, r_no)


@pytest.mark.slow
def test_wbc_beats_bc_on_3_1_with_noise(params):
    """Scenario 3.1 with sensor noise over 4 seeds: the whole-body controller's gripper
    error is below the BC's in every seed and within the issue's ±1 cm."""
    from tandemarm.sim.scenarios import run_scenarios

    for seed in range(4):
        m = run_scenarios(["3.1"], params, controllers=("bc", "wbc"), seed=seed,
                          noise=True)["3.1"].metrics
        e = m["ee_error_max_norm_m"]
        assert e["wbc"] < e["bc"], (seed, e)
        assert e["wbc"] < 0.01, (seed, e)


@pytest.mark.slow
def test_margins_on_the_design_model(params, design):
    """Disk margins of the sampled loop broken at every plant input, on the central-
    difference design model, both arm modes, and the closed loop stable: the issue's
    6 dB / 45° on every input (docs/wbc.md, "The design model and the margins")."""
    from tandemarm.sim.wbc_analysis import linear_loop, margins

    for mode in ("joint", "task"):
        m = margins(linear_loop(params, design, mode=mode))
        assert m["closed_loop_stable"]
        for name, ch in m["channels"].items():
            assert ch["disk_gm_db"] >= 6.0, (mode, name, ch)
            assert ch["disk_pm_deg"] >= 45.0, (mode, name, ch)


def test_targets_table_reports_median_worst_and_verdict():
    """The targets table: per controller the median and the worst of the runs, the lost
    runs summed, and the verdict on the median against each bound."""
    from tandemarm.sim.targets import render_targets

    rng = np.random.default_rng(4)
    vals = {"wbc": [{"3.1 max": float(v), "lost": float(k == 2)}
                    for k, v in enumerate(rng.uniform(0.002, 0.02, 7))],
            "bc": [{"3.1 max": 0.5, "lost": 1.0}] * 7}
    lines = render_targets(vals, over="corner")
    row = next(r for r in lines if r.startswith("| 3.1 gripper error, max"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    e = [v["3.1 max"] for v in vals["wbc"]]
    med, worst = float(np.median(e)), max(e)
    assert cells[2] == f"{1000 * med:.1f} mm ({1000 * worst:.1f} mm)"
    assert cells[3] == "0.500 m (0.500 m)"
    assert cells[4] == ("yes" if med <= 0.01 else "**no**")
    lost = next(r for r in lines if r.startswith("| runs that lost control"))
    assert "1 in 7 corners" in lost and "7 in 7 corners" in lost
    assert lines[-1].startswith("Median over 7 corners")


def test_gain_overrides_keep_the_types_and_name_what_is_wrong():
    g = gains_with(["heading_into_wind=true", "pos_omega=2, 2, 3", "tau_dob=0.04"])
    assert g.heading_into_wind is True and g.pos_omega == (2.0, 2.0, 3.0)
    assert g.tau_dob == 0.04 and g.yaw_omega == WbcGains().yaw_omega
    assert gains_with(["observer=0"]).observer is False
    for bad, match in (("tau_dob", "expected KEY=VALUE"), ("tau_dob=nan", "a finite number"),
                       ("observer=2", "true or false"), ("ref_omega=1,2,3", "4 comma")):
        with pytest.raises(ValueError, match=match):
            gains_with([bad])


@pytest.mark.slow
def test_heading_turns_and_the_arm_keeps_the_gripper(params):
    """Heading into the wind, forced round by the arm's moment alone (gate off): in 3.1 the
    body turns by ~80° and joint 1 turns back, so the gripper error stays that of heading 0
    (within 30 % and the issue's 1 cm): turning the body does not reach the gripper."""
    from tandemarm.sim.scenarios import run_scenarios

    def fly(name, gains):
        d = {"wbc": design_wbc(params, gains=gains_with(gains))} if gains else None
        r = run_scenarios([name], params, controllers=("wbc",), seed=0, noise=True,
                          designs=d)[name]
        lab = r.scenario.runs[0].label
        return r.metrics["runs"][lab]["wbc"], r.traj[(lab, "wbc")]

    base, _ = fly("3.1", None)
    turned, tr = fly("3.1", ["heading_into_wind=true", "heading_arm=true",
                             "heading_gate_force=1e-3"])
    assert np.degrees(np.abs(tr["psi_off"]).max()) > 75.0
    assert np.degrees(np.abs(tr["x"][:, 5]).max()) > 70.0
    e0, e1 = base["ee_error"]["max_norm_m"], turned["ee_error"]["max_norm_m"]
    assert e1 < 0.01 and e1 < 1.3 * e0, (e0, e1)


@pytest.mark.slow
def test_contact_raises_the_arm_stiffness_and_the_push_moves_the_gripper_less(params):
    """Scenario 4 (seed 0, noise on): with the task-mode bandwidth raised by the joint
    observer's contact torque (default, 15 → 20 rad/s) every push displaces the gripper less
    than with it held at 15 rad/s (``arm_omega_contact=15``), the side push by ≥ 15 %
    (a static push deflects a PID-held joint ∝ 1/ω²: (15/20)² = 0.56)."""
    from tandemarm.sim.scenarios import run_scenarios

    def pushes(gains):
        d = {"wbc": design_wbc(params, gains=gains_with(gains))}
        m = run_scenarios(["4"], params, controllers=("wbc",), seed=0, noise=True,
                          designs=d)["4"].metrics["push"]
        return {k: v["wbc"]["max_displacement_m"] for k, v in m.items()}

    stiff, held = pushes([]), pushes(["arm_omega_contact=15"])
    for k in held:
        assert stiff[k] < held[k], (k, stiff[k], held[k])
    assert stiff["push side"] < 0.85 * held["push side"]
    assert max(stiff.values()) < 0.02  # the bound, seed 0
