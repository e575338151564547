"""User missions as data (issue 17, tandemarm.sim.missions): the references they build
against the forward kinematics and the timing they state, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from tandemarm.campaign.spec import SpecError, parse_campaign
from tandemarm.model.multibody import end_effector
from tandemarm.sim.missions import MissionError, build_mission

TS = 0.01
MISSION = {"duration": 20.0, "start": 1.0,
           "gripper": [{"at": [0.0, 0.15, 0.30], "move": 1.5, "dwell": 2.0},
                       {"at": [0.55, 0.10, 0.28], "frame": "earth", "move": 2.0, "dwell": 3.0}],
           "vehicle": [{"at": [0.5, 0.0, 0.0], "t": 2.0, "move": 4.0}],
           "grasp": [{"t": 9.0, "mass": 0.2}]}


def test_waypoints_reached_and_held(params):
    """At the end of each move the forward kinematics of the joint reference is the waypoint
    (Σb; the earth-frame one relative to the vehicle's reference then), held through the
    dwell with zero joint rates."""
    run = build_mission(MISSION, params, ts=TS).runs[0]
    k1 = round((1.0 + 1.5) / TS)  # first move ends
    k2 = round((1.0 + 1.5 + 2.0 + 2.0) / TS)  # second ends
    fk = np.asarray(end_effector(params.arm, run.q_ref[k1, :3]))
    assert np.allclose(fk, [0.0, 0.15, 0.30], atol=1e-9)
    fk2 = np.asarray(end_effector(params.arm, run.q_ref[k2, :3]))
    base = run.base_ref[k2, 0:3]
    assert np.allclose(base, [0.5, 0.0, 0.0], atol=1e-12)  # the vehicle's move ended at 6 s
    assert np.allclose(fk2 + base, [0.55, 0.10, 0.28], atol=1e-9)
    dwell = slice(k2, k2 + round(3.0 / TS))
    assert np.all(run.q_ref[dwell, 3:] == 0.0)
    assert np.allclose(run.ee_ref[k2], fk2, atol=1e-12)


def test_timing_and_derivatives(params):
    """The vehicle's reference: its velocity integrates to its position (exact quintic
    derivatives), it starts at 2 s; the payload steps at the grasp."""
    run = build_mission(MISSION, params, ts=TS).runs[0]
    t = np.arange(run.p_ref.shape[0]) * TS
    x, v, a = run.base_ref[:, 0], run.base_ref[:, 3], run.base_ref[:, 6]
    assert np.all(x[t <= 2.0] == 0.0) and x[-1] == pytest.approx(0.5, abs=1e-15)
    from scipy.integrate import cumulative_trapezoid

    # trapezoid rule: error about h^2 T max|x'''| / 12, 1e-6 m at h = 10 ms
    assert np.allclose(cumulative_trapezoid(v, dx=TS, initial=0.0), x, atol=1e-5)
    assert np.allclose(cumulative_trapezoid(a, dx=TS, initial=0.0), v, atol=1e-5)
    assert np.allclose(run.p_ref[:, 0], x) and np.all(run.p_ref[:, 3] == 0.0)
    assert np.all(run.payload[t < 9.0 - 1e-9] == 0.0) and np.all(run.payload[t >= 9.0] == 0.2)
    assert np.array_equal(run.payload, run.payload_est)


@pytest.mark.parametrize(("change", "match"), [
    ({"duration": 0.0}, r"mission.duration = 0: allowed \(0, 600\]"),
    ({"foo": 1}, r"unknown key\(s\) \['foo'\]"),
    ({"gripper": [{"at": [0.0, 0.0, 2.0]}]}, r"mission.gripper\[0\].at: .*unreachable"),
    ({"gripper": [{"at": [0.0, 0.15]}]}, r"mission.gripper\[0\].at = .*three numbers"),
    ({"gripper": [{"at": [0.0, 0.15, 0.3], "frame": "world"}]}, r"frame = 'world'"),
    ({"gripper": [{"at": [0.0, 0.15, 0.3], "move": 30.0}]}, r"move = 30: allowed \(0, 20\]"),
    ({"vehicle": [{"at": [1.0, 0.0, 0.0], "t": 18.0, "move": 4.0}]}, "after the mission's"),
    ({"grasp": [{"t": 5.0, "mass": 0.9}]}, r"mission.grasp\[0\].mass = 0.9: allowed \[0, 0.5\]"),
    ({"gust": "storm"}, r"mission.gust = 'storm'"),
])
def test_refused_with_the_field_named(params, change, match):
    with pytest.raises(MissionError, match=match):
        build_mission({**MISSION, **change}, params, ts=TS)


def test_campaign_takes_a_user_mission():
    raw = {"campaign": {"mission": "user", "controllers": ["wbc"], "runs": 2},
           "mission": MISSION}
    assert parse_campaign(raw).mission_table["duration"] == 20.0
    with pytest.raises(SpecError, match=r"mission.gripper\[0\].at"):
        parse_campaign({**raw, "mission": {**MISSION, "gripper": [{"at": [0, 0, 2.0]}]}})
    with pytest.raises(SpecError, match=r"\[mission\] .* goes with campaign.mission"):
        parse_campaign({"campaign": {"mission": "2", "controllers": ["bc"], "runs": 2},
                        "mission": MISSION})
    with pytest.raises(SpecError, match=r"\[mission\]"):
        parse_campaign({"campaign": {"mission": "user", "controllers": ["bc"], "runs": 2}})


def test_gripper_target_moves_with_the_vehicle(params):
    """The target the whole-body controller tracks (position, velocity, acceleration in the
    earth frame) is the vehicle's reference plus the arm's forward kinematics: its position
    is the run's gripper target, its velocity the derivative of that position."""
    from scipy.integrate import cumulative_trapezoid

    from tandemarm.sim.scenarios import scenario_signals

    sc = build_mission(MISSION, params, ts=TS)
    run = sc.runs[0]
    n = run.p_ref.shape[0]
    sig = scenario_signals("user", 0, run, params, np.zeros(3), n, 0, noise=False)
    ee = sig["ee_ref"]
    assert np.allclose(ee[:, 0:3], run.gripper_target(np.zeros(3)), atol=1e-12)
    assert np.allclose(cumulative_trapezoid(ee[:, 3:6], dx=TS, axis=0, initial=0.0),
                       ee[:, 0:3] - ee[0, 0:3], atol=1e-4)
    assert np.allclose(cumulative_trapezoid(ee[:, 6:9], dx=TS, axis=0, initial=0.0),
                       ee[:, 3:6] - ee[0, 3:6], atol=1e-3)
    assert np.all(sig["ee_mode"] == 1.0)


