"""Closed-loop simulation: blocks wired by named signals, stepped in one ``lax.scan``.

Structure (paper Figs 11, 12, 15)
---------------------------------
A closed loop is a list of :class:`Block` s, each a pair of pure functions
``init(params, bp) -> state`` and ``step(params, bp, state, signals) -> (state, outputs)``
(``params`` the physical :class:`tandemarm.Params`, ``bp`` the block's own traced parameters),
with named input and output signals, like python-control's ``interconnect``. :class:`Loop`
checks the wiring once (every input produced by an earlier block, an exogenous signal or the
plant state ``"x"``; every name produced once) and then, per controller sample ``k``:

1. evaluates the blocks in order on the signals of sample k (the controllers see the
   measurement of the state at t_k and their commands are held for one sample, zero-order
   hold);
2. integrates the plant over the sample with ``n_sub`` RK4 steps of ``ts / n_sub`` with the
   held actuator signals ``omega`` (4, rad/s), ``delta`` (2, rad), ``tau`` (3, N m) and the
   exogenous ``wind`` (3, m/s, earth frame) and ``payload`` (kg).

The plant is the vehicle + arm by default; a loop may fly another (:class:`Plant`: its own
input signals and right-hand side, e.g. the known linear model of the identification flight
tests, :mod:`tandemarm.ident.flight`, which fly through this engine with their own PID block).

Exogenous signals are arrays with one row per sample (references, wind, payload, the
pre-drawn sensor noise), so a scenario is data: one compilation serves every scenario of the
same length and loop structure. :meth:`Loop.run` flies a batch of runs in lanes where XLA:CPU
runs one trajectory as one function (tandemarm's default, :mod:`tandemarm.xla`): each run by
the single run's program, one per core at once; else it ``vmap`` s the batch into one
program.

Blocks shared by every loop live here: ``sensor`` (x, noise → y: measurement = state +
noise, seeded and pre-drawn, :func:`sensor_noise`, delayed by ``delay`` whole samples, a
FIFO), ``imu`` (the accelerometer) and ``actuators`` (u_b, tau_cmd → omega, delta, tau,
saturation flags: the mixer, then the rotor speeds clipped to ``[mixer.omega_min,
mixer.omega_max]``, the vanes to ``±mixer.delta_max`` and the joint torques to
``±joint.torque_max``). The controllers' own blocks live with their loops: the paper's
composite controller in :mod:`tandemarm.sim.composite_loop`, tandemarm's whole-body
controller in :mod:`tandemarm.sim.wbc_loop`.

Inside the plant derivative the joint torque is further limited by the servo's torque–speed
line (a DC motor at its supply voltage, Dynamixel XH430: stall torque τ_s = ``torque_max`` at
rest, zero torque at the no-load speed ω_0 = ``speed_max``): τ ∈ [−τ_s min(1, 1 + q̇/ω_0),
τ_s min(1, 1 − q̇/ω_0)] (the current limit caps braking at τ_s). So no joint can be driven
faster than ω_0. On the line the servo is a damper b = τ_s/ω_0 = 0.85 N m s/rad acting on
the light distal links: the joint eigenvalue −b (M⁻¹)_qq reaches −3000 1/s, far outside
explicit RK4's stability interval at any practical step (h λ = −15 at 5 ms: a joint held at
stall torque reached −119 rad/s at a 10 ms step, and settled at 1.3 instead of 4.7 rad/s at
5 ms). :func:`servo_torque` treats
that damping implicitly (backward Euler, h b added to the joint's inertia while on the line),
which is stable at any step and exact in the steady state (the no-load speed), at the price
of a first-order transient of ≈ h instead of the true ≈ 0.3 ms. Every limit hit is recorded
per sample (``sat_*`` signals, ``sat_speed`` for the line at the sample's start) and
reported.

A non-finite state stops nothing inside the scan (the last finite state is held and the
sample flagged); :func:`Loop.run` then raises :class:`~tandemarm.sim.integrate.
SimulationDiverged` with the time, the run and the last finite state, unless
``check=False``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm import xla
from tandemarm.control.estimator import imu_sigma
from tandemarm.model.actuators import joint_torque_limits
from tandemarm.model.multibody import ONE_FUNCTION_SOLVER, link_inertias
from tandemarm.model.plant import STATE_NAMES, Env, mixer, plant_actuated
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.params import Params
from tandemarm.sim.envelope import first_nonfinite
from tandemarm.sim.integrate import SimulationDiverged, rk4_step

__all__ = [
    "N_SUB",
    "OPTIONAL_PLANT_INPUTS",
    "PLANT_INPUTS",
    "SCENARIO_EXOGENOUS",
    "SCENARIO_OPTIONAL",
    "Block",
    "Loop",
    "LoopResult",
    "Plant",
    "WiringError",
    "actuator_block",
    "imu_block",
    "imu_noise",
    "joint_torque_limits",
    "mix_and_clip",
    "sensor_block",
    "sensor_noise",
    "sensor_sigma",
    "servo_torque",
    "stack_params",
]

#: Default plant RK4 steps per controller sample: one (a 10 ms step at ts = 10 ms). Over the
#: 60 s scenarios 2, 3.2 and 3.3 in closed loop (BC and AC) it stays within 3.3e-6 m of
#: position, 6.5e-5° of attitude and 1e-6 rad of joint angle of a 2.5 ms reference (2 steps:
#: 2.3e-7 m) -- four orders below the sensor noise -- and costs half of two steps
#: (benchmarks/loop_step_convergence.py, docs/simulation.md). The stiff torque–speed line of
#: the servos is integrated implicitly (:func:`servo_torque`), so the step is free of it.
N_SUB = 1
#: Signals the plant stage takes from the blocks / exogenous inputs.
PLANT_INPUTS = ("omega", "delta", "tau", "wind", "payload")
#: Plant inputs a loop may have: ``f_ee`` (3,) [N], an external force on the gripper in the
#: earth frame (a contact; scenario 4). Absent, the plant has none.
OPTIONAL_PLANT_INPUTS = ("f_ee",)
#: Order of the hover model's states x_b in the 18-state plant vector.
XB_INDEX = (6, 7, 8, 9, 10, 11, 3, 4, 5)


class WiringError(ValueError):
    """A closed loop whose blocks are not connected consistently."""


@dataclass(frozen=True)
class Block:
    """One block of a closed loop (module docstring). ``init``/``step`` must be pure JAX.

    ``reads`` names other blocks whose parameters this block also needs (a coupling that is
    not a signal: the ``l1`` block predicts what the ``inner`` block will command). The
    loop checks that they exist and hands them to ``step`` inside ``bp``, under each
    block's name, so both blocks read one copy.
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    init: Callable[[Params, Any], Any]
    step: Callable[[Params, Any, Any, Mapping[str, Array]], tuple[Any, dict[str, Array]]]
    reads: tuple[str, ...] = ()


