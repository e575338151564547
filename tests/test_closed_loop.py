"""Closed-loop simulation (issue 5): wiring, scenarios, determinism, limits.

The slow tests share two compiled shapes (batch 4 × 15 s for scenario 1, batch 2 × 60 s for
scenario 2) and one controller design (cached on disk by `design_composite`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from tandemarm import load_params
from tandemarm.sim.closed_loop import (
    Block,
    Loop,
    Plant,
    WiringError,
    joint_torque_limits,
    mix_and_clip,
    sensor_noise,
    sensor_sigma,
)
from tandemarm.sim.composite_loop import composite_block_params, composite_loop


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def design(params):
    from tandemarm.control.composite import design_composite

    return design_composite(params, "ours")


# ------------------------------------------------------------------------------ wiring


def _blk(name, ins, outs):
    return Block(name, tuple(ins), tuple(outs), lambda p, b: (),
                 lambda p, b, s, sig: (s, {o: jnp.zeros(1) for o in outs}))


def test_wiring_errors_name_the_signal():
    exo = ("wind", "payload")
    with pytest.raises(WiringError, match="'ghost'"):
        Loop([_blk("a", ["ghost"], ["omega", "delta", "tau"])], exo, ts=0.01)
    with pytest.raises(WiringError, match="already produced"):
        Loop([_blk("a", ["x"], ["omega", "delta", "tau"]), _blk("b", ["x"], ["omega"])], exo,
             ts=0.01)
    with pytest.raises(WiringError, match="plant needs"):
        Loop([_blk("a", ["x"], ["omega", "delta"])], exo, ts=0.01)
    with pytest.raises(WiringError, match="unique"):
        Loop([_blk("a", ["x"], ["omega"]), _blk("a", ["x"], ["delta", "tau"])], exo, ts=0.01)
    with pytest.raises(WiringError, match="ts"):
        Loop([_blk("a", ["x"], ["omega", "delta", "tau"])], exo, ts=0.0)


def test_block_reads_another_blocks_parameters():
    """A parameter coupling that is not a signal (``Block.reads``) is checked at wiring and
    hands the reader the other block's own parameters (one copy)."""
    exo = ("wind", "payload")
    with pytest.raises(WiringError, match="reads the parameters of \\['ghost'\\]"):
        Loop([Block("a", ("x",), ("omega", "delta", "tau"), lambda p, b: (),
                    lambda p, b, s, sig: (s, {}), reads=("ghost",))], exo, ts=0.01)
    src = _blk("src", ["x"], ["omega", "delta"])
    rd = Block("rd", ("x",), ("tau",), lambda p, b: (), lambda p, b, s, sig: (s, {}),
               reads=("src",))
    Loop([src, rd], exo, ts=0.01)  # wires
    bp = {"src": {"k": 3.0}, "rd": {"g": 2.0}}
    seen = Loop._block_params(rd, bp)  # what the loop hands to rd's init and step
    assert seen == {"g": 2.0, "src": {"k": 3.0}} and seen["src"] is bp["src"]
    assert Loop._block_params(src, bp) is bp["src"]  # a block that reads nothing: as given
    # the composite loop declares the L1 block's use of the inner block's gains, and the
    # L1 block's own parameters no longer carry a copy of them
    blocks = {b.name: b for b in composite_loop(0.01).blocks}
    assert blocks["l1"].reads == ("inner",)
    from tandemarm.control.composite import placeholder_design

    bps = composite_block_params(placeholder_design(), adaptive=True)
    assert "inner" not in bps["l1"] and "Kf_inv" in bps["inner"]


