"""Where Python waits outside the compiled loops (issues 16, 17): the work around a flight.

* ``random_joint_motion``: scenario 2's joint references, 60 s at T_s = 0.01 s (6,000
  samples), per call, the median of 5 seeds;
* a campaign run's preparation (``campaign.batch._prepare``: the drawn vehicle, its hover
  trim, the mission's signals), scenarios 2 and 3.3 with the mass ±10 %, per run, the median
  of 8 after a first (which compiles the gripper targets' program);
* with ``--wbc``: the whole-body controller's sampled-loop linearisation
  (``sim.wbc_analysis.linear_loop``), joint then task mode, in one process, the persistent
  compilation cache on (as ``tandemarm design-wbc`` runs it; a first call compiles or loads).

With ``--vs REV`` each figure is measured on ``REV`` (a temporary ``git worktree``, on
``PYTHONPATH``) and on the working tree, in child processes taken in turn (``--rounds``
pairs), so both see the same machine. Prints a table (medians over the rounds) and writes
``benchmarks/results/bench_prepare.json``. Nothing is asserted.

    python benchmarks/bench_prepare.py [--vs REV] [--rounds 2] [--wbc]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _common import ROOT, limit_threads, worktree_src, write_results

limit_threads(sys.argv)


def child(wbc: bool) -> dict:
    """The measurements in this process (the tandemarm on ``sys.path``)."""
    import numpy as np

    from tandemarm.params import load_params
    from tandemarm.sim.scenarios import random_joint_motion

    p = load_params()
    out: dict = {"load_before": os.getloadavg()[0]}
    random_joint_motion(p, 100, 0.01, 0)  # SciPy's import
    ts = []
    for seed in range(5):
        t0 = time.perf_counter()
        random_joint_motion(p, 6000, 0.01, seed)
        ts.append(time.perf_counter() - t0)
    out["joint_motion_s"] = statistics.median(ts)

    from tandemarm.campaign import batch as bt
    from tandemarm.campaign.spec import parse_campaign
    from tandemarm.trim import hover_trim

    for mission in ("2", "3.3"):
        camp = parse_campaign({
            "campaign": {"mission": mission, "controllers": ["bc"], "runs": 16, "seed": 0},
            "uncertain": {"vehicle.mass": {"dist": "uniform", "relative": True, "low": -0.1,
                                           "high": 0.1}}})

        class _Design:  # what a run's preparation reads of a design
            x_trim = np.asarray(hover_trim(camp.nominal).x)

        bt._prepare(camp, _Design, camp.draw(0), 0.01)  # first-call imports and compiles
        ts = []
        for i in range(1, 9):
            t0 = time.perf_counter()
            bt._prepare(camp, _Design, camp.draw(i), 0.01)
            ts.append(time.perf_counter() - t0)
        out[f"prepare_{mission}_s"] = statistics.median(ts)

    if wbc:
        from tandemarm.control.wbc import design_wbc
        from tandemarm.sim.wbc_analysis import linear_loop
        from tandemarm.xla import enable_compilation_cache

        enable_compilation_cache()
        des = design_wbc(p)
        for mode in ("joint", "task"):
            t0 = time.perf_counter()
            linear_loop(p, des, mode=mode)
            out[f"linear_loop_{mode}_s"] = time.perf_counter() - t0
    out["load_after"] = os.getloadavg()[0]
    return out


FIGURES = {"joint_motion_s": ("random_joint_motion, 6,000 samples", 1e3, "ms"),
           "prepare_2_s": ("campaign run prepared (scenario 2)", 1e3, "ms"),
           "prepare_3.3_s": ("campaign run prepared (scenario 3.3)", 1e3, "ms"),
           "linear_loop_joint_s": ("WBC linear_loop, joint mode (first)", 1.0, "s"),
           "linear_loop_task_s": ("WBC linear_loop, task mode (second)", 1.0, "s")}


def _run_child(src: Path, wbc: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [sys.executable, __file__, "--child"] + (["--wbc"] if wbc else [])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vs", default=None, help="baseline revision (git), measured in turn")
    ap.add_argument("--rounds", type=int, default=2, help="pairs of child processes")
    ap.add_argument("--wbc", action="store_true", help="also the WBC's linear_loop (minutes)")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.wbc)))
        return
    with contextlib.ExitStack() as stack:
        srcs = {"now": ROOT / "src"}
        if args.vs:
            srcs = {args.vs: stack.enter_context(worktree_src(args.vs)), "now": ROOT / "src"}
        runs: dict[str, list[dict]] = {k: [] for k in srcs}
        for r in range(args.rounds):
            for name, src in srcs.items():
                runs[name].append(_run_child(src, args.wbc))
                print(f"round {r + 1}, {name}: {runs[name][-1]}", flush=True)
    names = list(srcs)
    print(f"\n{os.cpu_count()} cores; medians of {args.rounds} rounds")
    print(f"{'figure':40s} " + " ".join(f"{n[:10]:>10s}" for n in names))
    med = {n: {} for n in names}
    for key, (label, scale, unit) in FIGURES.items():
        if key not in runs["now"][0]:
            continue
        for n in names:
            med[n][key] = statistics.median(r[key] for r in runs[n])
        print(f"{label:40s} " + " ".join(f"{med[n][key] * scale:10.1f}" for n in names)
              + f"  {unit}")
    write_results("bench_prepare", {"rounds": runs, "medians": med})


if __name__ == "__main__":
    main()
