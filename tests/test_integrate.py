"""Fixed-step RK4 and the open-loop simulator (``tandemarm.sim.integrate``).

References: the 4th-order Taylor polynomial of exp(λ dt) (one RK4 step of a linear ODE
reproduces it exactly), closed-form solutions of nonlinear ODEs (global order 4), and for
``simulate`` the step index at which a NaN is injected into the input.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm.model.plant import STATE_NAMES, Env, hover_state
from tandemarm.sim.integrate import SimulationDiverged, integrate, rk4_step, simulate

P = tandemarm.load_params()

# ----------------------------------------------------------------------------------------
# rk4_step and integrate on ODEs with known solutions


@pytest.mark.parametrize("lam", [-3.0, -0.5, 0.7, 2.0])
@pytest.mark.parametrize("dt", [0.01, 0.1, 0.5])
def test_rk4_step_linear_scalar_is_taylor_polynomial(lam, dt):
    """ẋ = λx: one step multiplies by 1 + z + z²/2 + z³/6 + z⁴/24, z = λ dt (to round-off)."""
    x0 = jnp.array([1.3])
    x1 = rk4_step(lambda x, u: lam * x, x0, jnp.zeros(()), dt)
    z = lam * dt
    ref = 1.3 * (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
    assert float(x1[0]) == pytest.approx(ref, rel=1e-14, abs=1e-15)


def test_rk4_step_linear_system_is_taylor_polynomial():
    """ẋ = A x + b u (u held): the step equals Σ_{k≤4} (A dt)^k/k! x + the matching u terms."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    x0 = rng.normal(size=4)
    u = rng.normal(size=2)
    dt = 0.3
    x1 = np.asarray(rk4_step(lambda x, uu: jnp.asarray(A) @ x + jnp.asarray(B) @ uu,
                             jnp.asarray(x0), jnp.asarray(u), dt))
    # exact: x(dt) = e^{A dt} x0 + ∫ e^{A s} ds B u; RK4 truncates both series after dt⁴
    Ad = sum(np.linalg.matrix_power(A * dt, k) / math.factorial(k) for k in range(5))
    Bd = sum(np.linalg.matrix_power(A, k) * dt ** (k + 1) / math.factorial(k + 1)
             for k in range(4)) @ B
    np.testing.assert_allclose(x1, Ad @ x0 + Bd @ u, rtol=1e-13, atol=1e-13)


def _two_odes(x, u):
    # ẋ = 1 + x², x(t) = tan(t + atan x0); logistic ẏ = y (1 − y), y(t) = 1/(1 + (1/y0 − 1) e^−t)
    return jnp.stack([1.0 + x[0] ** 2, x[1] * (1.0 - x[1])])


_integrate_jit = jax.jit(integrate, static_argnums=0)


def test_integrate_global_order_4():
    """Nonlinear ODEs with closed-form solutions: the global error at t = 1 falls as dt⁴."""
    x0 = jnp.array([0.2, 0.1])
    t_end = 1.0
    exact = np.array([math.tan(t_end + math.atan(0.2)), 1 / (1 + 9 * math.exp(-t_end))])
    errs = []
    for n in (20, 40, 80, 160):
        traj, ok = _integrate_jit(_two_odes, x0, jnp.zeros((n, 1)), t_end / n)
        assert traj.shape == (n + 1, 2) and ok.shape == (n,) and bool(np.all(ok))
        assert np.array_equal(np.asarray(traj[0]), np.asarray(x0))
        errs.append(np.abs(np.asarray(traj[-1]) - exact))
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    # measured: 4.14, 4.10, 4.06 (Riccati) and 3.98, 3.99, 3.99 (logistic)
    assert np.all((orders > 3.8) & (orders < 4.3)), f"observed orders {orders}"
    assert np.all(errs[-1] < 1e-9), errs[-1]


def test_integrate_holds_input_over_each_step():
    """ẋ = u with a different u per step: x_n = x0 + dt Σ u_k exactly (zero-order hold)."""
    us = jnp.asarray(np.random.default_rng(2).normal(size=(25, 3)))
    traj, _ = _integrate_jit(lambda x, u: u, jnp.zeros(3), us, 0.1)
    np.testing.assert_allclose(np.asarray(traj[1:]), 0.1 * np.cumsum(np.asarray(us), axis=0),
                               rtol=1e-13, atol=1e-14)


def test_integrate_freezes_at_last_finite_state():
    """A step that turns non-finite is flagged and the scan keeps the last finite state."""
    us = jnp.zeros((10, 1)).at[4, 0].set(jnp.nan)
    traj, ok = _integrate_jit(lambda x, u: -x + u, jnp.array([1.0]), us, 0.1)
    ok = np.asarray(ok)
    assert ok.tolist() == [True] * 4 + [False] * 6
    traj = np.asarray(traj)
    assert np.all(np.isfinite(traj))
    assert np.all(traj[5:] == traj[4])


# ----------------------------------------------------------------------------------------
# simulate: divergence and determinism (one compile: same shape and dt everywhere)

