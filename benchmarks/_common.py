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
