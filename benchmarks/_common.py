"""Shared helpers of the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import os
import time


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