def test_a_loop_flies_another_plant(params):
    """A :class:`Plant` of one's own: wired by its own inputs, stepped by the same engine,
    with its parameters from ``bparams["plant"]``. Here ẋ₀ = k u, ẋ₁ = x₀ (a double
    integrator) under a constant command, where RK4 is exact: after N samples of ts,
    x₀ = k u N ts and x₁ = k u (N ts)² / 2."""

    def rhs(p, pp, x, held):
        return jnp.zeros(18).at[0].set(pp["k"] * held[0][0]).at[1].set(x[0])

    dbl = Plant(inputs=("u",), rhs=rhs)
    gain = Block("gain", ("cmd",), ("u",), lambda p, b: (), lambda p, b, s, sig: (
        s, {"u": jnp.atleast_1d(sig["cmd"])}))
    with pytest.raises(WiringError, match="plant needs"):
        Loop([_blk("a", ["x"], ["v"])], ("cmd",), ts=0.01, plant=dbl)
    with pytest.raises(WiringError, match="named 'plant'"):
        Loop([Block("plant", ("cmd",), ("u",), gain.init, gain.step)], ("cmd",), ts=0.01,
             plant=dbl)
    loop = Loop([gain], ("cmd",), ts=0.01, n_sub=3, plant=dbl)
    n = 50
    res = loop.run(params, {"plant": {"k": jnp.asarray(2.0)}}, np.zeros(18),
                   {"cmd": np.full(n, 0.5)})
    T = n * 0.01
    np.testing.assert_allclose(res.x[-1, 0], 2.0 * 0.5 * T, rtol=1e-12)
    np.testing.assert_allclose(res.x[-1, 1], 2.0 * 0.5 * T**2 / 2, rtol=1e-12)
    assert "sat_speed" not in res.signals  # the vehicle's servo line is not this plant's


def test_run_rejects_missing_exogenous(params, design):
    loop = composite_loop(design.ts)
    with pytest.raises(WiringError, match="missing"):
        loop.run(params, composite_block_params(design, adaptive=False), design.x_trim,
                 {"p_ref": np.zeros((3, 4))})


def test_torque_speed_envelope(params):
    """DC-motor line: full torque at rest, none at the no-load speed, braking capped."""
    ts, w0 = params.joint.torque_max, params.joint.speed_max
    lo, hi = joint_torque_limits(params, jnp.array([0.0, 0.5 * w0, -w0]))
    np.testing.assert_allclose(hi, [ts, 0.5 * ts, ts])
    np.testing.assert_allclose(lo, [-ts, -ts, 0.0], atol=1e-15)


def _stall_run(params, n_sub, n=50):
    """Hover rotor speeds, vanes at trim, joint 3 commanded at the stall torque, 0.5 s."""
    from tandemarm.model.plant import mixer
    from tandemarm.trim import hover_trim

    tr = hover_trim(params)
    om, de = mixer(params, jnp.asarray(tr.ub))
    tau = jnp.array([0.0, 0.0, float(params.joint.torque_max)])
    blk = Block("cmd", ("x",), ("omega", "delta", "tau"), lambda p, b: (),
                lambda p, b, s, sig: (s, {"omega": om, "delta": de, "tau": tau}))
    loop = Loop([blk], ("wind", "payload"), ts=0.01, n_sub=n_sub)
    return loop.run(params, {}, jnp.asarray(tr.x), {"wind": np.zeros((n, 3)),
                                                     "payload": np.zeros(n)})


@pytest.mark.slow
def test_servo_line_is_stable_at_the_controller_step(params):
    """At stall torque the joint runs up the torque–speed line to just under ω_0.

    Explicitly (before the implicit treatment) the line's damping, −3000 1/s on the light
    distal joint, made RK4 at 10 ms swing the joint to −119 rad/s and at 5 ms settle at
    1.3 rad/s. Now the default step and 5 ms agree with a 2.5 ms reference within 0.02 rad/s
    after 0.1 s, stay within 0.9–1 ω_0 over 0.05–0.2 s (bounded by 1.35 ω_0 in the first
    sample's transient) and the line is flagged.
    """
    w0 = float(params.joint.speed_max)
    ref = _stall_run(params, 4).x[:, 17]
    for n_sub in (1, 2):
        r = _stall_run(params, n_sub)
        qd = r.x[:, 17]
        assert np.all(np.abs(qd) < 1.35 * w0), (n_sub, qd.min(), qd.max())
        assert np.all(np.abs(qd[10:] - ref[10:]) < 0.02), (n_sub, np.abs(qd - ref).max())
        # on the line, loaded only by gravity and the base's reaction: just under ω_0
        assert np.all((0.9 * w0 < qd[5:21]) & (qd[5:21] < w0)), qd[5:21]
        assert r.signals["sat_speed"][5:, 2].all() and not r.signals["sat_speed"][:, :2].any()


