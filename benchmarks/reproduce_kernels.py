"""How far ``tandemarm reproduce``'s numbers move with the BLAS kernels and the vector ISA.

    python benchmarks/reproduce_kernels.py [--sides pinned,auto,avx2] [--keep DIR]

Runs ``tandemarm reproduce`` once per side, each in a fresh process with its own empty
compilation and design caches (``TANDEMARM_CACHE`` in a temporary folder), so every side
designs every controller itself, as a fresh machine does:

* ``pinned``: OpenBLAS on the kernels tandemarm pins (``OPENBLAS_CORETYPE=Haswell``,
  :mod:`tandemarm.blas`): what every x86-64 Linux machine with AVX2 and FMA runs by default;
* ``auto``: OpenBLAS's own pick for this CPU (``OPENBLAS_CORETYPE`` empty: what a machine
  gives without the pin; on an AVX-512 CPU, its SkylakeX kernels);
* ``avx2``: the pinned kernels with XLA's code limited to AVX2 (``--xla_cpu_max_isa=AVX2``):
  what a CPU without AVX-512 compiles;
* any other name ``CORE`` (e.g. ``Sandybridge``): ``OPENBLAS_CORETYPE=CORE``.

Every other side is compared with the first (``python -m tandemarm.compare --atol 2e-10``,
figures ignored): the files equal and different, and per scenario, run and controller the
headline figure (the gripper's largest error where the run has one, else the largest RMSE of
x, y, z) on both sides with its relative change, and whether it lost control. Writes
``benchmarks/results/reproduce_kernels.json``; nothing is asserted. Each side takes about
2–3 minutes on the 2-core machine.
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

SCENARIOS = ("1", "2", "3.1", "3.2", "3.3", "4")


def _env(side: str, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "XLA_FLAGS")}
    env["TANDEMARM_CACHE"] = str(cache)
    if side == "pinned":
        env["OPENBLAS_CORETYPE"] = "Haswell"
    elif side == "auto":
        env["OPENBLAS_CORETYPE"] = ""  # OpenBLAS's own pick; tandemarm leaves a set one alone
    elif side == "avx2":
        env["OPENBLAS_CORETYPE"] = "Haswell"
        env["XLA_FLAGS"] = "--xla_cpu_max_isa=AVX2"
    else:
        env["OPENBLAS_CORETYPE"] = side
    return env


def _reproduce(side: str, root: Path) -> dict:
    out = root / side / "out"
    exe = Path(sys.executable).with_name("tandemarm")
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), "reproduce", "--out", str(out)],
                          env=_env(side, root / side / "cache" / "jax"), capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 3):  # 3: a run lost control, everything written
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f"reproduce ({side}) failed with {proc.returncode}")
    man = json.loads((out / "manifest.json").read_text())
    return {"side": side, "out": str(out), "exit": proc.returncode, "wall_s": wall,
            "blas": man.get("blas"), "lost": man.get("lost_control")}


def _headline(m: dict) -> tuple[str, float]:
    if "ee_error" in m:
        return "gripper max [m]", float(m["ee_error"]["max_norm_m"])
    return "max RMSE x,y,z [m]", max(float(m["rmse"][k]) for k in "xyz")


def _figures(a: Path, b: Path) -> list[dict]:
    rows = []
    for sc in SCENARIOS:
        ma = json.loads((a / "scenarios" / f"metrics_{sc}.json").read_text())
        mb = json.loads((b / "scenarios" / f"metrics_{sc}.json").read_text())
        for run, per in ma["runs"].items():
            for c, m in per.items():
                name, va = _headline(m)
                _, vb = _headline(mb["runs"][run][c])
                rows.append({"scenario": sc, "run": run, "controller": c, "figure": name,
                             "first": va, "other": vb,
                             "rel_change": abs(vb - va) / abs(va) if va else 0.0,
                             "lost": [bool(m["limits"]["lost_control"]),
                                      bool(mb["runs"][run][c]["limits"]["lost_control"])]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sides", default="pinned,auto,avx2")
    ap.add_argument("--keep", default=None, help="keep the outputs under this folder")
    args = ap.parse_args()
    sides = [s.strip() for s in args.sides.split(",") if s.strip()]
    with tempfile.TemporaryDirectory(prefix="reproduce_kernels_") as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        runs = []
        for side in sides:
            print(f"tandemarm reproduce, side {side} (empty caches) ...", flush=True)
            r = _reproduce(side, root)
            runs.append(r)
            print(f"  {r['wall_s']:.0f} s, exit {r['exit']}, BLAS {r['blas']}", flush=True)
        first = Path(runs[0]["out"])
        comparisons = []
        for r in runs[1:]:
            proc = subprocess.run([sys.executable, "-m", "tandemarm.compare", str(first),
                                   r["out"], "--atol", "2e-10", "--ignore", "scenarios/figures/*",
                                   "--ignore", "*.png"], capture_output=True, text=True)
            head = [ln for ln in proc.stdout.splitlines() if ln.startswith("  ")][:4]
            diff = [ln.split(":")[1].split("(")[0].strip() for ln in proc.stdout.splitlines()
                    if ln.startswith("DIFFERENT:")]
            rows = _figures(first, Path(r["out"]))
            comparisons.append({"side": r["side"], "equal": proc.returncode == 0,
                                "summary": head, "different_files": diff, "figures": rows})
            print(f"\n{runs[0]['side']} against {r['side']}: "
                  f"{'EQUAL' if proc.returncode == 0 else 'DIFFERENT'}")
            for ln in head:
                print(ln)
            if proc.returncode != 0:
                print(f"{'scenario':8} {'run':14} {'ctrl':6} {'figure':19} "
                      f"{runs[0]['side']:>10} {r['side']:>10} {'change':>8}  lost")
                for x in rows:
                    print(f"{x['scenario']:8} {x['run']:14} {x['controller']:6} "
                          f"{x['figure']:19} {x['first']:10.4f} {x['other']:10.4f} "
                          f"{100 * x['rel_change']:7.1f}%  {x['lost'][0]!s:5} {x['lost'][1]!s:5}")
    write_results("reproduce_kernels", {"sides": runs, "comparisons": comparisons})


if __name__ == "__main__":
    main()
