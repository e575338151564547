"""MuJoCo's twin of the vehicle + arm multibody (no aerodynamics), for issue 16's plant-step
comparison: the MJCF built from our parameters, a check that it is the same multibody, and
MuJoCo's RK4 step timed single and as a rollout of many trajectories.

The twin: a free body at the vehicle CG (mass m_b, inertia I_b about the CG), and the three
links as bodies chained by hinges, each body's frame the D-H joint frame Σ_{i−1} turned by
q_i about its z (standard D-H, Table 2: T_{i−1,i} = Rot_z(q_i) Trans_z(d_i) Trans_x(a_i)
Rot_x(α_i)), so link i's far frame Σ_i sits at (a_i, 0, d_i) turned by Rot_x(α_i) in it;
Σ_0 is Σ_b turned by ``base_yaw`` about z_b at ``base_offset``. No geoms (no contacts),
no joint limits, damping or armature; gravity along +z (our earth frame's z points down).

Coordinates: MuJoCo's free joint has the linear velocity of the body origin in world axes
and the angular rate in body axes; ours ν = [v_b, ω_b, q̇] in body axes. At the identity
attitude the two coincide, and the accelerations differ by the transport term:
d/dt (R v_b) = R (v̇_b + ω_b × v_b). :func:`check_twin` compares the two forward dynamics there.

Needs ``mujoco`` (the ``bench`` extras: ``pip install -e ".[bench]"``); nothing in
``tandemarm`` imports it.
"""

from __future__ import annotations

import time