def test_random_joint_motion_is_the_chain_stepped_sample_by_sample(params):
    """Scenario 2's joint references (built vectorised, the chain's recursion as IIR filters)
    equal the filter chain stepped one sample at a time from the same random stream, to
    rounding (1e-13 rad, against references of order 1); the rates are the angles'
    derivatives; the angles stay inside the joint limits less the margin."""
    import math

    import scipy.linalg

    from tandemarm.sim.scenarios import (
        JOINT_CORNER_HZ,
        JOINT_MARGIN_DEG,
        random_joint_motion,
        smoothstep,
    )

    n, seed = 1500, 7
    got = random_joint_motion(params, n, TS, seed)
    # the reference: the chain of the module docstring, one sample at a time
    rng = np.random.default_rng(seed)
    tau = 1.0 / (2 * math.pi * JOINT_CORNER_HZ)
    A = (np.diag([-1.0, -1.0, -1.0]) + np.diag([1.0, 1.0], -1)) / tau
    Bw = np.array([1.0 / tau, 0.0, 0.0])
    Phi = scipy.linalg.expm(A * TS)
    P = scipy.linalg.solve_continuous_lyapunov(A, -np.outer(Bw, Bw))
    Lq = np.linalg.cholesky(P - Phi @ P @ Phi.T + 1e-18 * np.eye(3))
    scale = 1.0 / math.sqrt(P[2, 2])
    lo = np.asarray(params.arm.q_min) + math.radians(JOINT_MARGIN_DEG)
    hi = np.asarray(params.arm.q_max) - math.radians(JOINT_MARGIN_DEG)
    c, h, q0 = 0.5 * (lo + hi), 0.5 * (hi - lo), np.asarray(params.arm.q0)
    w, wd, wdd = smoothstep(np.arange(n) * TS, 0.0, 3.0)
    x = np.linalg.cholesky(P + 1e-18 * np.eye(3)) @ rng.standard_normal((3, 3))
    ref = np.zeros((n, 9))
    for k in range(n):
        s, sd, sdd = x[2] * scale, (A @ x)[2] * scale, ((A @ A) @ x)[2] * scale
        th = np.tanh(s)
        g, gd = c + h * th, h * (1 - th**2) * sd
        gdd = h * ((1 - th**2) * sdd - 2 * th * (1 - th**2) * sd**2)
        ref[k, 0:3] = q0 + w[k] * (g - q0)
        ref[k, 3:6] = wd[k] * (g - q0) + w[k] * gd
        ref[k, 6:9] = wdd[k] * (g - q0) + 2 * wd[k] * gd + w[k] * gdd
        x = Phi @ x + Lq @ rng.standard_normal((3, 3))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
    # the rates are the angles' derivatives (after the 3 s ramp-in; central differences,
    # 1.0-1.4e-3 of the largest rate over seeds 0-5; the accelerations carry the chain's
    # noise-driven state, rough at the sample scale, and are checked by the reference above)
    qd_fd = (got[2:, 0:3] - got[:-2, 0:3]) / (2 * TS)
    err = np.abs(qd_fd[399:n - 2] - got[400:n - 1, 3:6]).max()
    assert err < 3e-3 * np.abs(got[:, 3:6]).max()
    # between the initial posture and the band inside the limits (the ramp-in blends them)
    assert np.all(got[:, 0:3] >= np.minimum(lo, q0) - 1e-12)
    assert np.all(got[:, 0:3] <= np.maximum(hi, q0) + 1e-12)
    assert np.all((got[300:, 0:3] > lo) & (got[300:, 0:3] < hi))  # after the ramp: inside


