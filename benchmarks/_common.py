"""Shared helpers of the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def limit_threads(argv: list[str]) -> None:
    """Pin BLAS/OpenMP to ``--threads N`` (default 1; 0 leaves them alone) before numpy loads.

    Small-matrix BLAS threading was measured slower than one thread on the 2-core machine.
    """
    n = "1"
    if "--threads" in argv:
        n = argv[argv.index("--threads") + 1]
    if n != "0":
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, n)


@contextlib.contextmanager
def worktree_src(rev: str) -> Iterator[Path]:
    """The ``src`` folder of a temporary ``git worktree`` of revision ``rev`` (a baseline to
    put on ``PYTHONPATH``), removed when the block ends."""
    wt = Path(tempfile.mkdtemp(prefix="tandemarm-bench-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), rev],
                   check=True, capture_output=True)
    try:
        yield wt / "src"
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)],
                       check=False, capture_output=True)


def best_time(fn, *args, repeat: int) -> float:
    """Best wall time [s] of ``repeat`` calls of a JAX function (blocking on its result)."""
    import jax

    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def write_results(name: str, out: dict) -> None:
    """Write ``out`` as ``benchmarks/results/<name>.json`` and say where; the machine's core
    count, platform and JAX version are added under ``machine`` if not given."""
    import json
    import platform
    from pathlib import Path

    import jax

    out.setdefault("machine", {"cores": os.cpu_count(), "platform": platform.platform(),
                               "jax": jax.__version__})
    path = Path(__file__).parent / "results" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


def compile_stages(jitted, *args, **kw):
    """Compile ``jitted`` for these arguments stage by stage: ``(row, compiled)`` with the
    row's trace, lower and XLA seconds, their total and the lowered program's size (StableHLO
    operations, text length), and the compiled program (call it with ``args``)."""
    t0 = time.perf_counter()
    traced = jitted.trace(*args, **kw)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    text = lowered.as_text()
    ops = sum(1 for line in text.splitlines() if " = " in line and '"' not in line[:4])
    return ({"trace_s": t1 - t0, "lower_s": t2 - t1, "xla_s": t3 - t2, "total_s": t3 - t0,
             "hlo_ops": ops, "hlo_chars": len(text)}, compiled)


def scenario2_loop(name: str, batch: int, vehicles: bool = False):
    """Controller ``name``'s closed loop (its cached design) and its inputs for scenario 2
    (60 s, seed 0, noise on): ``(loop, args, kwargs, n_samples)`` for ``loop._run(*args,
    **kwargs)``; ``batch`` runs (1: a single run), with one vehicle per run if ``vehicles``."""
    import jax
    import numpy as np

    from tandemarm.params import load_params
    from tandemarm.sim import scenarios as scn
    from tandemarm.sim.closed_loop import stack_params
    from tandemarm.sim.controllers import controller, designs_for

    p = load_params()
    design = designs_for((name,), p, "ours", None)[name]
    ctrl = controller(name)
    loop = ctrl.loop(float(design.ts), 0, None)
    sc = scn.build_scenario("2", p, ts=float(design.ts), seed=0)
    run = sc.runs[0]
    n = run.p_ref.shape[0]
    exo1 = scn.scenario_signals("2", 0, run, p, np.zeros(3), n, 0, True)
    bp1 = ctrl.block_params(design)
    x01 = np.asarray(design.x_trim, float)
    if batch == 1:
        exo, x0 = loop._inputs(x01, exo1, False)[:2]
        return loop, (p, bp1, x0, exo), {"batched": False, "batch_params": False}, n
    exo = {k: np.repeat(v[None], batch, 0) for k, v in exo1.items()}
    exo_j, x0 = loop._inputs(np.repeat(x01[None], batch, 0), exo, True)[:2]
    params = stack_params([p] * batch) if vehicles else p
    bp = jax.tree.map(lambda a: np.repeat(np.asarray(a)[None], batch, 0), bp1)
    return loop, (params, bp, x0, exo_j), {"batched": True, "batch_params": vehicles}, n


def plant_rk4(multibody_only: bool = False, n_single: int = 2000, batch: int = 256,
              n_batch: int = 200, repeat: int = 3) -> dict[str, float]:
    """Our RK4 step of 10 ms, µs per step: one trajectory of ``n_single`` steps by
    :func:`tandemarm.sim.integrate.simulate` (the path users call), and ``batch`` vmapped
    trajectories of ``n_batch`` steps of ``integrate`` (the batched path), best of
    ``repeat`` after compilation, from the hover trim; the batch with aerodynamics by
    ``simulate_batch`` where it exists (each trajectory ``simulate``'s program, one per core:
    the batched path users call), the vmapped ``integrate`` also as ``…_vmap{batch}…``.

    ``multibody_only``: the plant without aerodynamics (what MuJoCo's twin computes,
    ``benchmarks/_mujoco.py``): ẋ from :func:`tandemarm.model.multibody.forward_dynamics`
    with a held generalised force (the weight of vehicle and arm at the trim, as gravity
    forces h), the plant's Euler-angle kinematics, both runs through ``integrate``, the
    single one with the solver ``simulate`` picks; otherwise the full plant (BEMT fans,
    vanes, fuselage drag) with joint torques. Keys ``…_single_us`` and
    ``…_batch{batch}_us_per_traj``, prefixed ``multibody_rk4`` or ``plant_rk4``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tandemarm import xla
    from tandemarm.model import multibody as mb
    from tandemarm.model.plant import Env, plant
    from tandemarm.model.rotations import euler_rate_matrix, euler_to_rotation
    from tandemarm.params import load_params
    from tandemarm.sim.integrate import integrate, simulate
    from tandemarm.trim import hover_trim

    p = load_params()
    tr = hover_trim(p)
    env = Env.calm(0.0)
    x0 = jnp.asarray(tr.x)
    # the solver simulate picks (a baseline revision may not have the fenced one)
    one = (getattr(mb, "ONE_FUNCTION_SOLVER", "gauss-jordan-fenced"
                   if "gauss-jordan-fenced" in mb.SOLVERS else "gauss-jordan")
           if xla.in_effect() else "gauss-jordan")
    if multibody_only:
        nu0 = jnp.concatenate([x0[6:12], x0[15:18]])
        R0 = euler_to_rotation(x0[3], x0[4], x0[5])
        u = mb.bias_forces(p, x0[12:15], nu0, R0.T @ jnp.array([0.0, 0.0, p.env.g]))

        def rhs(x, Q, solver):
            R = euler_to_rotation(x[3], x[4], x[5])
            nu = jnp.concatenate([x[6:12], x[15:18]])
            nud = mb.forward_dynamics(p, x[12:15], nu, Q, R.T @ jnp.array([0.0, 0.0, p.env.g]),
                                      solver=solver)
            return jnp.concatenate([R @ x[6:9], euler_rate_matrix(x[3], x[4]) @ x[9:12],
                                    nud[0:6], x[15:18], nud[6:9]])
        name = "multibody_rk4"
        single = jax.jit(lambda x, us: integrate(lambda z, v: rhs(z, v, one), x, us, 0.01)[0])
    else:
        u = jnp.asarray(tr.u)

        def rhs(x, uu, solver):
            return plant(p, x, uu, env, "torque", solver)
        name = "plant_rk4"

        def single(x, us):
            return simulate(p, x, us, env, 0.01, check=False)

    def run(x, us):
        return integrate(lambda z, v: rhs(z, v, "gauss-jordan"), x, us, 0.01)[0]

    us1 = jnp.tile(u, (n_single, 1))
    jax.block_until_ready(single(x0, us1))
    t1 = best_time(single, x0, us1, repeat=repeat)
    batched = jax.jit(jax.vmap(run))
    xb, usb = jnp.tile(x0, (batch, 1)), jnp.tile(u, (batch, n_batch, 1))
    jax.block_until_ready(batched(xb, usb))
    tb = best_time(batched, xb, usb, repeat=repeat)
    out = {f"{name}_single_us": t1 / n_single * 1e6,
           f"{name}_vmap{batch}_us_per_traj": tb / (n_batch * batch) * 1e6,
           f"{name}_batch{batch}_us_per_traj": tb / (n_batch * batch) * 1e6}
    import tandemarm.sim.integrate as integ

    if not multibody_only and hasattr(integ, "simulate_batch"):
        # the batched path users call: each trajectory simulate's program, one per core
        xn, un = np.asarray(xb), np.asarray(usb)

        def lanes(a, b):
            return integ.simulate_batch(p, a, b, env, 0.01, check=False)
        lanes(xn, un)
        tl = best_time(lanes, xn, un, repeat=repeat)
        out[f"{name}_batch{batch}_us_per_traj"] = tl / (n_batch * batch) * 1e6
    return out
