"""Benchmark of the main job: ``tandemarm reproduce`` from empty caches, serial and parallel.

Runs ``tandemarm reproduce --jobs N`` in a fresh process for each ``N`` of ``--jobs``
(default 1 and 2, side by side in one run), each with its own empty JAX compilation cache and
design cache (``TANDEMARM_CACHE`` in a temporary folder), so every run pays every compilation
and every design, as on a fresh machine. Prints the wall time of each run and of each stage
(from the job's ``logs/times.json``) and writes ``benchmarks/results/reproduce.json``.
Target (issue 5): the whole job under 180 s on the 2-core machine, compilation included;
reported, never asserted.

    python benchmarks/bench_reproduce.py [--jobs 1 2] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import write_results

TARGET_S = 180.0


def _one(jobs: int) -> dict:
    exe = Path(sys.executable).with_name("tandemarm")
    with tempfile.TemporaryDirectory(prefix="bench_reproduce_") as tmp:
        env = dict(os.environ, TANDEMARM_CACHE=str(Path(tmp) / "cache" / "jax"))
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe), "reproduce", "--out", str(out), "--jobs", str(jobs)],
                              env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
            raise SystemExit(f"tandemarm reproduce --jobs {jobs} failed ({proc.returncode})")
        times = json.loads((out / "logs" / "times.json").read_text())
    return {"jobs": jobs, "wall_s": wall, "job_s": times["total_s"],
            "stages_s": times["stages_s"], "under_target": wall < TARGET_S}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=1, help="rounds over --jobs")
    args = ap.parse_args()
    rows = []
    for r in range(args.repeat):
        for j in args.jobs:
            print(f"round {r + 1}: tandemarm reproduce --jobs {j} (empty caches) ...",
                  flush=True)
            row = _one(j)
            rows.append(row)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in row["stages_s"].items())
            print(f"  {row['wall_s']:.1f} s wall ({'under' if row['under_target'] else 'OVER'}"
                  f" the {TARGET_S:.0f} s target); stages [s]: {stages}", flush=True)
    write_results("reproduce", {"target_s": TARGET_S, "runs": rows})


if __name__ == "__main__":
    main()