def test_gripper_targets_are_the_kinematics_and_its_derivatives(params):
    """The compiled gripper path and target (scenario 3's, the missions'): the position is
    the forward kinematics row by row, the velocity and acceleration its time derivatives
    along the joint path (central differences of the position, O(T²))."""
    from tandemarm.sim.scenarios import _gripper_targets, build_scenario, gripper_path

    run = build_scenario("3.1", params, ts=TS).runs[0]
    q = run.q_ref
    rows = [0, 700, 1234, q.shape[0] - 1]
    path = np.asarray(gripper_path(params.arm, q[:, :3]))
    for k in rows:
        np.testing.assert_allclose(path[k], np.asarray(end_effector(params.arm, q[k, :3])),
                                   rtol=0, atol=1e-15)
    origin = np.array([0.1, -0.2, -2.0])
    tg = _gripper_targets(params, q, origin)
    np.testing.assert_allclose(tg[:, 0:3], path + origin, rtol=0, atol=1e-15)
    vel_fd = (tg[2:, 0:3] - tg[:-2, 0:3]) / (2 * TS)
    acc_fd = (tg[2:, 3:6] - tg[:-2, 3:6]) / (2 * TS)
    assert np.abs(tg[:, 3:6]).max() > 0.05  # the path moves
    assert np.abs(vel_fd - tg[1:-1, 3:6]).max() < 1e-3 * np.abs(tg[:, 3:6]).max()
    assert np.abs(acc_fd - tg[1:-1, 6:9]).max() < 2e-2 * np.abs(tg[:, 6:9]).max()
