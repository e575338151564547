"""Where a campaign's CPU goes: CPU seconds per run of the driver and of each worker process.

    python benchmarks/campaign_cpu.py [--workers 2] [--runs 320] [--trim-threshold BYTES]

Flies ``--runs`` runs of scenario 2 (the BC, mass ±10 %, ``bench_campaign.spec``) with
``run_campaign`` on ``--workers`` local Dask workers (0: in this process), polls every
process's CPU times (``psutil``, every 0.5 s) and prints, between the second and the last
finished batch (the workers' compilations left out), each process's CPU seconds, their sum
per run [ms of one core] and the throughput [simulated s per s]. ``--trim-threshold BYTES``
exports ``MALLOC_TRIM_THRESHOLD_`` before the cluster starts (its workers inherit it): what
distributed's nanny set before ``campaign.runner.local_cluster`` left it out. Writes
``benchmarks/results/campaign_cpu.json``; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time

from _common import limit_threads, write_results

limit_threads(sys.argv)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=320)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--trim-threshold", type=int, default=None)
    ap.add_argument("--threads", default="1", help="BLAS threads")
    args = ap.parse_args()
    if args.trim_threshold is not None:
        os.environ["MALLOC_TRIM_THRESHOLD_"] = str(args.trim_threshold)
    import psutil
    from bench_campaign import MISSION_S, spec

    from tandemarm.campaign.runner import run_campaign
    from tandemarm.campaign.spec import parse_campaign

    me, hist, stop = psutil.Process(), [], threading.Event()
    t0 = time.perf_counter()

    def poll() -> None:
        while not stop.is_set():
            for p in [me, *me.children(recursive=True)]:
                try:
                    c = p.cpu_times()
                    hist.append((time.perf_counter() - t0, p.pid, c.user + c.system))
                except psutil.Error:
                    pass
            time.sleep(0.5)

    th = threading.Thread(target=poll, daemon=True)
    th.start()
    stamps: list[tuple[float, str]] = []
    with tempfile.TemporaryDirectory(prefix="campaign_cpu_") as tmp:
        run_campaign(parse_campaign(spec("bc", args.runs)), f"{tmp}/c", workers=args.workers,
                     batch_size=args.batch,
                     progress=lambda s: stamps.append((time.perf_counter() - t0, s)))
    stop.set()
    th.join()
    done = [(t, int(s.split("/")[0])) for t, s in stamps if "runs (" in s and s[0].isdigit()]
    (a, na), (b, nb) = done[1], done[-1]
    rows, total = [], 0.0
    for pid in sorted({p for _, p, _ in hist}):
        h = [(t, c) for t, p, c in hist if p == pid]
        ca = min(h, key=lambda v: abs(v[0] - a))[1]
        cb = min(h, key=lambda v: abs(v[0] - b))[1]
        role = "driver" if pid == me.pid else "worker/helper"
        rows.append({"pid": pid, "role": role, "cpu_s": cb - ca})
        total += cb - ca
        print(f"{role:14s} pid {pid}: {cb - ca:6.2f} s of CPU in the window")
    n = nb - na
    out = {"workers": args.workers, "runs": args.runs, "batch": args.batch,
           "trim_threshold": args.trim_threshold, "window_s": b - a, "window_runs": n,
           "cpu_ms_per_run": total / n * 1e3, "throughput": n * MISSION_S / (b - a),
           "processes": rows, "load": os.getloadavg()}
    print(f"window {b - a:.1f} s, {n} runs: {out['cpu_ms_per_run']:.1f} ms of CPU per run, "
          f"{out['throughput']:.0f} simulated s per s (MALLOC_TRIM_THRESHOLD_="
          f"{args.trim_threshold})")
    write_results("campaign_cpu", out)


if __name__ == "__main__":
    main()