import numpy as np


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _quat_z(a: float) -> str:
    return _vec([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def _quat_x(a: float) -> str:
    return _vec([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _full(I: np.ndarray) -> str:
    """MJCF ``fullinertia``: ixx iyy izz ixy ixz iyz."""
    return _vec([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def mjcf(params, timestep: float = 0.01) -> str:
    """The twin's MJCF (module docstring) for ``params`` (:class:`tandemarm.params.Params`),
    payload 0, RK4 with step ``timestep`` [s]."""
    arm, veh = params.arm, params.vehicle
    a, d, alpha = (np.asarray(arm.a, float), np.asarray(arm.d, float),
                   np.asarray(arm.alpha, float))
    com, inertia = np.asarray(arm.link_com, float), np.asarray(arm.link_inertia, float)
    mass = np.asarray(arm.link_mass, float)
    links = ""
    for i in (2, 1, 0):  # innermost first, so each body wraps the next
        Rx = _rot_x(alpha[i])
        far = np.array([a[i], 0.0, d[i]])
        pos = (f'pos="{_vec(arm.base_offset)}" quat="{_quat_z(float(arm.base_yaw))}"' if i == 0
               else f'pos="{_vec([a[i - 1], 0.0, d[i - 1]])}" quat="{_quat_x(alpha[i - 1])}"')
        links = (f'<body name="link{i + 1}" {pos}>'
                 f'<joint name="q{i + 1}" type="hinge" axis="0 0 1"/>'
                 f'<inertial pos="{_vec(far + Rx @ com[i])}" mass="{float(mass[i])!r}" '
                 f'fullinertia="{_full(Rx @ inertia[i] @ Rx.T)}"/>{links}</body>')
    g = float(params.env.g)
    return (f'<mujoco model="tandemarm-multibody">'
            f'<option timestep="{timestep!r}" integrator="RK4" gravity="0 0 {g!r}">'
            f'<flag contact="disable" constraint="disable"/></option>'
            f'<worldbody><body name="vehicle"><freejoint name="base"/>'
            f'<inertial pos="0 0 0" mass="{float(veh.mass)!r}" '
            f'fullinertia="{_full(np.asarray(veh.inertia, float))}"/>{links}</body>'
            f'</worldbody></mujoco>')


def model(params, timestep: float = 0.01):
    """The compiled twin (``mujoco.MjModel``)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf(params, timestep))


def check_twin(params, n: int = 20, seed: int = 0) -> float:
    """Largest difference of ν̇ between MuJoCo's forward dynamics and
    :func:`tandemarm.model.multibody.forward_dynamics`, over ``n`` random joint angles, rates
    and applied forces at the identity attitude (module docstring), relative to the largest
    |ν̇| entry; also the mass matrices (MuJoCo's ``mj_fullM``). Raises if either exceeds 1e-9:
    a twin that is not the same multibody is not timed."""
    import jax.numpy as jnp
    import mujoco

    from tandemarm.model.multibody import forward_dynamics, mass_matrix

    m = model(params)
    dat = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        q = rng.uniform(-1.5, 1.5, 3)
        nu = rng.normal(0.0, 1.0, 9)
        Q = rng.normal(0.0, 5.0, 9)
        dat.qpos[:] = np.concatenate([np.zeros(3), [1.0, 0.0, 0.0, 0.0], q])
        dat.qvel[:] = nu
        dat.qfrc_applied[:] = Q
        mujoco.mj_forward(m, dat)
        M_mj = np.zeros((9, 9))
        mujoco.mj_fullM(m, dat, M_mj)
        M = np.asarray(mass_matrix(params, jnp.asarray(q)))
        g_b = jnp.array([0.0, 0.0, float(params.env.g)])
        acc = np.array(forward_dynamics(params, jnp.asarray(q), jnp.asarray(nu),
                                          jnp.asarray(Q), g_b))
        acc[0:3] += np.cross(nu[3:6], nu[0:3])  # body-axis derivative → world-axis (R = I)
        worst = max(worst,
                    float(np.max(np.abs(dat.qacc - acc)) / np.max(np.abs(acc))),
                    float(np.max(np.abs(M_mj - M)) / np.max(np.abs(M))))
    if not worst < 1e-9:
        raise RuntimeError(f"the MuJoCo twin is not our multibody: relative difference {worst:.3g}"
                           " in the mass matrix or ν̇ (> 1e-9)")
    return worst


def time_rk4(params, n_single: int = 2000, batch: int = 256, n_batch: int = 200,
             threads: int = 1, repeat: int = 3) -> dict[str, float]:
    """MuJoCo's RK4 step of the twin (10 ms), µs per step: a single trajectory of ``n_single``
    steps and ``batch`` trajectories of ``n_batch`` steps, both by ``mujoco.rollout`` (its C
    loop: no Python per step) on ``threads`` threads, best of ``repeat``; and the single one
    stepped by ``mj_step`` from Python. The applied generalised force is the one that holds
    the twin in hover at the initial posture (its weight on the base, the joints' gravity
    torques), given as ``qfrc_applied`` at every step."""
    import mujoco
    from mujoco import rollout

    m = model(params)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    d0 = datas[0]
    q0 = np.asarray(params.arm.q0, float)
    d0.qpos[:] = np.concatenate([np.zeros(3), [1.0, 0.0, 0.0, 0.0], q0])
    mujoco.mj_forward(m, d0)
    hold = d0.qfrc_bias.copy()  # gravity at rest: the force that holds the posture
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    nstate = mujoco.mj_stateSize(m, spec)
    x0 = np.empty(nstate)
    mujoco.mj_getState(m, d0, x0, spec)
    qfrc = mujoco.mjtState.mjSTATE_QFRC_APPLIED.value

    def roll(nb: int, ns: int) -> float:
        init = np.tile(x0, (nb, 1))
        ctrl = np.tile(hold, (nb, ns, 1))
        best = float("inf")
        for _ in range(repeat + 1):  # the first call allocates
            t0 = time.perf_counter()
            rollout.rollout(m, datas, init, ctrl, control_spec=qfrc, nstep=ns)
            best = min(best, time.perf_counter() - t0)
        return best / (nb * ns) * 1e6

    single = roll(1, n_single)
    batched = roll(batch, n_batch)
    best = float("inf")
    for _ in range(repeat):
        mujoco.mj_setState(m, d0, x0, spec)
        d0.qfrc_applied[:] = hold
        t0 = time.perf_counter()
        for _ in range(n_single):
            mujoco.mj_step(m, d0)
        best = min(best, time.perf_counter() - t0)
    return {"mujoco_rk4_single_us": single,
            f"mujoco_rk4_batch{batch}_us_per_traj": batched,
            "mujoco_rk4_single_python_loop_us": best / n_single * 1e6,
            "mujoco_threads": threads, "mujoco_version": mujoco.__version__}