@dataclass(frozen=True)
class Plant:
    """A plant other than the vehicle, for :class:`Loop` (e.g. the known linear model the
    identification flight tests fly in, :mod:`tandemarm.ident.flight`).

    ``rhs(params, pp, x, held) -> ẋ`` (18,) is pure JAX: ``x`` the 18-state vector, ``held``
    the tuple of the signals named in ``inputs`` (held over the sample), ``pp`` the plant's
    own parameters, ``bparams["plant"]`` of :meth:`Loop.run` (``None`` if absent).
    """

    inputs: tuple[str, ...]
    rhs: Callable[[Params, Any, Array, tuple], Array]


@dataclass(frozen=True)
class LoopResult:
    """Per-sample records of a run (leading batch axis when the run was batched).

    ``t`` (N,) [s] sample times; ``x`` (…, N + 1, 18) the plant state at t_0 … t_N;
    ``signals[name]`` (…, N, …) every block output and exogenous signal at t_0 … t_{N−1};
    ``ok`` (…, N) the state after sample k is finite.
    """

    t: np.ndarray
    x: np.ndarray
    signals: dict[str, np.ndarray]
    ok: np.ndarray

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the 18 plant states."""
        return STATE_NAMES


def servo_torque(params: Params, tau_cmd: Array, qdot: Array, h: float
                 ) -> tuple[Array, Array, Array]:
    """Joint torque after the servo's torque–speed line, for an integrator step ``h`` [s].

    Returns ``(tau, inertia_add, on_line)``: ``tau`` (3,) [N m] the command clipped to
    :func:`joint_torque_limits`; ``inertia_add`` (3,) [kg m²] = h b on the joints whose
    command is cut by the back-EMF part of the line (not the current cap τ_s), b = τ_s/ω_0
    the line's slope [N m s/rad], to be added to the mass matrix's joint diagonal
    (:func:`~tandemarm.model.plant.plant_actuated`): with τ = c − b q̇ there, that is
    backward Euler on the stiff damping (module docstring); ``on_line`` (3,) bool.
    """
    tau_s, w0 = params.joint.torque_max, params.joint.speed_max
    lo, hi = joint_torque_limits(params, qdot)
    on_line = ((tau_cmd > hi) & (qdot > 0.0)) | ((tau_cmd < lo) & (qdot < 0.0))
    return jnp.clip(tau_cmd, lo, hi), jnp.where(on_line, h * tau_s / w0, 0.0), on_line


class Loop:
    """A checked list of blocks plus the plant (module docstring).

    Parameters
    ----------
    blocks : sequence of Block
        Evaluated in this order each sample.
    exogenous : sequence of str
        Names of the exogenous signals (one row per sample in :meth:`run`); must include the
        plant's ``wind`` and ``payload`` unless a block produces them.
    ts : float
        Controller sample time [s].
    n_sub : int
        Plant RK4 steps per sample (plant step ``ts / n_sub``), default :data:`N_SUB`.
    joint_mode : {"torque", "prescribed"}
        How the plant takes ``tau`` (torques [N m] or joint accelerations [rad/s²]).
    optional : mapping name → per-sample shape, optional
        Exogenous signals that :meth:`run` fills with zeros of that shape where the caller
        gives none (e.g. the gripper target for a loop whose controller ignores it).
    plant : Plant, optional
        Another plant than the vehicle (default: the vehicle + arm of
        :func:`~tandemarm.model.plant.plant_actuated`, inputs :data:`PLANT_INPUTS`); its
        parameters are ``bparams["plant"]``, so no block may be named ``"plant"``.
    """

    def __init__(self, blocks: Sequence[Block], exogenous: Sequence[str], *, ts: float,
                 n_sub: int | None = None, joint_mode: str = "torque",
                 optional: Mapping[str, tuple[int, ...]] | None = None,
                 plant: Plant | None = None):
        if not (isinstance(ts, int | float) and 0 < ts <= 0.1):
            raise WiringError(f"ts = {ts!r} s: allowed (0, 0.1]")
        if n_sub is None:
            n_sub = N_SUB
        if not (isinstance(n_sub, int) and 1 <= n_sub <= 100):
            raise WiringError(f"n_sub = {n_sub!r}: allowed integers 1..100")
        self.blocks = tuple(blocks)
        self.exogenous = tuple(exogenous)
        self.optional = dict(optional or {})
        if set(self.optional) - set(self.exogenous):
            raise WiringError(f"optional signals {sorted(set(self.optional) - set(exogenous))} "
                              "are not exogenous")
        self.ts = float(ts)
        self.n_sub = n_sub
        self.joint_mode = joint_mode
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise WiringError(f"block names must be unique, got {names}")
        for b in self.blocks:
            bad = [r for r in b.reads if r not in names or r == b.name]
            if bad:
                raise WiringError(f"block {b.name!r} reads the parameters of {bad}: no such "
                                  f"other block; blocks: {names}")
        have = {"x": "plant"} | {s: "exogenous" for s in self.exogenous}
        if len(set(self.exogenous)) != len(self.exogenous) or "x" in self.exogenous:
            raise WiringError(f"exogenous names must be unique and not 'x': {self.exogenous}")
        for b in self.blocks:
            missing = [s for s in b.inputs if s not in have]
            if missing:
                raise WiringError(
                    f"block {b.name!r}: input(s) {missing} are produced by no earlier block "
                    f"nor exogenous; available: {sorted(have)}")
            for s in b.outputs:
                if s in have:
                    raise WiringError(f"block {b.name!r}: signal {s!r} is already produced by "
                                      f"{have[s]!r}")
                have[s] = b.name
        self.plant = plant
        if plant is not None and "plant" in names:
            raise WiringError("a loop with its own plant has parameters bparams['plant']: no "
                              "block may be named 'plant'")
        needed = PLANT_INPUTS if plant is None else tuple(plant.inputs)
        missing = [s for s in needed if s not in have]
        if missing:
            raise WiringError(f"the plant needs signal(s) {missing}; available: {sorted(have)}")
        self.signals = tuple(have)
        self.plant_inputs = (needed if plant is not None else
                             PLANT_INPUTS + tuple(s for s in OPTIONAL_PLANT_INPUTS if s in have))
        self._run = jax.jit(self._run_batch, static_argnames=("batched", "batch_params"))

    # ------------------------------------------------------------------ the scan
    def _plant_rhs(self, params: Params, bparams: Mapping[str, Any], solver: str):
        if self.plant is not None:
            rhs, pp = self.plant.rhs, bparams.get("plant")
            return lambda x, held: rhs(params, pp, x, held)
        joint_mode = self.joint_mode
        h = self.ts / self.n_sub

        def f(x, held):
            omega, delta, tau, wind, links, *f_ee = held
            add = None
            if joint_mode == "torque":
                tau, add, _ = servo_torque(params, tau, x[15:18], h)
            env = Env(wind, links, f_ee[0] if f_ee else None)
            return plant_actuated(params, x, omega, delta, tau, env, joint_mode, add,
                                  solver)[0]
        return f

    @staticmethod
    def _block_params(b: Block, bparams: Mapping[str, Any]) -> Any:
        """Block ``b``'s parameters, with those of the blocks it :attr:`~Block.reads`."""
        bp = bparams.get(b.name)
        if not b.reads:
            return bp
        return {**(bp or {}), **{r: bparams.get(r) for r in b.reads}}

    def _run_one(self, params: Params, bparams: Mapping[str, Any], x0: Array,
                 exo: Mapping[str, Array], solver: str):
        f = self._plant_rhs(params, bparams, solver)
        h = self.ts / self.n_sub
        bps = {b.name: self._block_params(b, bparams) for b in self.blocks}
        states0 = {b.name: b.init(params, bps[b.name]) for b in self.blocks}
        layout: list[tuple[str, tuple[int, ...]]] = []  # recorded while tracing the body

        def body(carry, ex):
            x, states, ok = carry
            sig = dict(ex)
            sig["x"] = x
            new_states = {}
            for b in self.blocks:
                st, out = b.step(params, bps[b.name], states[b.name],
                                 {k: sig[k] for k in b.inputs})
                new_states[b.name] = st
                sig.update(out)
            held = [jnp.asarray(sig[k], dtype=float) for k in self.plant_inputs]
            if self.plant is None and self.joint_mode == "torque":
                sig["sat_speed"] = servo_torque(params, held[2], x[15:18], h)[2].astype(float)
            if self.plant is None:
                # the payload is held over the sample: merge it into the link inertias once
                held[4] = link_inertias(params.arm, held[4])
            xn = x
            for _ in range(self.n_sub):
                xn = rk4_step(f, xn, tuple(held), h)
            fin = jnp.all(jnp.isfinite(xn)) & ok
            xn = jnp.where(fin, xn, x)
            # every block output in one row per sample (one buffer update instead of one per
            # signal); the exogenous signals are inputs and are not recorded again
            outs = {k: v for k, v in sig.items() if k not in ex and k != "x"}
            layout[:] = [(k, tuple(jnp.shape(v))) for k, v in outs.items()]
            row = jnp.concatenate([xn, fin[None].astype(float)]
                                  + [jnp.ravel(jnp.asarray(v, dtype=float)) for v in outs.values()])
            return (xn, new_states, fin), row

        (_, _, _), rows = jax.lax.scan(body, (x0, states0, jnp.array(True)), exo)
        sigs, off = {}, 19
        for k, shape in layout:
            size = math.prod(shape)
            sigs[k] = rows[:, off:off + size].reshape(rows.shape[0], *shape)
            off += size
        return jnp.concatenate([x0[None], rows[:, :18]]), sigs, rows[:, 18] > 0.5

    def one_function(self) -> bool:
        """Whether XLA:CPU runs one trajectory of this loop as one function (one plant step
        per sample and tandemarm's small-loop option in effect, :mod:`tandemarm.xla`). Then
        a batch is flown in lanes (:meth:`run`)."""
        return self.n_sub == 1 and xla.in_effect()

    def _run_batch(self, params, bparams, x0, exo, batched: bool, batch_params: bool = False):
        # the plant's linear solver by how XLA:CPU runs the loop (multibody.forward_dynamics):
        # a single run with one plant step per sample is one function (tandemarm.xla), a
        # vmapped batch (or a longer body) runs kernel by kernel
        if batched:
            return jax.vmap(functools.partial(self._run_one, solver="gauss-jordan"),
                            in_axes=(0 if batch_params else None, 0, 0, 0))(
                params, bparams, x0, exo)
        return self._run_one(params, bparams, x0, exo, solver=ONE_FUNCTION_SOLVER
                             if self.one_function() else "gauss-jordan")

    # ------------------------------------------------- a batch in lanes
    @staticmethod
    def _lane(args: tuple, i: int, batch_params: bool) -> tuple:
        """Run ``i``'s arguments of a batch's ``(params, bparams, x0, exo)`` (NumPy)."""
        params, bparams, x0, exo = args

        def take(a):
            return a[i]
        return (jax.tree.map(take, params) if batch_params else params,
                jax.tree.map(take, bparams), x0[i], {k: v[i] for k, v in exo.items()})

    def _lane_call(self, args: tuple, batch_params: bool) -> tuple[Callable, Callable]:
        """``(lane, call)``: ``lane(i)`` the arguments of run ``i`` of the batch ``args``,
        ``call(lane_args)`` the single run's program (the exported-program cache's, else
        the jitted loop)."""
        params, bparams, x0, exo = args
        host = (jax.tree.map(np.asarray, params) if batch_params else params,
                jax.tree.map(np.asarray, bparams), np.asarray(x0),
                {k: np.asarray(v) for k, v in exo.items()})

        def lane(i: int) -> tuple:
            return self._lane(host, i, batch_params)

        prog = self._program(lane(0), False, False)
        if prog is None:
            def call(a):
                return self._run(*a, batched=False)
        else:
            def call(a, c=prog[0]):
                return c(*jax.tree.leaves(a))
        return lane, call

    def _run_lanes(self, args: tuple, batch_params: bool, threads: int | None):
        """The batch ``args`` flown run by run with the single run's program, ``threads``
        runs at once (default :func:`tandemarm.xla.threads`): as one function a run uses one
        core, so runs on as many threads as cores share the machine (docs/simulation.md,
        "Speed"). Each run's result is the single run's, bit for bit, whatever the batch,
        its order or the threads. Returns ``(x, signals, ok)`` stacked along the batch."""
        lane, call = self._lane_call(args, batch_params)
        outs = xla.map_lanes(lambda i: jax.device_get(call(lane(i))),
                             range(int(np.shape(args[2])[0])), threads)
        return jax.tree.map(lambda *a: np.stack(a), *outs)

    def _inputs(self, x0, exo: Mapping[str, Any], batched: bool):
        absent = [k for k in self.optional if k not in exo]
        if absent and exo:
            lead = np.shape(next(iter(exo.values())))[:2 if batched else 1]
            exo = {**exo, **{k: np.zeros((*lead, *self.optional[k])) for k in absent}}
        missing = sorted(set(self.exogenous) - set(exo))
        extra = sorted(set(exo) - set(self.exogenous))
        if missing or extra:
            raise WiringError(f"exogenous signals: missing {missing}, unexpected {extra}; "
                              f"expected {sorted(self.exogenous)}")
        lead = 1 if batched else 0
        lengths = {k: np.shape(v)[lead] for k, v in exo.items()}
        if len(set(lengths.values())) != 1:
            raise WiringError(f"exogenous signals differ in length (samples): {lengths}")
        n = next(iter(lengths.values()))
        exo_j = {k: jnp.asarray(v, dtype=float) for k, v in exo.items()}
        return exo_j, jnp.asarray(x0, dtype=float), n

    def compile(self, params: Params, bparams: Mapping[str, Any], x0, exo: Mapping[str, Any],
                *, batched: bool = False, batch_params: bool = False):
        """Compile :meth:`run` for inputs shaped like these (their values are not used) and
        keep the program: a later :meth:`run` on inputs of the same shapes and structure
        starts at once. Returns the shapes of the outputs ``(x, signals, ok)``
        (``jax.ShapeDtypeStruct``)."""
        exo_j, x0, _ = self._inputs(x0, exo, batched)
        self._check_batch_params(batched, batch_params)
        if batched and self.one_function():  # a batch in lanes: the single run's program
            lane, _ = self._lane_call((params, bparams, x0, exo_j), batch_params)
            info = self.compile(*lane(0))
            return _with_batch(info, int(x0.shape[0]))
        prog = self._program((params, bparams, x0, exo_j), batched, batch_params)
        if prog is None:
            lowered = self._run.lower(params, bparams, x0, exo_j, batched=batched,
                                      batch_params=batch_params)
            lowered.compile()
            return lowered.out_info
        call, leaves = prog
        lowered = call.lower(*leaves)
        lowered.compile()
        return lowered.out_info

    def output_shapes(self, params: Params, bparams: Mapping[str, Any], x0,
                      exo: Mapping[str, Any], *, batched: bool = False,
                      batch_params: bool = False):
        """The shapes of :meth:`run`'s outputs ``(x, signals, ok)``
        (``jax.ShapeDtypeStruct``) for these inputs, without compiling: from the exported
        program (its traced form, from the cache or traced now, as :meth:`run` would), else
        by tracing the loop."""
        exo_j, x0, _ = self._inputs(x0, exo, batched)
        self._check_batch_params(batched, batch_params)
        if batched and self.one_function():
            lane, _ = self._lane_call((params, bparams, x0, exo_j), batch_params)
            return _with_batch(self.output_shapes(*lane(0)), int(x0.shape[0]))
        prog = self._program((params, bparams, x0, exo_j), batched, batch_params)
        if prog is None:
            return jax.eval_shape(functools.partial(self._run, batched=batched,
                                                    batch_params=batch_params),
                                  params, bparams, x0, exo_j)
        call, leaves = prog
        return jax.eval_shape(call, *leaves)

    def run(self, params: Params, bparams: Mapping[str, Any], x0, exo: Mapping[str, Any], *,
            batched: bool = False, batch_params: bool = False, check: bool = True,
            threads: int | None = None) -> LoopResult:
        """Simulate; ``exo[name]`` has one row per sample (a leading batch axis if batched).

        Parameters
        ----------
        params : Params
            Physical parameters: shared by the batch, or one per run (``batch_params``).
        bparams : mapping block name → pytree
            Each block's parameters (stacked along a leading axis if ``batched``).
        x0 : array_like, (18,) or (batch, 18)
            Initial plant state.
        exo : mapping name → array, (N, …) or (batch, N, …)
            The exogenous signals named at construction.
        batched : bool
            A batch of runs along the leading axis of ``bparams``, ``x0`` and ``exo``: where
            a single run is one function (:meth:`one_function`), flown in lanes, each run by
            the single run's program, ``threads`` at once (its result is the single run's,
            bit for bit); else ``vmap`` ped into one program (XLA's kernels, on every core).
        batch_params : bool
            With ``batched``: ``params`` is one vehicle per run, its leaves stacked along a
            leading axis (``jax.tree.map(jnp.stack, ...)`` of parameter sets with the same
            static fields, :func:`stack_params`); the parameters are traced, so one
            compilation serves every vehicle of the batch shape (a Monte Carlo campaign,
            :mod:`tandemarm.campaign`).
        check : bool
            Raise :class:`SimulationDiverged` if a state became non-finite.
        threads : int, optional
            Runs of a batch in lanes flown at once (default :func:`tandemarm.xla.threads`).

        Returns
        -------
        LoopResult
        """
        exo_j, x0, n = self._inputs(x0, exo, batched)
        self._check_batch_params(batched, batch_params)
        if batched and self.one_function():
            xs, sigs, oks = self._run_lanes((params, bparams, x0, exo_j), batch_params, threads)
        else:
            prog = self._program((params, bparams, x0, exo_j), batched, batch_params)
            if prog is None:
                xs, sigs, oks = self._run(params, bparams, x0, exo_j, batched=batched,
                                          batch_params=batch_params)
            else:
                call, leaves = prog
                xs, sigs, oks = call(*leaves)
        signals = {k: np.asarray(v, dtype=float) for k, v in exo_j.items()}
        signals.update({k: np.asarray(v) for k, v in sigs.items()})
        res = LoopResult(t=np.arange(n) * self.ts, x=np.asarray(xs), signals=signals,
                         ok=np.asarray(oks))
        if check:
            check_result(res, self.ts)
        return res

    # ------------------------------------------------- the exported-program cache
    def _fingerprint(self) -> str | None:
        """This loop's structure by value (:func:`tandemarm.xla.fingerprint`), or None if a
        block holds something that cannot be fingerprinted (then it is traced as usual)."""
        if not hasattr(self, "_fp"):
            try:
                self._fp = xla.fingerprint((
                    type(self), self.blocks, self.exogenous, self.optional, self.ts,
                    self.n_sub, self.joint_mode, self.plant, self.plant_inputs, self.signals))
            except xla.NotKeyable:
                self._fp = None
        return self._fp

    def _program(self, args: tuple, batched: bool, batch_params: bool):
        """``(call, leaves)`` of this loop's program for ``args`` from the exported-program
        cache (:func:`tandemarm.xla.exported`: a later process with the same code, loop and
        shapes skips tracing and lowering), or None where the cache is off or the loop
        cannot be keyed."""
        fp = self._fingerprint()
        if fp is None:
            return None
        fn = functools.partial(self._run_batch, batched=batched, batch_params=batch_params)
        return xla.exported("loop", fn, args, key=(fp, batched, batch_params, xla.in_effect()))

    @staticmethod
    def _check_batch_params(batched: bool, batch_params: bool) -> None:
        if batch_params and not batched:
            raise WiringError("batch_params=True needs batched=True (one vehicle per run of "
                              "a batch)")