def test_sensor_noise_statistics_and_seed(params):
    a = sensor_noise(params, 20000, 3)
    np.testing.assert_array_equal(a, sensor_noise(params, 20000, 3))
    sig = sensor_sigma(params)
    ratio = a.std(axis=0) / sig
    # standard error of a sample std over 20000 draws is 0.5 %: 5 sigma band
    assert np.all(np.abs(ratio - 1) < 0.025), ratio
    gyro = float(params.sensor.gyro_noise_density) * np.sqrt(float(params.sensor.bandwidth))
    np.testing.assert_allclose(sig[9:12], gyro)


# ------------------------------------------------------------------------- scenarios


@pytest.mark.slow
def test_scenario1_bc_settles_without_steady_state_error(params, design):
    from tandemarm.sim.scenarios import run_scenarios

    m = run_scenarios(["1"], params, controllers=("bc",), design=design)["1"].metrics
    for label, runs in m["runs"].items():
        st = runs["bc"]["step"]
        tol = 0.05 if st["axis"] == "psi" else 1e-3  # deg or m, after 14 s
        assert abs(st["steady_state_error"]) < tol, (label, st)
        assert st["settling_time_2pct_s"] < 10.0, (label, st)
        assert not runs["bc"]["limits"]["lost_control"]


@pytest.fixture(scope="module")
def scenario2(params, design):
    from tandemarm.sim.scenarios import run_scenarios

    return {s: run_scenarios(["2"], params, design=design, seed=s)["2"] for s in (0, 1, 2, 3)}


@pytest.mark.slow
def test_scenario2_ac_reduces_lateral_error(scenario2):
    """The paper's central claim (Table 3), computed for both controllers over 4 seeds.

    It holds where the vanes stay within their travel (seeds 1, 2: AC/BC ≈ 0.25 in y). With
    seeds 0 and 3 the arm reaches sideways postures whose roll moment exceeds the vanes'
    authority and the AC's vanes hit their 25° stops; with the actuator-aware predictor
    seed 3 still shows the reduction (0.37 against 0.40 m), seed 0 does not (0.75 against
    0.46 m; docs/paper-audit.md C6). The test asserts: every seed without vane saturation of
    the AC shows the reduction, and so do at least 3 of the 4 seeds.
    """
    better = 0
    for seed, r in scenario2.items():
        t3 = r.metrics["table3"]["ours"]
        sat = r.metrics["runs"]["random joints"]["ac"]["limits"]["delta_saturated_fraction"]
        if t3["ac"]["y"] < t3["bc"]["y"]:
            better += 1
        else:
            assert sat > 0, (seed, t3)
    assert better >= 3, better


@pytest.mark.slow
def test_same_seed_is_bit_identical(params, design, scenario2):
    from tandemarm.sim.scenarios import run_scenarios

    again = run_scenarios(["2"], params, design=design, seed=1)["2"]
    for key, tr in scenario2[1].traj.items():
        for name in ("x", "u_b", "tau", "f_hat"):
            np.testing.assert_array_equal(tr[name], again.traj[key][name])


@pytest.mark.slow
def test_arm_tracks_its_reference_in_flight(scenario2):
    """Computed-torque PID with the measured platform motion: joint error in flight, in the
    runs whose vehicle stays within its actuators (no vane saturation; where the vanes
    saturate the vehicle rocks by up to 35° and the error grows to ~0.04 rad)."""
    checked = 0
    for r in scenario2.values():
        for (label, c), tr in r.traj.items():
            if r.metrics["runs"][label][c]["limits"]["delta_saturated_fraction"] > 0:
                continue
            err = np.abs(tr["x"][:-1, 12:15] - tr["q_ref"][:, 0:3])
            assert err.max() < 0.02, (c, err.max(axis=0))  # rad, while the base moves
            checked += 1
    assert checked >= 4


