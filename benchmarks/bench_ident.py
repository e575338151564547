"""Benchmark of the frequency-domain identification (section 2.4, eqs. 18–20) at the paper's size.

Truth: the printed hover model of eq. (19) (``A`` 9×9, ``B`` 9×4; ``tandemarm.published``).
Its ``A`` is unstable (eigenvalues 0.17 ± 0.76j and 0.91 ± 1.63j), so, as in the paper's
closed-loop identification, the simulated flight closes a stabilizing state feedback
``u_b = δ − K x`` (``K`` from LQR with ``Q = I``, ``R = I``), and the sweep ``δ`` enters one
input channel per record. The records keep the *actual* inputs ``u_b`` (correlated across the
channels by the feedback) and the outputs ``[u v w p q r]`` with white sensor noise; the
bare-airframe ``A, B`` are identified from them:

1. FRF: `tandemarm.ident.frf.estimate_frf` (5 windows, composite) on 100 log-spaced
   frequencies;
2. fit, stage 1: every non-zero entry of rows ``u … r`` of ``A`` (the gravity terms ±9.801 and
   the kinematic rows fixed) and of ``B`` free (24 parameters), started 40 % off the truth;
3. fit, stage 2 (CIFER practice): while a parameter is outside Tischler's guidelines, the one
   with the largest insensitivity (if any I% > 10), else the largest CR% (if any > 20), is fixed
   at zero and the rest refitted;
4. verification: TIC (eq. 20, standard and as printed) of the stage-2 model on a separate
   record excited by filtered square waves in all four channels. The identified bare airframe
   is unstable like the truth, so it is simulated inside the same known feedback ``K``, driven
   by the same ``δ``.

Prints a summary and writes ``benchmarks/results/ident.json``: wall times (simulation, FRF,
each fit), J per pair, J_total and J_ave, parameter errors against the Cramér–Rao bounds, TIC.
Figures are reported, never asserted.

    python benchmarks/bench_ident.py [--seed 0] [--duration 150] [--threads 1]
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

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.signal  # noqa: E402

from tandemarm import published as pub  # noqa: E402
from tandemarm.ident import (  # noqa: E402
    ModelStructure,
    chirp,
    estimate_frf,
    filtered_square_wave,
    fit_state_space,
    model_cost,
    validate_time_domain,
)

DT = 0.01  # s, 100 Hz logging
OUTPUTS = (0, 1, 2, 3, 4, 5)  # u v w p q r
NOISE = np.array([0.01, 0.01, 0.01, 0.003, 0.003, 0.003])  # m/s, rad/s (1σ)
AMPLITUDE = 0.1  # normalized input


def _closed_loop(A, B):
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(9), np.eye(4))
    K = B.T @ P
    return K, A - B @ K


def _simulate(Acl, B, K, C, d, t, rng):
    """Closed loop driven by δ = d: the actual inputs u = δ − Kx and noisy outputs."""
    _, _, x = scipy.signal.lsim((Acl, B, np.eye(9), np.zeros((9, 4))), d, t)
    u = d - x @ K.T
    y = x @ C.T + NOISE * rng.standard_normal((t.size, C.shape[0]))
    return u, y


def _finite(obj):
    """Replace non-finite floats (unidentifiable parameters: CR = inf) by None for JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=150.0, help="sweep length per channel (s)")
    ap.add_argument("--threads", default="1", help="BLAS threads (0: library default)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "ident.json"))
    args = ap.parse_args(argv)

    A, B = np.array(pub.A), np.array(pub.B)
    states, inputs = pub.STATE_NAMES, pub.INPUT_NAMES
    outputs = tuple(states[k] for k in OUTPUTS)
    C = np.eye(9)[list(OUTPUTS)]
    K, Acl = _closed_loop(A, B)
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    us, ys = [], []
    for ch in range(4):
        t, s = chirp(0.03, 3.0, args.duration, DT, amplitude=AMPLITUDE, n_dwell=1.0, pad=5.0)
        d = np.zeros((t.size, 4))
        d[:, ch] = s
        u, y = _simulate(Acl, B, K, C, d, t, rng)
        us.append(u)
        ys.append(y)
    t_sim = time.perf_counter() - t0

    omega = np.geomspace(0.3, 15.0, 100)
    t0 = time.perf_counter()
    frf = estimate_frf(us, ys, DT, omega, input_names=inputs, output_names=outputs)
    t_frf = time.perf_counter() - t0

    A_free = A != 0
    A_free[6:] = False  # kinematics
    A_free[0, 7] = A_free[1, 6] = False  # gravity, known
    B_free = B != 0
    start = np.random.default_rng(args.seed + 1)
    A0, B0 = A.copy(), B.copy()
    A0[A_free] *= start.uniform(0.6, 1.4, A_free.sum())
    B0[B_free] *= start.uniform(0.6, 1.4, B_free.sum())
    st1 = ModelStructure(A0, B0, C, A_free=A_free, B_free=B_free, state_names=states,
                         input_names=inputs, output_names=outputs)
    t0 = time.perf_counter()
    fit1 = fit_state_space(frf, st1)
    t_fit1 = time.perf_counter() - t0

    # stage 2 (CIFER practice): remove, one at a time, the parameter the data determine least
    # (largest insensitivity if any I% > 10, else largest CR% if any CR% > 20), fixing it at 0,
    # and refit, until every remaining parameter is within the guidelines
    fit2, removed, t_fit2 = fit1, [], 0.0
    while fit2.flagged():
        ip, cp = fit2.insensitivity_percent, fit2.cramer_rao_percent
        k = int(np.argmax(ip)) if ip.max() > 10.0 else int(np.argmax(cp))
        name = fit2.param_names[k]
        removed.append({"name": name, "estimate": float(fit2.theta[k]),
                        "insensitivity_percent": float(ip[k]), "cr_percent": float(cp[k])})
        s2 = fit2.structure
        Af, Bf = s2.A_free.copy(), s2.B_free.copy()
        A2, B2 = fit2.A.copy(), fit2.B.copy()
        mat, (row, col) = name[0], name[2:-1].split(",")
        r = states.index(row)
        if mat == "A":
            Af[r, states.index(col)], A2[r, states.index(col)] = False, 0.0
        else:
            Bf[r, inputs.index(col)], B2[r, inputs.index(col)] = False, 0.0
        st2 = ModelStructure(A2, B2, C, A_free=Af, B_free=Bf, state_names=states,
                             input_names=inputs, output_names=outputs)
        t0 = time.perf_counter()
        fit2 = fit_state_space(frf, st2)
        t_fit2 += time.perf_counter() - t0
        removed[-1]["J_ave_after"] = fit2.J_ave

    _, J_truth, J_truth_ave = model_cost(frf, (A, B, C, np.zeros((6, 4))))

    # verification on a different excitation: filtered square waves in all channels
    tv, s1 = filtered_square_wave(60.0, DT, 0.5, amplitude=AMPLITUDE, kind="multistep",
                                  pulse_width=3.0)
    dv = np.column_stack([s1] + [filtered_square_wave(60.0, DT, 0.5, amplitude=AMPLITUDE,
                                                      kind="random", seed=args.seed + k)[1]
                                 for k in range(3)])
    uv, yv = _simulate(Acl, B, K, C, dv, tv, rng)
    # the bare airframe is unstable, so an open-loop simulation with the recorded u diverges
    # from any initial error: verify the identified A, B inside the same (known) feedback loop,
    # driven by the same δ, and compare the outputs
    zero = np.zeros((6, 4))
    val = validate_time_domain((fit2.A - fit2.B @ K, fit2.B, C, zero), tv, dv, yv,
                               output_names=outputs)
    val_printed = validate_time_domain((fit2.A - fit2.B @ K, fit2.B, C, zero), tv, dv, yv,
                                       output_names=outputs, definition="printed")
    val_truth = validate_time_domain((Acl, B, C, zero), tv, dv, yv, output_names=outputs)
    del uv

    def params(fit):
        truth = np.concatenate([A[fit.structure.A_free], B[fit.structure.B_free]])
        rows = []
        for k, name in enumerate(fit.param_names):
            rows.append({
                "name": name, "truth": float(truth[k]), "estimate": float(fit.theta[k]),
                "cr": float(fit.cramer_rao[k]), "cr_percent": float(fit.cramer_rao_percent[k]),
                "insensitivity_percent": float(fit.insensitivity_percent[k]),
                "error_over_cr": float((fit.theta[k] - truth[k]) / fit.cramer_rao[k]),
            })
        return rows

    def fit_json(fit, wall):
        return {
            "wall_s": wall, "n_params": int(fit.theta.size), "nfev": fit.nfev,
            "success": fit.success, "J_pairs": {f"{o}/{i}": v for (o, i), v in
                                                fit.J_pairs.items()},
            "J_total": fit.J_total, "J_ave": fit.J_ave,
            "fisher_well_conditioned": fit.fisher_well_conditioned,
            "flagged": list(fit.flagged()), "params": params(fit),
        }

    pr2 = params(fit2)
    out = {
        "benchmark": "ident",
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "scipy": scipy.__version__, "cpu_count": os.cpu_count(),
                    "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")},
        "setup": {"seed": args.seed, "dt_s": DT, "sweep_s": args.duration, "records": 4,
                  "samples_per_record": int(us[0].shape[0]), "outputs": list(outputs),
                  "noise_1sigma": NOISE.tolist(), "n_frequencies": int(omega.size),
                  "windows_s": list(frf.windows),
                  "closed_loop_max_real_eig": float(np.linalg.eigvals(Acl).real.max())},
        "wall_s": {"simulate": t_sim, "frf": t_frf, "fit_stage1": t_fit1, "fit_stage2": t_fit2,
                   "frf_plus_fits": t_frf + t_fit1 + t_fit2},
        "stage1": fit_json(fit1, t_fit1),
        "stage2": {**fit_json(fit2, t_fit2), "removed_in_order": removed},
        "truth_cost": {"J_total": J_truth, "J_ave": J_truth_ave},
        "stage2_max_abs_error_over_cr": max(abs(p["error_over_cr"]) for p in pr2),
        "tic": {"standard": val.tic, "printed_eq20": val_printed.tic,
                "truth_standard": val_truth.tic, "per_output": val.tic_per_output},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(_finite(out), indent=2, allow_nan=False))

    print(f"records: 4 × {us[0].shape[0]} samples at {1 / DT:.0f} Hz, windows "
          f"{', '.join(f'{w:.1f}' for w in frf.windows)} s")
    print(f"wall: simulate {t_sim:.2f} s, FRF {t_frf:.2f} s, fit stage 1 {t_fit1:.2f} s "
          f"({fit1.nfev} evals), stage 2 {t_fit2:.2f} s")
    print(f"stage 1: {fit1.theta.size} parameters, J_ave {fit1.J_ave:.2f}, flagged: "
          f"{', '.join(fit1.flagged()) or 'none'}")
    print("removed: " + ", ".join(f"{r['name']} (I% {r['insensitivity_percent']:.0f}, "
                                  f"CR% {r['cr_percent']:.0f}) -> J_ave {r['J_ave_after']:.2f}"
                                  for r in removed))
    print("stage 2:")
    print(fit2.table())
    print(f"truth on the same points: J_total {J_truth:.2f}, J_ave {J_truth_ave:.2f}")
    print(f"stage 2 max |error|/CR = {out['stage2_max_abs_error_over_cr']:.2f}")
    print(f"TIC (standard) {val.tic:.4f}, as printed in eq. (20) {val_printed.tic:.4f}, "
          f"truth {val_truth.tic:.4f}")
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