def _with_batch(info, b: int):
    """Output shapes of a single run with a leading batch axis of ``b``."""
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct((b, *s.shape), s.dtype), info)


def stack_params(params: Sequence[Params]) -> Params:
    """One :class:`~tandemarm.params.Params` whose leaves hold ``params``' values stacked along
    a new leading axis (for :meth:`Loop.run` with ``batch_params=True``); the static fields
    (model choices, counts) must agree.

    Raises
    ------
    ValueError
        If ``params`` is empty or two sets differ in a static field.
    """
    params = list(params)
    if not params:
        raise ValueError("stack_params: no parameter sets")
    ref = jax.tree.structure(params[0])
    for i, p in enumerate(params[1:], 1):
        if jax.tree.structure(p) != ref:
            raise ValueError(f"stack_params: parameter set {i} differs from set 0 in a static "
                             "field (a model choice or a count); only numbers can vary in a "
                             "batch")
    return jax.tree.map(lambda *a: np.stack([np.asarray(v) for v in a]), *params)


def check_result(res: LoopResult, ts: float) -> None:
    """Raise :class:`SimulationDiverged` for the first run whose state became non-finite
    (:func:`tandemarm.sim.envelope.first_nonfinite` of its flags ``ok``)."""
    ok = res.ok.reshape(-1, res.ok.shape[-1])
    xs = res.x.reshape(-1, *res.x.shape[-2:])
    for i in range(ok.shape[0]):
        k = first_nonfinite(ok[i])
        if k is not None:
            err = SimulationDiverged(k * ts, xs[i, k], STATE_NAMES)
            if ok.shape[0] > 1:
                err.args = (f"run {i} of the batch: {err.args[0]}",)
            err.run = i
            raise err


