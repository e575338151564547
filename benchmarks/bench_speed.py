"""Issue 16's figures, each beside its target and a baseline revision's, measured back to back.

    python benchmarks/bench_speed.py [--vs REV] [--threads 1] [--no-cli]

With ``--vs REV`` (a commit, default none) the same measurements run first on ``REV`` (a
temporary ``git worktree`` of it, imported through ``PYTHONPATH`` from the same virtual
environment), then on the working tree, in child processes one after the other: the two
columns come from one run, as the machine's speed moves 2× within a session. Each child:

* **compile** of the closed loops on scenario 2's 60 s shape, persistent cache off: trace,
  lower and XLA seconds and the program's StableHLO size (BC single run, BC batch of 16
  vmapped into one program, WBC single run); and ``Loop.compile`` of a BC batch of 16, the
  path users take (in lanes, the single run's program, where a single run is one function);
* **run** after compilation, best of 3: µs per sample of a single BC run (and its real-time
  factor), µs per run-sample of BC batches of 16 and 64 by ``Loop.run`` (what a campaign,
  ``reproduce`` and ``--controller both`` fly) and of the vmapped 16; where a single run's
  sample goes:
  the same run with a trivial plant, and one evaluation of the loop's plant right-hand side
  in a scan (with and without the gripper force's entry);
* **plant**: one RK4 step with aerodynamics (10 ms), single through ``simulate`` and
  256 trajectories through ``simulate_batch`` (one per core; the vmapped
  ``integrate`` where it does not exist, and as its own row), µs per trajectory-step;
  beside it MuJoCo's RK4 on the same multibody without aerodynamics (``_mujoco.py``, if
  ``mujoco`` is installed: the ``bench`` extras), checked to be the same multibody first,
  and our multibody alone; the ratios
  ours / MuJoCo are issue 16's target (below 1);
* **CLI** (unless ``--no-cli``): ``tandemarm scenario 1 --controller bc`` wall seconds with
  an empty compilation cache and no exported programs (the design cached: it is loaded from
  the user's design cache or made once first), then the same command again (both warm).

Prints one table (figure, target, baseline, now) and writes
``benchmarks/results/bench_speed.json``; nothing is asserted. ``make test``'s wall time is not
measured here (20 minutes; CI reports it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import (
    ROOT,
    compile_stages,
    limit_threads,
    plant_rk4,
    scenario2_loop,
    worktree_src,
    write_results,
)

limit_threads(sys.argv)

#: figure → (target or None, unit, which way is better); issue 16. The table says of the
#: working tree's value whether it meets the target.
TARGETS = {
    "compile_bc_single_s": (10.0, "s", "lower"),
    "compile_bc_batch16_s": (None, "s", "lower"),
    "compile_bc_vmap16_s": (None, "s", "lower"),
    "compile_wbc_single_s": (None, "s", "lower"),
    "hlo_ops_bc_single": (None, "ops", "lower"),
    "hlo_ops_wbc_single": (None, "ops", "lower"),
    "run_bc_single_us_per_sample": (10.0, "µs", "lower"),
    "run_bc_single_real_time_x": (1000.0, "×", "higher"),
    "run_bc_batch16_us_per_run_sample": (5.0, "µs", "lower"),
    "run_bc_batch64_us_per_run_sample": (None, "µs", "lower"),
    "run_bc_vmap16_us_per_run_sample": (None, "µs", "lower"),
    "run_bc_single_trivial_plant_us_per_sample": (None, "µs", "lower"),
    "run_wbc_single_us_per_sample": (None, "µs", "lower"),
    "run_wbc_single_real_time_x": (None, "×", "higher"),
    "loop_rhs_us_per_eval": (None, "µs", "lower"),
    "loop_rhs_no_gripper_force_us_per_eval": (None, "µs", "lower"),
    "plant_rk4_single_us": (None, "µs", "lower"),
    "plant_rk4_batch256_us_per_traj": (None, "µs", "lower"),
    "plant_rk4_vmap256_us_per_traj": (None, "µs", "lower"),
    "multibody_rk4_single_us": (None, "µs", "lower"),
    "multibody_rk4_batch256_us_per_traj": (None, "µs", "lower"),
    "mujoco_rk4_single_us": (None, "µs", "lower"),
    "mujoco_rk4_batch256_us_per_traj": (None, "µs", "lower"),
    "plant_rk4_single_per_mujoco": (1.0, "×", "lower"),
    "plant_rk4_batch256_per_mujoco": (1.0, "×", "lower"),
    "cli_scenario1_cold_cache_s": (20.0, "s", "lower"),
    "cli_scenario1_warm_cache_s": (5.0, "s", "lower"),
}


# ------------------------------------------------------------------ the child's measurements
def _best(fn, repeat: int = 3) -> float:
    import jax

    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _mujoco_rows() -> dict[str, float]:
    """MuJoCo's RK4 on the same multibody without aerodynamics (``_mujoco.py``: its twin,
    checked equal to ours first), single and a rollout of 256 on all cores, our multibody
    alone the same way, and the ratios issue 16 sets (our plant with aerodynamics against
    MuJoCo's multibody: target below 1). Nothing if ``mujoco`` is not installed (the
    ``bench`` extras)."""
    try:
        import _mujoco
        import mujoco  # noqa: F401
    except ImportError:
        print("    mujoco not installed (pip install -e '.[bench]'): its rows are left out")
        return {}
    from tandemarm.params import load_params

    p = load_params()
    out = {"mujoco_twin_rel_error": _mujoco.check_twin(p)}
    out.update(_mujoco.time_rk4(p, threads=os.cpu_count() or 1))
    out.update(plant_rk4(multibody_only=True))
    return out


def _where_the_sample_goes(loop, args, kw, n: int) -> dict[str, float]:
    """The single BC run with the plant replaced by a trivial right-hand side (what the
    controller, sensors and the recorded row cost), and one evaluation of the loop's own
    plant right-hand side (the single run's solver, at the hover trim) in a scan of 4,000, with and
    without the gripper force's entry (zero)."""
    import jax
    import jax.numpy as jnp

    from tandemarm.model.multibody import link_inertias
    from tandemarm.model.plant import mixer
    from tandemarm.trim import hover_trim

    loop._plant_rhs = lambda params, bparams, solver: (lambda x, held: 1e-3 * jnp.tanh(x))
    try:  # a fresh jit of the loop, traced with the trivial plant
        # (a new function: a jit of the bound method would find the real plant's trace)
        run = jax.jit(lambda *a, **k: loop._run_batch(*a, **k),
                      static_argnames=("batched", "batch_params"))
        jax.block_until_ready(run(*args, **kw))
        t = _best(lambda: run(*args, **kw))
    finally:
        del loop._plant_rhs
    out = {"run_bc_single_trivial_plant_us_per_sample": t / n * 1e6}
    p = args[0]
    tr = hover_trim(p)
    om, de = mixer(p, jnp.asarray(tr.ub))
    from tandemarm.model import multibody as mb  # the one-function solver the loop uses

    one = getattr(mb, "ONE_FUNCTION_SOLVER",
                  "gauss-jordan-fenced" if "gauss-jordan-fenced" in mb.SOLVERS else "blocks")
    f = loop._plant_rhs(p, {}, one)
    base = (om, de, jnp.asarray(tr.joint_torque), jnp.zeros(3), link_inertias(p.arm, 0.0))
    m = 4000
    for key, held in (("loop_rhs_us_per_eval", (*base, jnp.zeros(3))),
                      ("loop_rhs_no_gripper_force_us_per_eval", base)):
        scan = jax.jit(lambda x0, h=held: jax.lax.scan(
            lambda x, _: (x + 1e-6 * f(x, h), None), x0, None, length=m)[0])
        x0 = jnp.asarray(tr.x)
        jax.block_until_ready(scan(x0))
        out[key] = _best(lambda s=scan, x=x0: s(x)) / m * 1e6
    return out


def _cli(tmp: Path, env_base: dict) -> dict[str, float]:
    cache = tmp / "cache"
    designs = Path(os.environ.get("TANDEMARM_CACHE", Path.home() / ".cache" / "tandemarm" /
                                  "jax")).parent / "designs"
    if designs.is_dir():
        shutil.copytree(designs, cache / "designs", dirs_exist_ok=True)
    env = dict(env_base, TANDEMARM_CACHE=str(cache / "jax"))
    cmd = [sys.executable, "-c", "import sys; from tandemarm.cli import main; "
           "sys.exit(main(sys.argv[1:]))", "scenario", "1", "--controller", "bc"]

    def once(out: str) -> float:
        t0 = time.perf_counter()
        r = subprocess.run([*cmd, "--out", str(tmp / out)], env=env, capture_output=True,
                           text=True)
        if r.returncode not in (0, 3):
            raise RuntimeError(f"tandemarm scenario 1 failed ({r.returncode}): {r.stderr}")
        return time.perf_counter() - t0

    once("prime")  # the design into the cache if it was not there
    shutil.rmtree(cache / "jax", ignore_errors=True)
    shutil.rmtree(cache / "programs", ignore_errors=True)  # the exported programs: cold too
    cold = once("cold")
    warm = once("warm")
    return {"cli_scenario1_cold_cache_s": cold, "cli_scenario1_warm_cache_s": warm}


def child(out: Path, cli: bool) -> None:
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    import tandemarm  # noqa: F401  (x64, the XLA option)

    res: dict[str, float] = {"load_before": os.getloadavg()[0]}
    for name, batch, key in (("bc", 1, "bc_single"), ("bc", 16, "bc_vmap16"),
                             ("wbc", 1, "wbc_single")):
        loop, args, kw, n = scenario2_loop(name, batch)
        st, compiled = compile_stages(loop._run, *args, **kw)
        res[f"compile_{key}_s"] = st["total_s"]
        res[f"compile_{key}_xla_s"] = st["xla_s"]
        res[f"hlo_ops_{key}"] = st["hlo_ops"]
        print(f"    compile {key}: {st['total_s']:.1f} s ({st['hlo_ops']} ops)", flush=True)
        if key == "bc_single":
            t = _best(lambda c=compiled, a=args: c(*a))
            res["run_bc_single_us_per_sample"] = t / n * 1e6
            res["run_bc_single_real_time_x"] = n * float(loop.ts) / t
            res.update(_where_the_sample_goes(loop, args, kw, n))
        if key == "bc_vmap16":  # the vmapped program (what a batch was before lanes)
            t = _best(lambda c=compiled, a=args: c(*a))
            res["run_bc_vmap16_us_per_run_sample"] = t / (n * batch) * 1e6
        if key == "wbc_single":
            t = _best(lambda c=compiled, a=args: c(*a))
            res["run_wbc_single_us_per_sample"] = t / n * 1e6
            res["run_wbc_single_real_time_x"] = n * float(loop.ts) / t
    # batches the way users fly them: Loop.compile / Loop.run (in lanes where a single run is
    # one function, else the vmapped program), one program from a fresh jit cache
    for batch in (16, 64):
        jax.clear_caches()
        loop, (p, bp, x0, exo), kw, n = scenario2_loop("bc", batch)
        t0 = time.perf_counter()
        loop.compile(p, bp, x0, exo, batched=True)
        if batch == 16:
            res["compile_bc_batch16_s"] = time.perf_counter() - t0
        t = _best(lambda a=(p, bp, x0, exo), lp=loop: lp.run(*a, batched=True, check=False))
        res[f"run_bc_batch{batch}_us_per_run_sample"] = t / (n * batch) * 1e6
    res.update(plant_rk4())
    res.update(_mujoco_rows())
    if "mujoco_rk4_single_us" in res:
        res["plant_rk4_single_per_mujoco"] = (res["plant_rk4_single_us"]
                                              / res["mujoco_rk4_single_us"])
        res["plant_rk4_batch256_per_mujoco"] = (res["plant_rk4_batch256_us_per_traj"]
                                                / res["mujoco_rk4_batch256_us_per_traj"])
    print("    runs and plant step done", flush=True)
    if cli:
        with tempfile.TemporaryDirectory() as tmp:
            res.update(_cli(Path(tmp), dict(os.environ)))
    res["load_after"] = os.getloadavg()[0]
    out.write_text(json.dumps(res))


# ------------------------------------------------------------------ the parent
def _run_child(src: Path, label: str, cli: bool, threads: str) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ, PYTHONPATH=str(src), TANDEMARM_XLA_SMALL_LOOP="1")
    print(f"{label}: {src}", flush=True)
    cmd = [sys.executable, __file__, "--child", str(out), "--threads", threads]
    if not cli:
        cmd.append("--no-cli")
    subprocess.run(cmd, env=env, check=True)
    res = json.loads(out.read_text())
    out.unlink()
    return res