@pytest.mark.slow
def test_massless_arm_leaves_the_vehicle_alone(params, design):
    """No-arm limit: with (nearly) massless links, moving the joints does not move the
    vehicle: its states match a run with the joints held, to the mass ratio."""
    from tandemarm.sim.scenarios import build_scenario, random_joint_motion

    eps = 1e-7
    p0 = params.replace(**{"arm.link_mass": [eps] * 3,
                           "arm.link_inertia": (np.asarray(params.arm.link_inertia)
                                                * eps).tolist()})
    sc = build_scenario("2", p0, ts=design.ts, seed=4)
    run = sc.runs[0]
    n = 1500
    moving = random_joint_motion(p0, n, design.ts, seed=4)
    held = np.zeros_like(moving)
    held[:, :3] = np.asarray(p0.arm.q0)
    loop = composite_loop(design.ts)
    bp = composite_block_params(design, adaptive=False)
    out = []
    for q in (moving, held):
        exo = {"p_ref": run.p_ref[:n], "q_ref": q, "payload": np.zeros(n),
               "payload_est": np.zeros(n), "wind": np.zeros((n, 3)),
               "noise": np.zeros((n, 18))}
        out.append(loop.run(p0, bp, design.x_trim, exo))
    assert np.abs(out[0].x[:, 12:15] - out[1].x[:, 12:15]).max() > 0.5  # the arm did move
    dev = np.abs(out[0].x[:, :12] - out[1].x[:, :12]).max()
    assert dev < 1e-4, dev


def test_mixer_deficit_inverts_the_mixer(params):
    """The u_b change the L1 predictor is given for a clipped actuator command: for the
    linear mixer, mapping an actuator difference back gives the u_b difference exactly, and
    nothing where nothing was clipped."""
    from tandemarm.model.plant import mixer
    from tandemarm.sim.composite_loop import mixer_deficit

    rng = np.random.default_rng(0)
    for _ in range(20):
        u1, u2 = rng.uniform(-1.5, 1.5, (2, 4))
        (o1, d1), (o2, d2) = mixer(params, jnp.asarray(u1)), mixer(params, jnp.asarray(u2))
        np.testing.assert_allclose(mixer_deficit(params, o1 - o2, d1 - d2), u1 - u2,
                                   atol=1e-12)
    om, de, om_c, de_c = mix_and_clip(params, jnp.array([0.95, 0.1, 0.02, -0.01]))
    np.testing.assert_array_equal(mixer_deficit(params, om_c - om, de_c - de), 0.0)
    # beyond the vanes' travel the deficit is the u_rol the stops take off, nothing else
    u = jnp.array([0.95, 5.0, 0.0, 0.0])
    om, de, om_c, de_c = mix_and_clip(params, u)
    du = np.asarray(mixer_deficit(params, om_c - om, de_c - de))
    np.testing.assert_allclose(du, [0.0, params.mixer.delta_max / params.mixer.delta_rol - 5.0,
                                    0.0, 0.0], atol=1e-12)


@pytest.mark.slow
def test_actuator_aware_predictor(params, design, scenario2):
    """Scenario 2, AC: where nothing is clipped the actuator-aware L1 predictor changes
    nothing (seed 1, bit for bit); with seed 5 the arm's moment exceeds the vanes' authority,
    and the predictor as printed loses control (tilt beyond 90°) while the aware one stays
    in the envelope, with a lateral RMSE below the BC's (docs/paper-audit.md C6)."""
    from tandemarm.sim.scenarios import run_scenarios

    key = ("random joints", "ac")
    plain1 = run_scenarios(["2"], params, design=design, seed=1, sat_aware=False)["2"]
    assert plain1.metrics["runs"][key[0]]["ac"]["limits"]["delta_saturated_fraction"] == 0
    np.testing.assert_array_equal(plain1.traj[key]["x"], scenario2[1].traj[key]["x"])
    runs = {a: run_scenarios(["2"], params, design=design, seed=5, sat_aware=a)["2"]
            for a in (False, True)}
    lim = {a: r.metrics["runs"][key[0]]["ac"]["limits"] for a, r in runs.items()}
    assert lim[False]["lost_control"] and not lim[True]["lost_control"]
    t3 = runs[True].metrics["table3"]["ours"]
    assert t3["ac"]["y"] < t3["bc"]["y"]
    assert runs[True].metrics["l1_sat_aware"] and not runs[False].metrics["l1_sat_aware"]