# ---------------------------------------------------------------------------- the blocks


def sensor_sigma(params: Params) -> np.ndarray:
    """Per-sample standard deviations (18,) of the measured state (``params.sensor``).

    Position, attitude, velocity as given; rates from the gyro density × √bandwidth; joint
    angles and rates from the servo encoder. SI units, radians.
    """
    s = params.sensor
    gyro = float(s.gyro_noise_density) * math.sqrt(float(s.bandwidth))
    return np.array([s.position_noise] * 3 + [s.attitude_noise] * 3 + [s.velocity_noise] * 3
                    + [gyro] * 3 + [s.joint_angle_noise] * 3 + [s.joint_rate_noise] * 3,
                    dtype=float)


def sensor_noise(params: Params, n: int, seed: int) -> np.ndarray:
    """Pre-drawn measurement noise (n, 18): N(0, σ²) per entry, σ from :func:`sensor_sigma`.

    Seeded NumPy PCG64: the same seed gives the same noise on every machine.
    """
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise ValueError(f"seed = {seed!r}: must be a non-negative integer")
    rng = np.random.default_rng(int(seed))
    return rng.standard_normal((int(n), 18)) * sensor_sigma(params)


def sensor_block(delay: int = 0) -> Block:
    """``x, noise → y``: y = x + noise, delayed by ``delay`` whole samples (static)."""
    if not (isinstance(delay, int) and 0 <= delay <= 100):
        raise WiringError(f"sensor delay = {delay!r} samples: allowed 0..100")

    def init(params, bp):
        return (jnp.zeros((delay, 18)), jnp.asarray(False)) if delay else ()

    def step(params, bp, state, s):
        y = s["x"] + s["noise"]
        if not delay:
            return state, {"y": y}
        # FIFO of past measurements; until it has filled, the first measurement is repeated
        buf, started = state
        buf = jnp.where(started, buf, jnp.broadcast_to(y, buf.shape))
        return (jnp.concatenate([buf[1:], y[None]]), jnp.asarray(True)), {"y": buf[0]}

    return Block("sensor", ("x", "noise"), ("y",), init, step)


