"""Test files timed from empty caches, a baseline revision against the working tree.

    python benchmarks/bench_test_files.py --vs REV [--rounds 1] [FILE ...]

Each round runs ``pytest -q FILE ...`` once for ``REV`` (a temporary git worktree: its tests
and its ``src`` on ``PYTHONPATH``, the same virtual environment) and once for the working
tree, one after the other, each with an empty ``TANDEMARM_CACHE`` into which the user's
cached designs and trims are copied (what the tests compile is timed, not the H∞
designs). Default files: the ones that compile the most closed loops. Prints the wall
seconds and pytest's summary line per run and writes ``benchmarks/results/
bench_test_files.json``; nothing is asserted. The machine moves 2× within a session:
compare the columns of one run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, worktree_src, write_results

FILES = ("tests/test_xla_small_loop.py", "tests/test_arm.py", "tests/test_sim_outputs.py",
         "tests/test_closed_loop.py", "tests/test_campaign_targets.py")


def _run(repo: Path, files: list[str]) -> tuple[float, str]:
    cache = Path(tempfile.mkdtemp(prefix="tandemarm-tests-"))
    user = Path(os.environ.get("TANDEMARM_CACHE", Path.home() / ".cache/tandemarm/jax")).parent
    for sub in ("designs", "trims"):
        if (user / sub).is_dir():
            shutil.copytree(user / sub, cache / sub)
    env = dict(os.environ, PYTHONPATH=str(repo / "src"), TANDEMARM_CACHE=str(cache / "jax"))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        *files], cwd=repo, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    shutil.rmtree(cache, ignore_errors=True)
    lines = r.stdout.strip().splitlines()
    return wall, lines[-1] if lines else f"rc {r.returncode}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vs", required=True, help="baseline revision")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("files", nargs="*", default=list(FILES))
    args = ap.parse_args()
    out: dict = {"files": args.files, "baseline": args.vs, "runs": []}
    with worktree_src(args.vs) as src:
        base = src.parent
        for k in range(args.rounds):
            for label, repo in ((args.vs, base), ("now", ROOT)):
                wall, summary = _run(repo, args.files)
                print(f"round {k + 1}  {label:>10}: {wall:7.1f} s  ({summary})", flush=True)
                out["runs"].append({"round": k + 1, "side": label, "wall_s": wall,
                                    "summary": summary})
    write_results("bench_test_files", out)


if __name__ == "__main__":
    main()
