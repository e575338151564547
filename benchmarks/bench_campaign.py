"""Benchmark of Monte Carlo campaigns (issue 17): batch compile and throughput, workers, memory.

Issue 17's targets, each printed beside its figure (reported, never asserted):

* throughput: >= 2,000 simulated seconds per wall second on the 2 cores, scenario 2 (60 s
  simulated per run);
* a 1,000-run scenario-2 campaign in under 60 s after compilation;
* memory bounded by the batch size, not by the campaign size.

Every campaign flies mission "2" with one controller (``--controller``, default bc) and the
vehicle mass uncertain, uniform ±10 % (relative), sensor noise on (the default), seed 0.

1. Batches in this process (``fly_batch``, the designs of ``designs_for``), per batch size of
   ``--batch-sizes``: compile time = wall time of the first call minus the median of the
   steady calls; steady throughput = simulated seconds / wall seconds over ``--repeat``
   further batches (other runs, so other vehicles, of the same shape). Whether the first
   call compiled or loaded the program from the persistent compilation cache
   (:func:`tandemarm.xla.cache_dir`) is told by the cache entries it added.
2. Campaigns (``run_campaign``, ``--runs`` runs in batches of ``--batch``) for each worker
   count of ``--workers`` (0: in the process; N: a Dask LocalCluster of N single-thread
   processes), each in a fresh child process with a fresh temporary directory. Total wall =
   the whole ``run_campaign`` call (designs from the cache, cluster start, compilation or
   cache loading, the worst runs flown again, ``runs.parquet``). Throughput after
   compilation comes from the progress lines, stamped with ``time.perf_counter`` as they
   arrive (one per finished batch): with W workers (1 for in-process) the first W batches
   are the workers' first (their compile), so it is the simulated seconds of the later
   batches over the time from the W-th batch's stamp to the last one (exact when the
   workers are equally fast and fly equally many batches).
3. Memory: peak RSS of in-process campaigns of the sizes of ``--mem-runs`` with the same
   batch, each in a fresh child, to show whether it grows with the campaign size: the
   child's own ``VmHWM`` (``/proc/self/status``; not ``getrusage(RUSAGE_SELF)``, which on
   Linux carries the forking parent's peak across ``execve``) and its RSS at the end; every
   campaign also records ``getrusage(RUSAGE_CHILDREN)`` (its largest waited-for descendant:
   for a cluster, a worker).
4. The 1,000-run figure: flown only with ``--full`` (a 1,000-run campaign on each worker
   count of ``--full-workers``, default the largest of ``--workers``); otherwise
   ``1000 × 60 s / throughput`` of the best campaign of 2., printed as "projected from the
   measured throughput", never as a measurement.

The machine may be shared: ``os.getloadavg()`` is recorded before and after each
measurement. The children inherit the persistent compilation cache: a later process of a
shape already compiled loads it (seconds) instead of compiling it (about a minute). Prints a
table and writes ``benchmarks/results/bench_campaign.json``.

    python benchmarks/bench_campaign.py [--controller bc] [--batch-sizes 1,4,16] [--repeat 3]
        [--runs 64] [--batch 16] [--workers 0,1,2] [--mem-runs 32,96] [--full]
        [--full-workers 0,2] [--threads 1]
        [--vs REV]

``--vs REV`` runs it all on a worktree of ``REV`` first and then on this tree, back to
back, and prints the two columns side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, limit_threads, worktree_src, write_results

limit_threads(sys.argv)

MISSION = "2"
MISSION_S = 60.0  # tandemarm.sim.scenarios.DURATION["2"]
TARGET_THROUGHPUT = 2000.0  # simulated s per wall s, on the 2 cores
TARGET_1000_S = 60.0  # a 1,000-run campaign, after compilation
FULL_RUNS = 1000
#: Growth of peak RSS across the campaign sizes below which memory counts as bounded by the
#: batch (the campaign's rows, a few hundred bytes each, are the only thing that may grow).
MEM_GROWTH_OK = 0.05

_DONE = re.compile(r"^(\d+)/(\d+) runs \(")


def spec(controller: str, runs: int) -> dict:
    """The campaign specification (the TOML tables as a dict)."""
    return {"campaign": {"mission": MISSION, "controllers": [controller], "runs": runs,
                         "seed": 0},
            "uncertain": {"vehicle.mass": {"dist": "uniform", "relative": True,
                                           "low": -0.1, "high": 0.1}}}


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _cache_names() -> set[str]:
    from tandemarm.xla import cache_dir

    d = cache_dir()
    return {p.name for p in d.iterdir() if p.is_file()} if d.is_dir() else set()


def _added(before: set[str]) -> list[str]:
    """The programs the persistent cache gained since ``before`` (name up to its hash)."""
    return sorted(n.split("-")[0] for n in _cache_names() - before)


def _mib(kib: float) -> float:
    return kib / 1024.0  # ru_maxrss and /proc's Vm* are in KiB on Linux


def _proc_status_kib(key: str) -> float:
    """``VmHWM`` (peak RSS) or ``VmRSS`` of this process from ``/proc/self/status`` [KiB].

    Not ``getrusage(RUSAGE_SELF)``: Linux carries a forked process's high-water mark across
    ``execve``, so a child of this (large) benchmark process would report the parent's peak.
    """
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(key + ":"):
                return float(line.split()[1])
    return float("nan")


# --- child: one campaign in a fresh process ------------------------------------------------

def child(args: argparse.Namespace) -> None:
    """Fly one campaign (``--child-spec``) and write its stamps and rusage as JSON."""
    from tandemarm.campaign.runner import run_campaign
    from tandemarm.campaign.spec import parse_campaign

    job = json.loads(args.child_spec)
    campaign = parse_campaign(job["spec"])
    stamps: list[tuple[float, str]] = []
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        t0 = time.perf_counter()
        res = run_campaign(campaign, Path(tmp) / "campaign", workers=job["workers"],
                           batch_size=job["batch"],
                           progress=lambda s: stamps.append((time.perf_counter() - t0, s)))
        wall = time.perf_counter() - t0
    out = {"wall_s": wall, "stamps": stamps, "done": res.done, "total": res.total,
           "flown": res.flown, "lost": res.lost, "diverged": res.diverged, "errors": res.errors,
           "maxrss_self_mib": _mib(_proc_status_kib("VmHWM")),
           "rss_end_mib": _mib(_proc_status_kib("VmRSS")),
           # the largest waited-for descendant (a cluster's worker); its floor is this
           # process's peak when the worker was started (the execve carry-over above)
           "maxrss_children_mib": _mib(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)}
    Path(args.child_out).write_text(json.dumps(out))


def _campaign(controller: str, runs: int, workers: int, batch: int, threads: str) -> dict:
    """Run one campaign in a child process; its figures (module docstring, 2.)."""
    job = {"spec": spec(controller, runs), "workers": workers, "batch": batch}
    n_cache = _cache_names()
    load0 = _load()
    with tempfile.TemporaryDirectory(prefix="bench_campaign_out_") as tmp:
        path = Path(tmp) / "child.json"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, __file__, "--threads", threads,
                               "--child-spec", json.dumps(job), "--child-out", str(path)],
                              capture_output=True, text=True)
        process_s = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
            raise SystemExit(f"campaign of {runs} runs, workers {workers}: the child failed "
                             f"({proc.returncode})")
        r = json.loads(path.read_text())
    r.update(runs=runs, workers=workers, batch=batch, process_s=process_s, load_before=load0,
             load_after=_load(), cache_added=_added(n_cache))
    r["cache_entries_added"] = len(r["cache_added"])
    stamps = r["stamps"]
    fly = next((t for t, s in stamps if s.startswith("flying")), 0.0)
    worst = next((t for t, s in stamps if s.startswith("flying the worst")), None)
    fin, prev = [], 0
    for t, s in stamps:
        m = _DONE.match(s)
        if m:
            done = int(m.group(1))
            fin.append((t, done - prev))
            prev = done
    r["batch_done_s"] = [t for t, _ in fin]
    r["setup_s"] = fly  # designs (cache) and cluster start
    r["flying_s"] = fin[-1][0] - fly if fin else float("nan")
    r["first_batch_s"] = fin[0][0] - fly if fin else float("nan")
    r["worst_refly_s"] = r["wall_s"] - worst if worst is not None else 0.0
    w = max(workers, 1)
    if len(fin) > w:
        span = fin[-1][0] - fin[w - 1][0]
        r["steady_batches"] = len(fin) - w
        r["steady_throughput"] = sum(n for _, n in fin[w:]) * MISSION_S / span
    else:
        r["steady_batches"] = 0
        r["steady_throughput"] = float("nan")
    r["total_throughput"] = runs * MISSION_S / r["wall_s"]
    return r


# --- in this process: batches by size -------------------------------------------------------

def batches_in_process(controller: str, sizes: list[int], repeat: int) -> list[dict]:
    from tandemarm.campaign.batch import fly_batch
    from tandemarm.campaign.spec import parse_campaign
    from tandemarm.sim.controllers import designs_for

    campaign = parse_campaign(spec(controller, max(sizes) * (repeat + 1)))
    t0 = time.perf_counter()
    design = designs_for((controller,), campaign.nominal, "ours", None)[controller]
    print(f"design of {controller} (cache): {time.perf_counter() - t0:.1f} s", flush=True)
    rows = []
    for bs in sizes:
        n_cache, load0 = _cache_names(), _load()
        walls, sims = [], []
        for k in range(repeat + 1):
            idx = list(range(k * bs, (k + 1) * bs))
            t1 = time.perf_counter()
            b = fly_batch(campaign, controller, design, idx, bs)
            walls.append(time.perf_counter() - t1)
            sims.append(b.simulated_s)
        steady = walls[1:]
        row = {"batch": bs, "first_call_s": walls[0], "steady_s": steady,
               "compile_s": walls[0] - statistics.median(steady),
               "throughput": sum(sims[1:]) / sum(steady),
               "cache_added": _added(n_cache),
               "load_before": load0, "load_after": _load()}
        row["cache_entries_added"] = len(row["cache_added"])
        row["compiled"] = row["cache_entries_added"] > 0
        rows.append(row)
        print(f"batch {bs:>3}: first call {walls[0]:6.1f} s (compile {row['compile_s']:5.1f} s, "
              f"{'compiled' if row['compiled'] else 'persistent cache'}), steady "
              f"{statistics.median(steady):6.2f} s per batch -> {row['throughput']:7.0f} "
              f"simulated s per s; load {load0[0]:.2f} -> {row['load_after'][0]:.2f}",
              flush=True)
    return rows


def _ok(flag: bool) -> str:
    return "meets" if flag else "MISSES"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="bc", choices=("bc", "wbc"))
    ap.add_argument("--batch-sizes", default="1,4,16", help="in-process batch sizes")
    ap.add_argument("--repeat", type=int, default=3, help="steady batches after the first")
    ap.add_argument("--runs", type=int, default=64, help="runs of the throughput campaigns")
    ap.add_argument("--batch", type=int, default=16, help="batch size of the campaigns")
    ap.add_argument("--workers", default="0,1,2", help="worker counts of the campaigns")
    ap.add_argument("--mem-runs", default="32,96", help="campaign sizes of the memory check")
    ap.add_argument("--full", action="store_true",
                    help=f"also fly a {FULL_RUNS}-run campaign (else its time is projected)")
    ap.add_argument("--full-workers", default="",
                    help=f"worker counts of the {FULL_RUNS}-run campaigns (default: the "
                         "largest of --workers)")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--vs", metavar="REV",
                    help="run the whole bench on a worktree of REV first, then on this tree, "
                         "and print both tables side by side")
    ap.add_argument("--child-spec", help=argparse.SUPPRESS)
    ap.add_argument("--child-out", help=argparse.SUPPRESS)
    ap.add_argument("--side-out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_spec:
        child(args)
        return
    if args.vs:
        side_by_side(args)
        return
    sizes = [int(s) for s in args.batch_sizes.split(",")]
    workers = [int(s) for s in args.workers.split(",")]
    mem_runs = [int(s) for s in args.mem_runs.split(",")]
    out: dict = {"settings": {k: v for k, v in vars(args).items() if not k.startswith("child")},
                 "mission": MISSION, "mission_s": MISSION_S,
                 "uncertain": spec(args.controller, 1)["uncertain"],
                 "targets": {"throughput_sim_s_per_s": TARGET_THROUGHPUT,
                             "campaign_1000_after_compile_s": TARGET_1000_S,
                             "memory": f"bounded by the batch: peak RSS growth < "
                                       f"{MEM_GROWTH_OK:.0%} across campaign sizes"},
                 "load_start": _load()}
    t_all = time.perf_counter()
    print(f"{os.cpu_count()} cores, load {out['load_start']}; mission {MISSION} "
          f"({MISSION_S:g} s), {args.controller}, mass ±10 %", flush=True)
    print("1. batches in this process", flush=True)
    out["in_process"] = batches_in_process(args.controller, sizes, args.repeat)

    print(f"2. campaigns of {args.runs} runs, batch {args.batch}, each in a fresh process",
          flush=True)
    camps = []
    for w in workers:
        r = _campaign(args.controller, args.runs, w, args.batch, args.threads)
        camps.append(r)
        print(f"workers {w}: total {r['wall_s']:6.1f} s (setup {r['setup_s']:.1f} s, first "
              f"batch {r['first_batch_s']:.1f} s, worst runs again {r['worst_refly_s']:.1f} s),"
              f" {r['total_throughput']:5.0f} simulated s per s overall, "
              f"{r['steady_throughput']:5.0f} after compilation ({r['steady_batches']} "
              f"batches); cache +{r['cache_added']}; load {r['load_before'][0]:.2f} -> "
              f"{r['load_after'][0]:.2f}", flush=True)
    out["campaigns"] = camps

    print(f"3. memory: in-process campaigns of {mem_runs} runs, batch {args.batch}", flush=True)
    mem = []
    for n in mem_runs:
        r = _campaign(args.controller, n, 0, args.batch, args.threads)
        mem.append({k: r[k] for k in ("runs", "workers", "batch", "wall_s", "maxrss_self_mib",
                                      "rss_end_mib", "maxrss_children_mib", "load_before",
                                      "load_after", "cache_entries_added")})
        print(f"{n:>5} runs: peak RSS {r['maxrss_self_mib']:.0f} MiB (at the end "
              f"{r['rss_end_mib']:.0f} MiB), {r['wall_s']:.1f} s; load "
              f"{r['load_before'][0]:.2f} -> {r['load_after'][0]:.2f}", flush=True)
    growth = (mem[-1]["maxrss_self_mib"] - mem[0]["maxrss_self_mib"]) / mem[0]["maxrss_self_mib"]
    out["memory"] = {"campaigns": mem, "growth_fraction": growth,
                     "bounded": abs(growth) < MEM_GROWTH_OK}

    best = max(camps, key=lambda c: c["steady_throughput"]
               if c["steady_throughput"] == c["steady_throughput"] else -1.0)
    proj = FULL_RUNS * MISSION_S / best["steady_throughput"]  # nan if none had later batches
    out["campaign_1000"] = {"projected_s": proj, "from_workers": best["workers"],
                            "from_throughput": best["steady_throughput"], "measured": None}
    if args.full:
        fulls = ([int(w) for w in args.full_workers.split(",")] if args.full_workers
                 else [max(workers)])
        out["campaign_1000"]["measured_all"] = []
        for w in fulls:
            print(f"4. a {FULL_RUNS}-run campaign, workers {w}, batch {args.batch}", flush=True)
            r = _campaign(args.controller, FULL_RUNS, w, args.batch, args.threads)
            out["campaign_1000"]["measured"] = r
            out["campaign_1000"]["measured_all"].append(r)
            print(f"{FULL_RUNS} runs: total {r['wall_s']:.1f} s, flying {r['flying_s']:.1f} s "
                  f"(first batch {r['first_batch_s']:.1f} s), {r['steady_throughput']:.0f} "
                  f"simulated s per s after compilation", flush=True)
    out["load_end"] = _load()
    out["bench_wall_s"] = time.perf_counter() - t_all

    # the table: each figure beside its target
    rows = []
    for r in out["in_process"]:
        rows.append((f"in process, batch {r['batch']}: steady throughput [sim s/s]",
                     f"{r['throughput']:.0f}", f">= {TARGET_THROUGHPUT:.0f} (2 cores)",
                     _ok(r["throughput"] >= TARGET_THROUGHPUT)))
        rows.append((f"in process, batch {r['batch']}: compile [s]",
                     f"{r['compile_s']:.1f} ({'compiled' if r['compiled'] else 'cache'})",
                     "-", ""))
    for r in camps:
        rows.append((f"campaign {r['runs']} runs, workers {r['workers']}: total wall [s]",
                     f"{r['wall_s']:.1f}", "-", ""))
        rows.append((f"campaign {r['runs']} runs, workers {r['workers']}: after compile "
                     "[sim s/s]", f"{r['steady_throughput']:.0f}",
                     f">= {TARGET_THROUGHPUT:.0f} (2 cores)",
                     _ok(r["steady_throughput"] >= TARGET_THROUGHPUT)))
    for m in mem:
        rows.append((f"peak RSS, {m['runs']} runs, workers 0, batch {m['batch']} [MiB]",
                     f"{m['maxrss_self_mib']:.0f}", "independent of runs", ""))
    rows.append((f"peak RSS growth {mem[0]['runs']} -> {mem[-1]['runs']} runs",
                 f"{growth:+.1%}", f"< {MEM_GROWTH_OK:.0%}",
                 "bounded" if out["memory"]["bounded"] else "GROWS"))
    rows.append((f"{FULL_RUNS} runs after compilation [s], PROJECTED from the measured "
                 f"throughput (workers {best['workers']})", f"{proj:.1f}",
                 f"< {TARGET_1000_S:.0f}", _ok(proj < TARGET_1000_S) + " (projection)"))
    for r in out["campaign_1000"].get("measured_all", []):
        rows.append((f"{FULL_RUNS} runs, workers {r['workers']}: flying [s], measured "
                     "(includes the first batch's compile)", f"{r['flying_s']:.1f}",
                     f"< {TARGET_1000_S:.0f}", _ok(r["flying_s"] < TARGET_1000_S)))
        rows.append((f"{FULL_RUNS} runs, workers {r['workers']}: after compile [sim s/s], "
                     "measured", f"{r['steady_throughput']:.0f}",
                     f">= {TARGET_THROUGHPUT:.0f} (2 cores)",
                     _ok(r["steady_throughput"] >= TARGET_THROUGHPUT)))
        rows.append((f"{FULL_RUNS} runs, workers {r['workers']}: total wall [s], measured",
                     f"{r['wall_s']:.1f}", "-", ""))
    width = max(len(a) for a, *_ in rows)
    print()
    print(f"{'figure':<{width}}  {'measured':>18}  {'target':<22} verdict")
    for a, b, c, d in rows:
        print(f"{a:<{width}}  {b:>18}  {c:<22} {d}")
    print(f"load average: start {out['load_start']}, end {out['load_end']}; "
          f"{out['bench_wall_s']:.0f} s in all")
    keys = ("figure", "measured", "target", "verdict")
    out["table"] = [dict(zip(keys, r, strict=True)) for r in rows]
    if args.side_out:  # one side of --vs: the parent writes both
        Path(args.side_out).write_text(json.dumps(out))
        return
    write_results("bench_campaign", out)


def side_by_side(args: argparse.Namespace) -> None:
    """``--vs REV``: the bench (every section, the same arguments) on a worktree of ``REV``,
    then on this tree, back to back; both tables side by side; both results in the JSON."""
    argv, skip = [], False
    for a in sys.argv[1:]:  # the same arguments without --vs REV
        if skip or a.startswith("--vs="):
            skip = False
            continue
        skip = a == "--vs"
        if not skip:
            argv.append(a)
    sides = {}
    with worktree_src(args.vs) as base:
        for label, src in ((args.vs, base), ("this tree", ROOT / "src")):
            print(f"=== {label}: {src}", flush=True)
            with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
                path = Path(f.name)
            env = dict(os.environ, PYTHONPATH=str(src))
            subprocess.run([sys.executable, __file__, *argv, "--side-out", str(path)],
                           env=env, check=True)
            sides[label] = json.loads(path.read_text())
            path.unlink()
    (a, ra), (b, rb) = sides.items()
    mb = {r["figure"]: r for r in rb["table"]}
    width = max(len(r["figure"]) for r in ra["table"])
    print()
    print(f"{'figure':<{width}}  {a[:12]:>14}  {b:>14}  {'target':<22} verdict (this tree)")
    for r in ra["table"]:
        o = mb.get(r["figure"], {"measured": "-", "target": r["target"], "verdict": ""})
        print(f"{r['figure']:<{width}}  {r['measured']:>14}  {o['measured']:>14}  "
              f"{o['target']:<22} {o['verdict']}")
    write_results("bench_campaign", {"vs": args.vs, "baseline": ra, "this_tree": rb})


if __name__ == "__main__":
    main()