def imu_noise(params: Params, n: int, seed: int) -> np.ndarray:
    """Pre-drawn accelerometer noise (n, 3) [m/s²], σ from
    :func:`tandemarm.control.estimator.imu_sigma`; seeded NumPy PCG64, a stream of its own
    (``seed`` is spawned apart from :func:`sensor_noise`'s, so adding the IMU changes no other
    noise)."""
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise ValueError(f"seed = {seed!r}: must be a non-negative integer")
    rng = np.random.default_rng([int(seed), 0x1A4])
    return rng.standard_normal((int(n), 3)) * imu_sigma(params)


def imu_block(delay: int = 0) -> Block:
    """``x, imu_noise → imu``: the accelerometer's specific force [m/s², body frame].

    A delta-velocity output: the specific force averaged over the last sample, resolved in
    the body frame at its end, f_k = R_kᵀ ((R_k v_k − R_{k−1} v_{k−1}) / T_s − g e_z) + noise
    (exact for the plant's own states; on the first sample the vehicle is taken at rest),
    delayed by ``delay`` whole samples like :func:`sensor_block`. The IMU sits at the vehicle
    CG. bp: ``ts`` [s].
    """
    if not (isinstance(delay, int) and 0 <= delay <= 100):
        raise WiringError(f"IMU delay = {delay!r} samples: allowed 0..100")

    def init(params, bp):
        st = (jnp.zeros(3), jnp.asarray(False))
        return (st, jnp.zeros((delay, 3)), jnp.asarray(False)) if delay else st

    def step(params, bp, state, s):
        x = s["x"]
        prev, started = state[0] if delay else state
        R = euler_to_rotation(x[3], x[4], x[5])
        ve = R @ x[6:9]
        acc = jnp.where(started, (ve - prev) / bp["ts"], 0.0)
        f = R.T @ (acc - jnp.array([0.0, 0.0, params.env.g])) + s["imu_noise"]
        new = (ve, jnp.asarray(True))
        if not delay:
            return new, {"imu": f}
        _, buf, filled = state
        buf = jnp.where(filled, buf, jnp.broadcast_to(f, buf.shape))
        return (new, jnp.concatenate([buf[1:], f[None]]), jnp.asarray(True)), {"imu": buf[0]}

    return Block("imu", ("x", "imu_noise"), ("imu",), init, step)