def _fmt(v) -> str:
    if v is None:
        return "—"
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.2f}" if abs(v) >= 1 else f"{v:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vs", default=None, help="baseline revision (git), measured first")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--no-cli", action="store_true")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(Path(args.child), not args.no_cli)
        return
    cols: dict[str, dict] = {}
    if args.vs:
        with worktree_src(args.vs) as src:
            cols[args.vs] = _run_child(src, f"baseline {args.vs}", not args.no_cli,
                                       args.threads)
    cols["now"] = _run_child(ROOT / "src", "working tree", not args.no_cli, args.threads)
    names = list(cols)
    print(f"\n{'figure':36s} {'target':>9s} " + " ".join(f"{n[:10]:>10s}" for n in names))
    for key, (target, unit, better) in TARGETS.items():
        vals = [cols[n].get(key) for n in names]
        now = vals[-1]
        verdict = ("" if target is None or now is None else
                   "  met" if (now <= target if better == "lower" else now >= target)
                   else "  NOT met")
        print(f"{key:36s} {_fmt(target):>9s} " + " ".join(f"{_fmt(v):>10s}" for v in vals)
              + f"  {unit}{verdict}")
    print("load average (1 min) before/after: "
          + "; ".join(f"{n}: {cols[n]['load_before']:.1f}/{cols[n]['load_after']:.1f}"
                      for n in names))
    write_results("bench_speed", {"targets": {k: v[0] for k, v in TARGETS.items()},
                                  "columns": cols})


if __name__ == "__main__":
    main()