N_STEPS = 40
DT = 0.01
U_HOVER = np.array([0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # near the hover trim (u_alt 0.897)


def _inputs() -> np.ndarray:
    us = np.tile(U_HOVER, (N_STEPS, 1))
    us[:, 1] = 0.05 * np.sin(np.arange(N_STEPS) * 0.3)  # some roll input, so states move
    us[:, 4:7] = 0.01
    return us


def _x0() -> np.ndarray:
    return np.asarray(hover_state(P)).copy()


@pytest.mark.parametrize("k", [0, 7, 23])
def test_simulate_nan_input_reports_time_and_state(k):
    """A NaN in input row k: SimulationDiverged at t = k·dt with the state at that time."""
    us = _inputs()
    us[k, 3] = np.nan
    env = Env.calm(0.1)
    with pytest.raises(SimulationDiverged) as info:
        simulate(P, _x0(), us, env, DT)
    err = info.value
    assert err.time == pytest.approx(k * DT, abs=1e-15)
    clean = simulate(P, _x0(), _inputs(), env, DT)  # same inputs up to step k
    assert err.state.shape == (18,)
    np.testing.assert_array_equal(err.state, np.asarray(clean[k]))
    msg = str(err)
    assert f"t = {k * DT:.6g} s" in msg, msg
    for name in STATE_NAMES:
        assert f"{name}=" in msg, f"state {name} missing from: {msg}"
    # without the check the trajectory is returned, frozen at the last finite state
    traj = np.asarray(simulate(P, _x0(), us, env, DT, check=False))
    assert np.all(np.isfinite(traj)) and np.all(traj[k:] == traj[k])


def test_simulate_absurd_input_diverges():
    """u_alt = 1e6 (Ω ≈ 5e8 rad/s): the state overflows; the error carries a finite state."""
    us = _inputs()
    us[:, 0] = 1e6
    with pytest.raises(SimulationDiverged) as info:
        simulate(P, _x0(), us, Env.calm(0.0), DT)
    err = info.value
    assert 0.0 <= err.time < N_STEPS * DT
    k = round(err.time / DT)
    assert err.time == pytest.approx(k * DT, abs=1e-15)
    assert np.all(np.isfinite(err.state))
    assert "diverged" in str(err) and "w=" in str(err)


def test_simulate_is_deterministic():
    """Same inputs, same parameters: bit-identical trajectories."""
    env = Env.calm(0.3)
    a = np.asarray(simulate(P, _x0(), _inputs(), env, DT))
    b = np.asarray(simulate(P, _x0(), _inputs(), env, DT))
    assert a.shape == (N_STEPS + 1, 18)
    assert np.all(np.isfinite(a))
    assert np.array_equal(a, b)
    assert np.ptp(a[:, 3]) > 0 and np.ptp(a[:, 8]) > 0  # the run is not trivial


@pytest.mark.parametrize("dt", [0.0, -0.005, float("nan"), 2.0, "fast"])
def test_simulate_refuses_a_step_outside_its_range(dt):
    with pytest.raises(ValueError, match=r"dt = .*\(0, 1\]"):
        simulate(P, _x0(), _inputs(), Env.calm(0.1), dt)


def test_simulate_words_a_bad_start_as_such():
    x0 = _x0()
    x0[7] = np.nan
    with pytest.raises(ValueError, match=r"initial state is not finite in v"):
        simulate(P, x0, _inputs(), Env.calm(0.1), DT)
    x0 = _x0()
    x0[0] = 1e81
    with pytest.raises(ValueError, match=r"initial state is beyond ±1e\+06 in x"):
        simulate(P, x0, _inputs(), Env.calm(0.1), DT)
    with pytest.raises(ValueError, match="18 components"):
        simulate(P, x0[:12], _inputs(), Env.calm(0.1), DT)


def test_rk4_step_is_the_classical_tableau_with_one_traced_evaluation():
    """The looped stages give the inlined classical formula (written out here) on a
    nonlinear ODE, and ``f`` is traced once per step, not four times (issue 16)."""
    traces = []

    def f(x, u):
        traces.append(1)
        return jnp.stack([x[1], -jnp.sin(x[0]) - 0.3 * x[1] + u])

    x, u, h = jnp.array([1.2, -0.4]), jnp.asarray(0.7), 0.05
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    ref = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    traces.clear()
    got = jax.jit(lambda z: rk4_step(f, z, u, h))(x)
    assert len(traces) == 1
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=0, atol=1e-15)


def test_simulate_batch_is_simulate_run_by_run():
    """Each run of a batch is simulate's, bit for bit, on one thread or two; a diverging run
    raises with its index; shapes that do not match are refused."""
    from tandemarm.sim import integrate as integ
    from tandemarm.sim.integrate import simulate_batch

    env = Env.calm(0.1)
    rng = np.random.default_rng(5)
    # two calls of LANE_RUNS runs and three single ones (on one thread and on two); on three
    # threads, two groups are fewer than the lanes: every run a call of its own
    b = 2 * integ.LANE_RUNS + 3
    us = np.stack([_inputs() + 0.01 * rng.standard_normal((N_STEPS, 7)) for _ in range(b)])
    x0 = np.stack([_x0()] * b)
    x0[1, 6] = 0.2  # the second run starts moving forward
    ref = [np.asarray(simulate(P, x0[i], us[i], env, DT)) for i in range(b)]
    for threads in (1, 2, 3):
        got = simulate_batch(P, x0, us, env, DT, threads=threads)
        assert got.shape == (b, N_STEPS + 1, 18)
        for i in range(b):
            np.testing.assert_array_equal(got[i], ref[i])
    x0, us = x0[:3], us[:3]
    bad = us.copy()
    bad[2, 11, 3] = np.nan
    with pytest.raises(SimulationDiverged, match="run 2") as info:
        simulate_batch(P, x0, bad, env, DT)
    assert info.value.run == 2 and info.value.time == pytest.approx(11 * DT, abs=1e-15)
    with pytest.raises(ValueError, match="same B"):
        simulate_batch(P, x0[:2], us, env, DT)
    x0[0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        simulate_batch(P, x0, us, env, DT)