def mix_and_clip(params: Params, u_b):
    """Mixer output (rotor speeds, vanes) and the same clipped to the actuators' ranges."""
    mx = params.mixer
    om, de = mixer(params, u_b)
    return (om, de, jnp.clip(om, mx.omega_min, mx.omega_max),
            jnp.clip(de, -mx.delta_max, mx.delta_max))


#: Relative margin of the saturation flags: a command within ``CLIP_TOL`` × its limit of the
#: limit counts as at it, not clipped. The whole-body controller's allocation puts commands
#: on the limit; without the margin, rounding in the last digit decided the flag (one
#: sample of scenario 1's WBC x step flipped between two exact-to-1e-12 forms of the loop).
CLIP_TOL = 1e-12


def actuator_block() -> Block:
    """``u_b, tau_cmd → omega, delta, tau`` with the actuator limits and saturation flags.

    ``sat_omega`` (4,), ``sat_delta`` (2,), ``sat_tau`` (3,): 1.0 where the command was
    clipped in that sample, by more than :data:`CLIP_TOL` of the limit (the torque–speed
    line acts later, inside the plant).
    """

    def init(params, bp):
        return ()

    def step(params, bp, state, s):
        om, de, om_c, de_c = mix_and_clip(params, s["u_b"])
        mx = params.mixer
        tmax = params.joint.torque_max
        tau = jnp.clip(s["tau_cmd"], -tmax, tmax)
        return state, {"omega": om_c, "delta": de_c, "tau": tau,
                       "sat_omega": (jnp.abs(om - om_c) > CLIP_TOL * mx.omega_max
                                     ).astype(float),
                       "sat_delta": (jnp.abs(de - de_c) > CLIP_TOL * mx.delta_max
                                     ).astype(float),
                       "sat_tau": (jnp.abs(s["tau_cmd"]) >= tmax * (1 - CLIP_TOL)
                                   ).astype(float)}

    return Block("actuators", ("u_b", "tau_cmd"),
                 ("omega", "delta", "tau", "sat_omega", "sat_delta", "sat_tau"), init, step)


#: Exogenous signals of every scenario loop (the composite loop and tandemarm's whole-body
#: controller alike, so that a scenario is the same data for every controller), per sample:
#: ``p_ref`` (4: x, y, z [m], ψ [rad]), ``q_ref`` (9: q, q̇, q̈ [rad, rad/s, rad/s²]),
#: ``ee_ref`` (9: gripper target p, ṗ, p̈ in the earth frame [m, m/s, m/s²]), ``ee_mode``
#: (1: the scenario is a gripper task, 0: a joint-space one), ``payload`` (kg, in the
#: gripper), ``payload_est`` (kg, what the controllers are told), ``wind`` (3, m/s, earth),
#: ``f_ee`` (3, N, earth: external force on the gripper), ``noise`` (18, sensor noise added
#: to the state), ``imu_noise`` (3, m/s², the accelerometer's).
SCENARIO_EXOGENOUS = ("p_ref", "q_ref", "ee_ref", "ee_mode", "payload", "payload_est", "wind",
                      "f_ee", "noise", "imu_noise")
#: Exogenous signals a scenario loop fills with zeros when none are given (per-sample shape).
SCENARIO_OPTIONAL = {"ee_ref": (9,), "ee_mode": (), "f_ee": (3,), "imu_noise": (3,)}
