"""Hover trim (``tandemarm.trim.hover_trim``) checked independently of the solver.

* The trim point is evaluated again in the plant with the *torque-driven* joints
  (``joint_mode="torque"``, u = trim.u, i.e. the holding torques fed as inputs): all
  vehicle accelerations ẋ[6:12] and joint accelerations ẋ[15:18] must vanish, although the
  solver worked with the prescribed-motion joints.
* The holding torques equal the gradient of the arm's potential energy in gravity,
  computed here from the link COMs (``multibody.arm_kinematics`` + ``arm.link_com``) and
  ``jax.grad``. Sign: the servo torque is τ = +∂V/∂q with V = −Σ m_i g_b·c_i(q) (the
  generalised gravity force is −∂V/∂q and the servo balances it); ``rnea`` returns the
  torque the servo applies, so ``trim.joint_torque`` = +∂V/∂q.
* The sum of the duct thrusts carries the weight: Σ T cos φ cos θ ≈ (m_b + m_arm + m_p) g
  within the vane forces (measured 0.995–1.003 within the vane travel).
* Symmetry: the arm hanging straight down (q0) needs no roll, pitch or yaw input.

Feasibility (measured by scanning the vane input u_rol over [−3, 3], i.e. |δ| ≤ 60°, with
u_alt and φ solved for the side and vertical forces, and looking for a zero of the roll
acceleration ṗ; these postures are symmetric in pitch and yaw):

* (0, 60, −30)° with 0.1 kg balances only at δ ≈ 30° > δ_max = 25° (past the vanes' 10°
  stall, on the flat-plate branch): hover_trim returns it with ``Trim.limits`` naming the
  vanes; with 0.5 kg it has no solution for |δ| ≤ 60° (TrimError);
* (0, 90, −90)° with 0.5 kg has no solution for |δ| ≤ 60° (TrimError);
* everything else in ``POSTURES`` × ``PAYLOADS`` trims with |δ| ≤ 8.4°;
* the arm straight out sideways, (0, 0, 0)°, balances without payload only at δ ≈ 33°
  (flagged in ``Trim.limits``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm.model import multibody as mb
from tandemarm.model import rotations as rot
from tandemarm.model.plant import Env, plant
from tandemarm.trim import TrimError, hover_trim

P = tandemarm.load_params()

POSTURES = [(0, 90, 0), (0, 60, -30), (30, 90, -45), (-45, 120, -60), (0, 90, -90)]  # deg
PAYLOADS = [0.0, 0.1, 0.5]  # kg
# no trim within the actuator limits (module docstring)
BEYOND_LIMITS = {((0, 60, -30), 0.1), ((0, 60, -30), 0.5), ((0, 90, -90), 0.5)}
FEASIBLE = [(q, m) for q in POSTURES for m in PAYLOADS if (q, m) not in BEYOND_LIMITS]
NO_SOLUTION = [((0, 90, -90), 0.5), ((0, 60, -30), 0.5)]  # no balance for |δ| ≤ 60°

_plant = jax.jit(plant, static_argnames="joint_mode")

# hover_trim's first call compiles its residual Jacobian (~25 s on 2 cores): every test that
# solves a trim is marked slow
slow = pytest.mark.slow


@pytest.fixture(scope="module")
def trims():
    return {(q, m): hover_trim(P, np.radians(q), m) for q, m in FEASIBLE}


def _arm_potential(q, g_b, payload):
    """V(q) = −Σ m_i g_b·c_i [J] of links and payload, vehicle frame (vehicle held)."""
    kin = mb.arm_kinematics(P.arm, q)
    V = -payload * g_b @ kin.o[3]  # payload: point mass at the Σ3 origin
    for i in range(3):
        c = kin.o[i + 1] + kin.R[i + 1] @ jnp.asarray(P.arm.link_com[i])
        V = V - P.arm.link_mass[i] * g_b @ c
    return V


_grad_potential = jax.jit(jax.grad(_arm_potential))


def _ids(cases):
    return [f"q={q}-m={m}" for q, m in cases]


@slow
@pytest.mark.parametrize(("q", "m"), FEASIBLE, ids=_ids(FEASIBLE))
def test_trim_residual_and_independent_plant_check(trims, q, m):
    """Residual < 1e-9; the plant with torque-driven joints at (x, u) has no acceleration."""
    tr = trims[(q, m)]
    assert tr.residual < 1e-9
    assert tr.payload == m
    assert tr.x.shape == (18,) and tr.u.shape == (7,)
    np.testing.assert_array_equal(tr.x[12:15], np.radians(q))
    assert np.all(tr.x[[0, 1, 2, 5]] == 0) and np.all(tr.x[6:12] == 0) and np.all(tr.x[15:] == 0)
    np.testing.assert_array_equal(tr.u[4:7], tr.joint_torque)
    np.testing.assert_array_equal(tr.u[0:4], tr.ub)
    xdot = np.asarray(_plant(P, jnp.asarray(tr.x), jnp.asarray(tr.u), Env.calm(m),
                             joint_mode="torque"))
    assert np.max(np.abs(xdot[6:12])) < 1e-9, f"vehicle accelerations {xdot[6:12]}"
    assert np.max(np.abs(xdot[15:18])) < 1e-9, f"joint accelerations {xdot[15:18]}"
    assert np.max(np.abs(xdot[0:6])) < 1e-15  # at rest: no position or angle rates
    assert np.max(np.abs(xdot[12:15])) == 0.0


@slow
@pytest.mark.parametrize(("q", "m"), FEASIBLE, ids=_ids(FEASIBLE))
def test_trim_within_actuator_limits(trims, q, m):
    """These trims are flyable: vanes within ±δ_max, rotors within [Ω_min, Ω_max], servo
    torques within their stall torque, and the trim reports no exceeded limit."""
    tr = trims[(q, m)]
    assert tr.limits == ()
    mx = P.mixer
    assert np.all(np.abs(tr.delta) <= mx.delta_max), np.degrees(tr.delta)
    assert np.all((tr.omega >= mx.omega_min) & (tr.omega <= mx.omega_max)), tr.omega
    assert np.all(np.abs(tr.joint_torque) <= P.joint.torque_max), tr.joint_torque


@slow
@pytest.mark.parametrize(("q", "m"), FEASIBLE, ids=_ids(FEASIBLE))
def test_thrust_carries_weight(trims, q, m):
    """Σ T cos φ cos θ = total weight within 2 % (the vanes' drag and tilted lift)."""
    tr = trims[(q, m)]
    weight = (P.vehicle.mass + float(np.sum(P.arm.link_mass)) + m) * P.env.g
    assert np.all(tr.thrust > 0)
    vertical = float(np.sum(tr.thrust)) * np.cos(tr.x[3]) * np.cos(tr.x[4])
    assert vertical / weight == pytest.approx(1.0, abs=0.02), (vertical, weight)


@slow
@pytest.mark.parametrize(("q", "m"), FEASIBLE, ids=_ids(FEASIBLE))
def test_holding_torques_are_gravity_torques(trims, q, m):
    """τ = +∂V/∂q of the arm's potential energy, at the trim attitude (to 1e-12 N m)."""
    tr = trims[(q, m)]
    R = np.asarray(rot.euler_to_rotation(*tr.x[3:6]))
    g_b = R.T @ np.array([0.0, 0.0, P.env.g])
    dV = np.asarray(_grad_potential(jnp.asarray(tr.x[12:15]), jnp.asarray(g_b), m))
    np.testing.assert_allclose(tr.joint_torque, dV, rtol=0, atol=1e-12)


@slow
@pytest.mark.parametrize("m", PAYLOADS)
def test_symmetric_posture_is_level_and_balanced(trims, m):
    """Arm straight down (q0): φ = θ = 0, u_rol = u_pit = u_yaw = 0, four equal rotor speeds."""
    q0 = tuple(round(float(v)) for v in np.degrees(P.arm.q0))
    assert q0 == (0, 90, 0)
    tr = trims[(q0, m)]
    assert np.max(np.abs(tr.x[3:5])) < 1e-12, tr.x[3:5]
    assert np.max(np.abs(tr.ub[1:4])) < 1e-12, tr.ub
    assert np.ptp(tr.omega) < 1e-9 * tr.omega[0], tr.omega
    assert tr.thrust[0] == pytest.approx(tr.thrust[1], rel=1e-12)
    assert np.max(np.abs(tr.joint_torque)) < 1e-12
    assert 0.5 < tr.ub[0] < 1.5


@slow
def test_default_posture_is_q0(trims):
    tr = hover_trim(P)
    ref = trims[((0, 90, 0), 0.0)]
    np.testing.assert_allclose(tr.u, ref.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.x, ref.x, rtol=0, atol=1e-12)


@slow
def test_payload_raises_thrust(trims):
    """More payload, more rotor speed (same posture)."""
    omega = [float(np.mean(trims[((0, 90, 0), m)].omega)) for m in PAYLOADS]
    assert omega[0] < omega[1] < omega[2]


@slow
@pytest.mark.parametrize(("q", "m"), NO_SOLUTION, ids=_ids(NO_SOLUTION))
def test_infeasible_posture_raises(q, m):
    """Arm far out sideways with a payload: the vanes cannot hold the roll moment."""
    with pytest.raises(TrimError, match="did not converge") as info:
        hover_trim(P, np.radians(q), m)
    msg = str(info.value)
    assert "posture" in msg and "residual" in msg, msg


# balance exists only past the vane travel: (0, 60, −30)° + 0.1 kg at δ ≈ 30°, the arm
# straight out sideways (0, 0, 0)° at δ ≈ 33° (both past the 10° stall, flat-plate branch)
PAST_VANE_TRAVEL = [((0, 60, -30), 0.1), ((0, 0, 0), 0.0)]


@slow
@pytest.mark.parametrize(("q", "m"), PAST_VANE_TRAVEL, ids=_ids(PAST_VANE_TRAVEL))
def test_trim_beyond_vane_travel_is_flagged(q, m):
    """A balance that needs |δ| > δ_max = 25° is returned with the exceeded limit named."""
    tr = hover_trim(P, np.radians(q), m)
    assert tr.residual < 1e-9
    assert np.all(np.abs(tr.delta) > P.mixer.delta_max), np.degrees(tr.delta)
    assert len(tr.limits) == 2, tr.limits  # front and rear vanes
    for text in tr.limits:
        assert "vanes" in text and "beyond" in text and "25.0 deg" in text, text


@pytest.mark.parametrize("m", [-0.1, 0.5 + 1e-6, 0.6, 2.0])
def test_payload_out_of_range_raises(m):
    with pytest.raises(TrimError, match=r"payload .* outside \[0, 0.5\] kg"):
        hover_trim(P, None, m)


# ---------------------------------------------------------------- hover in a steady wind


@slow
def test_side_wind_trim_tilts_by_the_lateral_force_derivative():
    """In a small steady side wind v the trim rolls into it by tan φ = F_y'·v / W, with F_y'
    the plant's lateral force per airspeed by central differences at hover (an independent
    path: the aerodynamics directly, no trim), to the small-angle error."""
    import jax.numpy as jnp

    from tandemarm.model.plant import Env, aero_wrench, mixer

    tr0 = hover_trim(P)
    om, de = mixer(P, jnp.asarray(tr0.ub))

    def fy(vy):
        x = jnp.asarray(tr0.x).at[7].set(vy)  # vehicle moving at vy in still air
        return float(aero_wrench(P, x, om, de, Env(jnp.zeros(3), jnp.asarray(0.0))).wrench[1])

    h = 0.05
    dfy = (fy(h) - fy(-h)) / (2 * h)  # N/(m/s), body y force per vehicle speed
    W = (P.vehicle.mass + np.sum(P.arm.link_mass)) * P.env.g
    for v in (0.25, 0.5):
        tr = hover_trim(P, wind=np.array([0.0, v, 0.0]))
        # a wind towards +y is the vehicle moving at −v through the air: a force −F_y'·v
        # (F_y' < 0, so along +y), balanced by the thrust tilted with φ < 0
        expect = -np.degrees(np.arctan(-dfy * v / W))
        assert np.degrees(tr.x[3]) == pytest.approx(expect, rel=0.03), (v, tr.x[3], expect)
        assert abs(tr.x[4]) < 1e-9


@slow
def test_head_wind_trim_needs_no_vanes():
    """A wind along x is met by pitch (the rotors' differential): by the vehicle's lateral
    symmetry the trim has no roll and no vane deflection (the arm hangs in the y–z plane)."""
    tr = hover_trim(P, wind=np.array([3.0, 0.0, 0.0]))
    assert abs(tr.x[3]) < 1e-9 and np.max(np.abs(tr.delta)) < 1e-9
    assert np.degrees(tr.x[4]) > 3.0  # nose up into the wind
    tr0 = hover_trim(P, wind=np.zeros(3))
    np.testing.assert_allclose(tr0.u, hover_trim(P).u, atol=1e-12)


@slow
def test_steady_wind_limits_are_the_edge_of_the_unstalled_trim():
    """audit.steady_wind_limits' side limit at rest: the trim just below it keeps the vanes
    inside the window, the trim just above it does not (or has none); the arm held out to
    +y lowers the +y limit and raises the −y one (its moment adds to one side's)."""
    import math

    from tandemarm.audit import steady_wind_limits
    from tandemarm.control.allocation import stall_angle

    out = steady_wind_limits(P, v_max=8.0, resolution=0.05)
    window = math.degrees(stall_angle(P)) - 1.0
    rest, side = out["postures"]
    v = rest["side_pos"]["wind_m_s"]
    assert 1.0 < v < 8.0
    below = hover_trim(P, np.radians(rest["q_deg"]),
                       wind=np.array([0.0, v, 0.0]))
    assert np.degrees(np.abs(below.delta)).max() <= window and not below.limits
    try:
        above = hover_trim(P, np.radians(rest["q_deg"]), wind=np.array([0.0, v + 0.1, 0.0]))
        assert np.degrees(np.abs(above.delta)).max() > window or above.limits
    except TrimError:
        pass
    assert rest["side_neg"]["wind_m_s"] == pytest.approx(v, abs=0.06)  # symmetric at rest
    assert side["gripper_y_m"] > 0.15
    assert side["side_pos"]["wind_m_s"] < v < side["side_neg"]["wind_m_s"]
    assert rest["head"]["wind_m_s"] > v
    g = out["gusts"]["light"]
    assert g["sigma_v_m_s"] > 0 and 0 < g["share_beyond"]["rest"] < g["share_beyond"][
        "3.x gripper out"] < 1


@slow
def test_downward_gripper_force_trims_as_a_payload():
    """A steady downward force m g on the gripper and a payload m held at the gripper load
    the vehicle alike (same force at the same point): the two hover trims agree, inputs,
    attitude and joint holding torques; a force up lowers the thrust instead."""
    q = np.radians([20.0, 80.0, -60.0])
    m = 0.2
    g = float(P.env.g)
    pushed = hover_trim(P, q, f_ee=np.array([0.0, 0.0, m * g]))
    carried = hover_trim(P, q, payload=m)
    np.testing.assert_allclose(pushed.ub, carried.ub, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(pushed.x[3:5], carried.x[3:5], atol=1e-11)
    np.testing.assert_allclose(pushed.joint_torque, carried.joint_torque, atol=1e-9)
    up = hover_trim(P, q, f_ee=np.array([0.0, 0.0, -m * g]))
    assert up.ub[0] < hover_trim(P, q).ub[0] < pushed.ub[0]


@slow
def test_push_limit_is_the_edge_of_the_unstalled_trim():
    """audit.push_limits: the side push just below the nominal limit is trimmed with the vanes
    inside the window, just above it is not; a lighter vehicle with the larger duct share
    (less exit flow, a smaller window) holds less, a heavier one more."""
    import math

    from tandemarm.audit import push_limits
    from tandemarm.control.allocation import stall_angle
    from tandemarm.sim.scenarios import PUSHES

    out = push_limits(P, resolution=0.05)
    window = math.degrees(stall_angle(P)) - 1.0
    side = dict(PUSHES)["push side"]
    rows = {r["case"]: r for r in out["cases"]}
    f = rows["nominal"]["limit_N"]["push side"]
    assert 0.5 < f < out["cases"][0]["limit_N"]["push up"]
    q = np.radians(out["posture_deg"])
    below = hover_trim(P, q, f_ee=(f - 0.01) * np.asarray(side))
    assert np.degrees(np.abs(below.delta)).max() <= window and not below.limits
    try:
        above = hover_trim(P, q, f_ee=(f + 0.06) * np.asarray(side))
        assert np.degrees(np.abs(above.delta)).max() > window or above.limits
    except TrimError:
        pass
    weak, heavy = rows["mass -10 %, k_duct +20 %"], rows["mass +10 %, k_duct -20 %"]
    assert weak["window_edge_Nm"] < rows["nominal"]["window_edge_Nm"] < heavy["window_edge_Nm"]
    assert weak["limit_N"]["push side"] < f < heavy["limit_N"]["push side"]


def test_require_flyable_keeps_the_trim_on_disk(params, tmp_path, monkeypatch):
    """The trim at the initial posture is written once beside the compilation cache and read
    back equal to the solved one; other parameters get another file, and a stored trim
    beyond the actuator limits is still refused (issue 16)."""
    from tandemarm.trim import require_flyable, trim_cache_path

    monkeypatch.setenv("TANDEMARM_CACHE", str(tmp_path / "jax"))
    path = trim_cache_path(params)
    assert not path.exists()
    solved = require_flyable(params)
    assert path.is_file()
    read = require_flyable(params)  # from the file now
    ref = hover_trim(params)
    for tr in (solved, read):
        np.testing.assert_array_equal(tr.x, ref.x)
        np.testing.assert_array_equal(tr.u, ref.u)
        np.testing.assert_array_equal(tr.omega, ref.omega)
        assert tr.power == ref.power and tr.limits == ref.limits == ()
    heavy = params.replace(**{"vehicle.mass": float(params.vehicle.mass) * 1.05})
    assert trim_cache_path(heavy) != path
    # a trim that exceeds a limit, stored: refused as when it is solved
    tight = params.replace(**{"mixer.omega_max": 440.0})  # rad/s, below the hover's 448.6
    with pytest.raises(TrimError, match=r"rotor .* rpm outside"):
        require_flyable(tight)
    assert trim_cache_path(tight).is_file()
    with pytest.raises(TrimError, match="exceeds the actuator limits"):
        require_flyable(tight)


def test_seed_speed_is_the_bisection_of_the_hover_thrust(params):
    """The rotor-speed seed, one compiled bisection loop, is the bracket that the same steps
    from Python give (each step's thrust a separate call of the hover thrust): to the last
    bit, for weights of 0.4–1.4 times the vehicle's (the designs start from this seed: a bit
    changed there would move the trim, the hover Jacobian and the H∞ design), and two ducts
    at it carry the weight to the bisection's resolution."""
    from tandemarm.trim import SEED_BISECTIONS, _hover_thrust, _seed_speed

    W0 = float((params.vehicle.mass + np.sum(params.arm.link_mass)) * params.env.g)
    for W in W0 * np.linspace(0.4, 1.4, 12):
        lo, hi = 1.0, 2.0 * float(params.mixer.omega_max)
        for _ in range(SEED_BISECTIONS):  # one duct's hover thrust, params traced, per step
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if 2 * float(_hover_thrust(params, mid)) < W else (lo, mid)
        w = _seed_speed(params, W)
        assert w == 0.5 * (lo + hi)
        assert 2 * float(_hover_thrust(params, w)) == pytest.approx(W, rel=1e-12)
