"""Benchmark of the structured static H∞ design of the inner loop (section 3.1, eqs. 19–28).

Designs ``K_b, K_f`` for the printed plant of eq. (19) with the default weights and
``--starts`` starts, compares the achieved objective with the full-order optimum, computes the
margins of the design, and examines the printed gains of eq. (28). Prints a summary and writes
``benchmarks/results/hinf.json``. Targets (issue 3): whole design under 30 s with at least 10
starts, γ_structured/γ_full ≤ 1.2. They are reported, never asserted.

    python benchmarks/bench_hinf.py [--starts 10] [--seed 0] [--max-iter 300]

BLAS is limited to one thread (set before NumPy loads) because the matrices are tiny (≤ 40×40)
and threading only adds overhead on them; pass ``--threads 0`` to keep the default.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from _common import limit_threads

limit_threads(sys.argv)

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

from tandemarm import published as pub  # noqa: E402
from tandemarm.control import hinf  # noqa: E402
from tandemarm.control.analysis import loop_margins  # noqa: E402
from tandemarm.control.composite import design_inner  # noqa: E402


def _c(z) -> list:
    """Complex array → JSON list of [re, im]."""
    return [[float(np.real(x)), float(np.imag(x))] for x in np.ravel(z)]


def _margins_json(m) -> dict:
    out = {"closed_loop_stable": m.closed_loop_stable,
           "multiloop_disk_alpha": m.multiloop_disk_alpha,
           "multiloop_disk_gm_db": m.multiloop_disk_gm_db,
           "multiloop_disk_pm_deg": m.multiloop_disk_pm_deg, "channels": {}}
    for c in m.channels:
        out["channels"][c.name] = {
            "gain_crossover_rad_s": c.gain_crossover_freqs.tolist(),
            "phase_margins_deg": c.phase_margins_deg.tolist(),
            "phase_crossover_rad_s": [float(x) for x in c.phase_crossover_freqs],
            "gain_margins_db": c.gain_margins_db.tolist(),
            "gm_upper_db": c.gm_upper_db, "gm_lower_db": c.gm_lower_db, "pm_deg": c.pm_deg,
            "disk_alpha": c.disk_alpha, "disk_gm_db": c.disk_gm_db,
            "disk_pm_deg": c.disk_pm_deg, "disk_omega_rad_s": c.disk_omega,
        }
    return out


def _print_margins(title: str, m) -> None:
    print(f"  {title}: closed loop stable = {m.closed_loop_stable}; multiloop disk "
          f"α = {m.multiloop_disk_alpha:.3f} (±{m.multiloop_disk_gm_db:.1f} dB, "
          f"±{m.multiloop_disk_pm_deg:.1f}°)")
    for c in m.channels:
        print(f"    {c.name:6s} PM {np.round(c.phase_margins_deg, 1)}° at "
              f"{np.round(c.gain_crossover_freqs, 2)} rad/s; GM {np.round(c.gain_margins_db, 1)}"
              f" dB at {np.round(c.phase_crossover_freqs, 2)} rad/s; disk α {c.disk_alpha:.3f}"
              f" (±{c.disk_gm_db:.1f} dB, ±{c.disk_pm_deg:.1f}°)")


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if np.isfinite(x) else str(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-iter", type=int, default=300)
    ap.add_argument("--threads", default="1", help="BLAS threads (0: library default)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "hinf.json"))
    args = ap.parse_args()

    keep = [i for i in range(9) if pub.STATE_NAMES[i] != "psi"]
    Ar, Br, Cr = pub.A[np.ix_(keep, keep)], pub.B[keep], pub.C[:, keep]
    Bf = hinf.paper_disturbance_matrix()
    weights = hinf.default_weights()

    # ---------------------------------------------------------------- the design
    t0 = time.perf_counter()
    r = design_inner(None, None, weights, n_starts=args.starts, seed=args.seed,
                                     max_iter=args.max_iter, hinfsyn_check=True)
    wall = time.perf_counter() - t0
    L = hinf.loop_transfer(Ar, Br, Cr, r.Kb[:, keep], r.Kf, input_names=pub.INPUT_NAMES)
    m = loop_margins(L)

    print(f"Structured static H∞ design, printed plant of eq. (19), {r.n_starts} starts")
    print(f"  synthesis {r.time_s:.2f} s, full-order bound {r.time_full_s:.2f} s, "
          f"total wall {wall:.2f} s ({r.n_evals} objective evaluations)")
    print(f"  γ_structured = {r.gamma:.6f}   γ_full (full information) = {r.gamma_full:.6f}   "
          f"ratio = {r.ratio:.4f}")
    print(f"  γ_structured on the regularized problem = {r.gamma_reg:.6f}; control.hinfsyn "
          f"(noise 1e-4, verified) = {r.gamma_hinfsyn:.6f}")
    print(f"  start objectives: {np.round(r.start_gammas, 4)}")
    for k, v in r.norms.items():
        print(f"  ‖{k}‖∞ = {v:.4f}  {'met' if r.constraints_met[k] else 'NOT met'}")
    print(f"  closed-loop poles: {np.round(r.poles, 3)} (ψ: pole at 0, closed by the outer PD)")
    print(f"  K_f =\n{np.array2string(r.Kf, precision=4, suppress_small=True)}")
    print(f"  K_b =\n{np.array2string(r.Kb, precision=4, suppress_small=True)}")
    _print_margins("margins at the plant input (loop at a time)", m)

    # ---------------------------------------------------------------- the printed gains
    printed = {}
    print("Printed gains of eq. (28) on the printed plant of eq. (19):")
    for variant in ("printed", "swap_columns_13", "swap_rows_13"):
        Kf = pub.kf_variant(variant)
        ev = pub.printed_inner_loop_eigenvalues(variant)
        entry = {"eigenvalues": _c(ev), "spectral_abscissa": float(ev.real.max()),
                 "stable": bool(ev.real.max() < 0)}
        print(f"  {variant:16s} eig(A − B K_b − B K_f C): max Re = {ev.real.max():+.4f}; "
              f"{np.round(ev, 4)}")
        if entry["stable"]:
            # the 9-state loop (ψ fed back by the printed K_b), with our weights
            norms9 = hinf.constraint_norms(pub.A, pub.B, pub.C, pub.KB, Kf, weights, Bf=Bf)
            # the same gains without their ψ column, on the 8-state model
            norms8 = hinf.constraint_norms(Ar, Br, Cr, pub.KB[:, keep], Kf, weights,
                                           Bf=Bf[keep])
            ev8 = np.linalg.eigvals(Ar - Br @ (pub.KB[:, keep] + Kf @ Cr))
            Lp = hinf.loop_transfer(pub.A, pub.B, pub.C, pub.KB, Kf,
                                    input_names=pub.INPUT_NAMES)
            mp = loop_margins(Lp)
            entry.update({"norms_default_weights_9state": norms9,
                          "norms_default_weights_without_psi": norms8,
                          "eigenvalues_without_psi_column": _c(ev8),
                          "margins": _margins_json(mp)})
            print(f"    with our weights (9 states): "
                  f"{ {k: round(v, 3) for k, v in norms9.items()} }")
            print(f"    without the ψ column (8 states): "
                  f"{ {k: round(v, 3) for k, v in norms8.items()} }, "
                  f"max Re eig = {ev8.real.max():+.4f}")
            _print_margins("margins", mp)
        printed[variant] = entry
    heave = pub.A[2, 2] / pub.B[2, 0]  # (A − B K_b)(w, w) = 0
    print(f"  heave cancellation: K_b(u_alt, w) printed {pub.KB[0, 2]:.4f}, designed "
          f"{r.Kb[0, 2]:.4f}; the value that cancels Z_w, A(3,3)/B(3,1) = {heave:.5f}")

    results = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "scipy": scipy.__version__, "control": control.__version__,
                    "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default")},
        "settings": {"n_starts": r.n_starts, "seed": args.seed, "max_iter": args.max_iter,
                     "objective": r.objective, "outer_states": ["psi"],
                     "weights": "tandemarm.control.hinf.default_weights()",
                     "max_pole_rad_s": 20.0, "min_decay": 1e-2, "reg": 1e-4},
        "design": {
            "time_synthesis_s": r.time_s, "time_full_order_s": r.time_full_s,
            "time_total_s": wall, "n_evals": r.n_evals,
            "gamma_structured": r.gamma, "gamma_full": r.gamma_full,
            "gamma_structured_regularized": r.gamma_reg, "gamma_hinfsyn": r.gamma_hinfsyn,
            "ratio": r.ratio, "start_gammas": list(r.start_gammas),
            "channel_norms": r.channel_norms, "norms": r.norms,
            "constraints_met": r.constraints_met, "poles": _c(r.poles),
            "max_pole_modulus": r.max_pole_modulus, "spectral_abscissa": r.spectral_abscissa,
            "Kb": r.Kb.tolist(), "Kf": r.Kf.tolist(), "margins": _margins_json(m),
            "verify_control_norm": {
                k: float(control.norm(getattr(weights, w) * hinf.closed_loop_channels(
                    Ar, Br, Cr, r.Kb[:, keep], r.Kf, Bf=Bf[keep])["T_" + k.split("_")[1]],
                    "inf", tol=1e-10)) for k, _, _, w in hinf.CONSTRAINTS},
        },
        "printed_eq28": printed,
        "heave_cancellation": {"printed_Kb_alt_w": float(pub.KB[0, 2]),
                               "designed_Kb_alt_w": float(r.Kb[0, 2]),
                               "A33_over_B31": float(heave)},
        "targets": {"time_total_s_max": 30.0, "n_starts_min": 10, "ratio_max": 1.2,
                    "time_met": bool(wall < 30.0), "ratio_met": bool(r.ratio <= 1.2)},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(_json_safe(results), indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
