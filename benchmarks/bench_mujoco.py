"""Our plant's RK4 step against MuJoCo's RK4 on the same multibody (issue 16), in one process.

    pip install -e ".[bench]"        # mujoco
    python benchmarks/bench_mujoco.py [--rounds 3] [--threads 1]

First checks that MuJoCo's twin (``_mujoco.py``: the vehicle as a free body, the arm's D-H
links as hinged bodies, built from our parameters) is our multibody: the mass matrix and the
forward dynamics at 20 random joint angles, rates and applied forces agree to 1e-9
relative (it refuses to time a twin that does not). Then, ``--rounds`` times in turn, with
10 ms steps:

* ours with aerodynamics (BEMT ducted fans, vanes, fuselage drag; the full plant), a
  single trajectory through ``simulate`` and 256 vmapped trajectories through ``integrate``;
* ours without aerodynamics (the multibody alone, a held generalised force), the same two;
* MuJoCo's RK4 on the twin without aerodynamics, a single trajectory and 256 by
  ``mujoco.rollout`` on all cores (its C loop), and the single one stepped from Python.

Prints the median of the rounds per row (µs per trajectory-step) and the ratios ours /
MuJoCo (issue 16's target: our plant with aerodynamics below 1); writes
``benchmarks/results/bench_mujoco.json``. Nothing is asserted beyond the twin check.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

from _common import limit_threads, plant_rk4, write_results

limit_threads(sys.argv)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", default="1", help="BLAS threads (XLA's are its own)")
    args = ap.parse_args()
    try:
        import _mujoco
        import mujoco
    except ImportError:
        sys.exit("bench_mujoco: mujoco is not installed; pip install -e '.[bench]'")
    import jax

    import tandemarm  # noqa: F401  (x64, the XLA option)
    from tandemarm.params import load_params

    p = load_params()
    try:
        err = _mujoco.check_twin(p)
    except RuntimeError as e:
        sys.exit(f"bench_mujoco: {e}")
    print(f"MuJoCo {mujoco.__version__} twin = our multibody to {err:.1e} (relative; "
          f"mass matrix and ν̇ at 20 random states)")
    rows: dict[str, list[float]] = {}
    for r in range(args.rounds):
        got = {**plant_rk4(), **plant_rk4(multibody_only=True),
               **_mujoco.time_rk4(p, threads=os.cpu_count() or 1)}
        for k, v in got.items():
            if isinstance(v, float):
                rows.setdefault(k, []).append(v)
        print(f"  round {r + 1}/{args.rounds} done", flush=True)
    med = {k: statistics.median(v) for k, v in rows.items()}
    labels = {
        "plant_rk4_single_us": "ours, plant with aerodynamics, single (simulate)",
        "plant_rk4_batch256_us_per_traj": "ours, plant with aerodynamics, simulate_batch 256",
        "plant_rk4_vmap256_us_per_traj": "ours, plant with aerodynamics, vmap 256",
        "multibody_rk4_single_us": "ours, multibody only, single",
        "multibody_rk4_batch256_us_per_traj": "ours, multibody only, vmap 256",
        "mujoco_rk4_single_us": "MuJoCo, multibody only, single (rollout)",
        "mujoco_rk4_batch256_us_per_traj": f"MuJoCo, multibody only, rollout 256 "
                                           f"({os.cpu_count()} threads)",
        "mujoco_rk4_single_python_loop_us": "MuJoCo, single, mj_step from Python",
    }
    print(f"\nRK4 step of 10 ms, µs per trajectory-step, median of {args.rounds} rounds "
          f"({os.cpu_count()} cores, jax {jax.__version__}, mujoco {mujoco.__version__})")
    for k, label in labels.items():
        print(f"  {label:52s} {med[k]:8.2f}   (rounds: "
              + ", ".join(f"{v:.2f}" for v in rows[k]) + ")")
    ratios = {
        "plant_single_per_mujoco": med["plant_rk4_single_us"] / med["mujoco_rk4_single_us"],
        "plant_batch256_per_mujoco": (med["plant_rk4_batch256_us_per_traj"]
                                      / med["mujoco_rk4_batch256_us_per_traj"]),
        "multibody_single_per_mujoco": (med["multibody_rk4_single_us"]
                                        / med["mujoco_rk4_single_us"]),
        "multibody_batch256_per_mujoco": (med["multibody_rk4_batch256_us_per_traj"]
                                          / med["mujoco_rk4_batch256_us_per_traj"]),
    }
    print("ours / MuJoCo (target for the plant: below 1): "
          + "; ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    write_results("bench_mujoco", {"twin_rel_error": err, "rounds": rows, "median_us": med,
                                   "ratios": ratios})


if __name__ == "__main__":
    main()
