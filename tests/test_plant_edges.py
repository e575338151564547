"""The plant at the edges of its envelope (issue 14): ẋ and its Jacobians finite over
≥ 10,000 fuzzed states and inputs (hypothesis, batched), stopped rotors in still air and
the exact hover included; negative rotor speeds stop the rotor instead of giving thrust; the
vortex-ring state is flagged.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import tandemarm
from tandemarm.model.plant import Env, aero_wrench, plant_actuated
from tandemarm.trim import hover_trim

P = tandemarm.load_params()
TR = hover_trim(P)
BATCH = 512
EXAMPLES = 24  # 24 × 512 = 12,288 states

# the envelope: (low, high) per state component, then rotor speeds, vanes, joint torques
_mx = P.mixer
_LO = np.concatenate([[-100, -100, -100, -math.pi / 2, -math.pi / 2, -math.pi],
                      [-30, -30, -30, -10, -10, -10], np.asarray(P.arm.q_min, float),
                      [-5, -5, -5], np.zeros(4), [-_mx.delta_max] * 2,
                      [-float(P.joint.torque_max)] * 3, [-15, -15, -15]])
_HI = np.concatenate([[100, 100, 100, math.pi / 2, math.pi / 2, math.pi],
                      [30, 30, 30, 10, 10, 10], np.asarray(P.arm.q_max, float),
                      [5, 5, 5], [float(_mx.omega_max)] * 4, [_mx.delta_max] * 2,
                      [float(P.joint.torque_max)] * 3, [15, 15, 15]])


def _f(z):
    x, om, de, uj, wind = z[0:18], z[18:22], z[22:24], z[24:27], z[27:30]
    return plant_actuated(P, x, om, de, uj, Env(wind, jnp.asarray(0.0)))[0]


_jac = jax.jit(jax.vmap(lambda z: (_f(z), jax.jacfwd(_f)(z))))


def _special_rows() -> np.ndarray:
    """The exact hover, the rotors stopped in still air (at rest and with the arm moving),
    and rotor speeds and airspeeds of 1e-300 and 1e-160."""
    om, de = np.asarray(TR.omega, float), np.asarray(TR.delta, float)
    hover = np.concatenate([TR.x, om, de, TR.joint_torque, np.zeros(3)])
    rows = [hover]
    stopped = hover.copy()
    stopped[18:22] = 0.0
    rows.append(stopped)
    moving = stopped.copy()
    moving[15:18] = [1.0, -2.0, 0.5]
    rows.append(moving)
    for tiny in (1e-300, 1e-160):
        r = hover.copy()
        r[18:22] = tiny
        rows.append(r)
        r = stopped.copy()
        r[8] = tiny  # axial airspeed
        rows.append(r)
        r = stopped.copy()
        r[6] = -tiny  # edgewise
        rows.append(r)
    return np.stack(rows)


@pytest.mark.slow
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(u=hnp.arrays(np.float64, (BATCH, _LO.size),
                    elements=st.floats(0.0, 1.0, allow_nan=False)))
def test_xdot_and_jacobians_finite_over_the_envelope(u):
    z = _LO + u * (_HI - _LO)
    z[: len(_special_rows())] = _special_rows()
    xdot, jac = _jac(jnp.asarray(z))
    bad = ~np.all(np.isfinite(np.asarray(xdot)), axis=1)
    assert not bad.any(), z[np.argmax(bad)]
    badj = ~np.all(np.isfinite(np.asarray(jac)).reshape(BATCH, -1), axis=1)
    assert not badj.any(), z[np.argmax(badj)]


def test_negative_rotor_speed_stops_the_rotor():
    """A negative rotor speed gives the thrust and torque of a stopped rotor, not the
    thrust of a positive one."""
    x = jnp.asarray(TR.x)
    om = jnp.asarray(TR.omega)
    de = jnp.asarray(TR.delta)
    env = Env.calm()
    neg = aero_wrench(P, x, om.at[0].set(-float(om[0])), de, env)
    stop = aero_wrench(P, x, om.at[0].set(0.0), de, env)
    np.testing.assert_array_equal(np.asarray(neg.wrench), np.asarray(stop.wrench))
    assert float(neg.omega[0]) == 0.0
    full = aero_wrench(P, x, om, de, env)
    assert float(-neg.wrench[2]) < float(-full.wrench[2])  # less lift, not the same


def test_vortex_ring_state_is_flagged_in_axial_descent():
    """Hover and climb: no flag; axial descent at 0.5 and 1.2 × the hover induced velocity
    (momentum theory: v_h = √(T / 2ρS) with T the trim's thrust of one duct): both ducts
    flagged; beyond 2 ×, the windmill state: not flagged."""
    om, de = jnp.asarray(TR.omega), jnp.asarray(TR.delta)
    T = float(np.mean(TR.thrust))
    v_i = math.sqrt(abs(T) / (2 * float(P.env.rho) * float(P.duct.disc_area)))

    def flag(w_down):
        x = jnp.asarray(TR.x).at[8].set(w_down)
        return np.asarray(aero_wrench(P, x, om, de, Env.calm()).vortex_ring)

    assert not flag(0.0).any() and not flag(-5.0).any()
    assert flag(0.5 * v_i).all() and flag(1.2 * v_i).all()
    assert not flag(0.2 * v_i).any() and not flag(2.1 * v_i).any()
