"""How far the inner-loop H∞ design moves when its plant moves by one unit in the last place.

    python benchmarks/design_sensitivity.py [--starts 10] [--seed 0] [--trials 3]

The structured static H∞ synthesis (``control.composite.design_inner``, eqs 21–27: a
nonsmooth, multi-start local optimisation) is fed our hover Jacobian (A, B) from
``linearize.linearize_hover``. This script designs on (A, B) twice (the same seed: is it
deterministic?), then on ``--trials`` copies of (A, B) with every nonzero entry moved by
one ulp up or down at random (``numpy.nextafter``; the size of the difference between two
exact forms of the same arithmetic, e.g. ``cos(atan2(v, w))`` and ``w/√(v² + w²)``, or
between two CPUs' libm), and prints for each: γ, the relative change of γ, the largest
change of K_b and K_f relative to their largest entry, and the largest change of any entry
relative to itself. Writes ``benchmarks/results/design_sensitivity.json``; nothing is
asserted. A change of the plant's code at the level of rounding therefore changes the design
and everything flown with it (why ``model.plant`` keeps the written trig for the hover
Jacobian; docs/simulation.md, "Speed").
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import limit_threads, write_results

limit_threads(sys.argv)

import numpy as np  # noqa: E402


def _ulp_moved(M: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    up = rng.random(M.shape) < 0.5
    out = np.where(up, np.nextafter(M, np.inf), np.nextafter(M, -np.inf))
    return np.where(M != 0.0, out, M)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--threads", default="1", help="BLAS threads")
    args = ap.parse_args()
    import tandemarm
    from tandemarm.control.composite import design_inner
    from tandemarm.linearize import linearize_hover

    lin = linearize_hover(tandemarm.load_params())
    A, B = np.asarray(lin.A, float), np.asarray(lin.B, float)
    rng = np.random.default_rng(1)
    cases = [("as computed", A, B), ("as computed, again", A, B)]
    cases += [(f"1 ulp moved, trial {k + 1}", _ulp_moved(A, rng), _ulp_moved(B, rng))
              for k in range(args.trials)]
    rows, ref = [], None
    for name, a, b in cases:
        t0 = time.perf_counter()
        r = design_inner(a, b, n_starts=args.starts, seed=args.seed)
        row = {"case": name, "seconds": time.perf_counter() - t0, "gamma": float(r.gamma),
               "Kb": np.asarray(r.Kb).tolist(), "Kf": np.asarray(r.Kf).tolist(),
               "plant_max_rel_change": float(np.max(np.abs(a - A) / np.where(A != 0, np.abs(A),
                                                                              1.0)))}
        if ref is None:
            ref = r
        else:
            dKb, dKf = np.abs(r.Kb - ref.Kb), np.abs(r.Kf - ref.Kf)
            big = max(np.max(np.abs(ref.Kb)), np.max(np.abs(ref.Kf)))
            entry = np.concatenate([(dKb / np.maximum(np.abs(ref.Kb), 1e-300)).ravel(),
                                    (dKf / np.maximum(np.abs(ref.Kf), 1e-300)).ravel()])
            row |= {"gamma_rel_change": abs(r.gamma - ref.gamma) / ref.gamma,
                    "Kb_change_of_largest": float(np.max(dKb) / big),
                    "Kf_change_of_largest": float(np.max(dKf) / big),
                    "largest_entry_rel_change": float(np.max(entry))}
        rows.append(row)
        extra = ("" if len(rows) == 1 else
                 f"; γ {row['gamma_rel_change']:.2e} rel., K_b {row['Kb_change_of_largest']:.2e},"
                 f" K_f {row['Kf_change_of_largest']:.2e} of the largest gain, an entry up to "
                 f"{row['largest_entry_rel_change']:.3g}× itself")
        print(f"{name:24s} γ = {row['gamma']:.9f} ({row['seconds']:.1f} s){extra}", flush=True)
    write_results("design_sensitivity", {"starts": args.starts, "seed": args.seed,
                                         "rows": rows})


if __name__ == "__main__":
    main()