def test_composite_design_round_trip(design):
    from tandemarm.control.composite import CompositeDesign

    back = CompositeDesign.from_json(design.to_json())
    np.testing.assert_array_equal(back.Kb, design.Kb)
    np.testing.assert_array_equal(back.x_trim, design.x_trim)
    lp = back.l1_params()
    np.testing.assert_allclose(np.asarray(lp.E), np.asarray(design.l1["E"]))
    assert dataclasses.is_dataclass(lp)


def test_sensor_delay_is_a_fifo_of_whole_samples(params):
    """y_k = x_{k−d} + noise_{k−d}; before the FIFO fills, the first measurement repeats."""
    from tandemarm.sim.closed_loop import sensor_block

    blk = sensor_block(2)
    st = blk.init(params, None)
    outs = []
    for k in range(5):
        x = jnp.full(18, float(k))
        st, out = blk.step(params, None, st, {"x": x, "noise": jnp.zeros(18)})
        outs.append(float(out["y"][0]))
    assert outs == [0.0, 0.0, 0.0, 1.0, 2.0]
    st0 = sensor_block(0)
    _, out = st0.step(params, None, st0.init(params, None),
                      {"x": jnp.ones(18), "noise": jnp.full(18, 0.5)})
    np.testing.assert_array_equal(out["y"], 1.5)
    with pytest.raises(WiringError, match="delay"):
        sensor_block(-1)


@pytest.mark.slow
def test_sensor_noise_response_is_small_and_linear(params, design):
    """Hover with the arm at its posture, 5 s, sensor noise ×0, ×1, ×2 (BC and AC, one batch).

    The noise must reach the loop (the runs differ), leave it in its small-signal range (the
    largest deviation from the noise-free run < 5 cm in position, < 2° in attitude and joints;
    measured 3.6–6.8 mm, 0.2–0.5° and 0.3°) and act linearly there: doubling the noise
    doubles the deviation (within 5 %; measured within 1.4 %)."""
    import jax

    n = 500
    loop = composite_loop(design.ts)
    q_ref = np.zeros((n, 9))
    q_ref[:, :3] = np.asarray(params.arm.q0)
    base = sensor_noise(params, n, 1)
    runs = [(a, s) for a in (False, True) for s in (0.0, 1.0, 2.0)]
    bps = [composite_block_params(design, adaptive=a) for a, _ in runs]
    bpb = jax.tree.map(lambda *a: jnp.stack(a), *bps)
    exo = {"p_ref": np.zeros((n, 4)), "q_ref": q_ref, "payload": np.zeros(n),
           "payload_est": np.zeros(n), "wind": np.zeros((n, 3)), "noise": base}
    exob = {k: np.stack([v * s if k == "noise" else v for _, s in runs]) for k, v in exo.items()}
    res = loop.run(params, bpb, np.stack([design.x_trim] * len(runs)), exob, batched=True)
    for i in (0, 3):  # BC, AC
        x0, x1, x2 = res.x[i], res.x[i + 1], res.x[i + 2]
        for sl, cap in ((slice(0, 3), 0.05), (slice(3, 6), np.radians(2.0)),
                        (slice(12, 15), np.radians(2.0))):
            d1 = np.abs(x1[:, sl] - x0[:, sl]).max()
            d2 = np.abs(x2[:, sl] - x0[:, sl]).max()
            assert 0 < d1 < cap, (i, sl, d1)
            assert 1.9 < d2 / d1 < 2.1, (i, sl, d1, d2)


def test_map_lanes_keeps_order_raises_and_drops_what_did_not_start():
    import threading
    import time

    from tandemarm.xla import map_lanes

    seen = []
    assert map_lanes(lambda i: i * i, range(7), threads=3) == [i * i for i in range(7)]
    assert map_lanes(lambda i: i + 1, [4, 5], threads=1) == [5, 6]
    lock = threading.Lock()

    def fn(i):
        with lock:
            seen.append(i)
        if i == 1:
            raise RuntimeError("lane 1 failed")
        time.sleep(0.05)
        return i

    with pytest.raises(RuntimeError, match="lane 1"):
        map_lanes(fn, range(40), threads=2)
    assert len(seen) < 40  # the lanes not started when it failed were dropped
