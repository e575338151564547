"""The ``tandemarm`` command line: subcommands mirror the pipeline.

Implemented so far: ``trim`` (hover trim of the nonlinear model), ``linearize`` (hover
Jacobians, eqs 16–17), ``audit`` (printed matrices, model against eq. 19) and ``reproduce``
(the project's main job so far: hover trims, the audit, and the controller designs).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _enable_cache() -> None:
    import jax

    cache = Path(os.environ.get("TANDEMARM_CACHE", Path.home() / ".cache" / "tandemarm" / "jax"))
    try:
        cache.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except OSError:  # read-only home: run without the persistent cache
        pass


def _posture(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise SystemExit(f"--posture: expected three angles in degrees, e.g. 0,90,0; got {text!r}"
                         ) from exc
    if len(vals) != 3:
        raise SystemExit(f"--posture: expected three angles in degrees, got {len(vals)}")
    return np.radians(vals)


def _trim_record(tr, params) -> dict:
    rpm = tr.omega * 30 / math.pi
    return {
        "posture_deg": np.degrees(tr.x[12:15]).round(6).tolist(),
        "payload_kg": tr.payload,
        "u_b": dict(zip(("u_alt", "u_rol", "u_pit", "u_yaw"), tr.ub.tolist(), strict=True)),
        "rotor_speed_rpm": dict(zip(("front_upper", "front_lower", "rear_upper", "rear_lower"),
                                    rpm.tolist(), strict=True)),
        "vane_deg": dict(zip(("front", "rear"), np.degrees(tr.delta).tolist(), strict=True)),
        "duct_thrust_N": dict(zip(("front", "rear"), tr.thrust.tolist(), strict=True)),
        "roll_deg": math.degrees(tr.x[3]),
        "pitch_deg": math.degrees(tr.x[4]),
        "shaft_power_W": tr.power,
        "joint_holding_torque_Nm": tr.joint_torque.tolist(),
        "weight_N": float((params.vehicle.mass + np.sum(params.arm.link_mass) + tr.payload)
                          * params.env.g),
        "residual": tr.residual,
        "iterations": tr.iterations,
        "actuator_limits_exceeded": list(tr.limits),
    }


def _print_trim(rec: dict) -> None:
    r = rec["rotor_speed_rpm"]
    print(f"hover trim: posture {rec['posture_deg']} deg, payload {rec['payload_kg']:.3f} kg "
          f"(weight {rec['weight_N']:.2f} N)")
    print(f"  rotor speed [rpm]   front upper {r['front_upper']:8.1f}   front lower "
          f"{r['front_lower']:8.1f}")
    print(f"                      rear upper  {r['rear_upper']:8.1f}   rear lower  "
          f"{r['rear_lower']:8.1f}")
    v = rec["vane_deg"]
    print(f"  vanes [deg]         front {v['front']:+.3f}   rear {v['rear']:+.3f}")
    t = rec["duct_thrust_N"]
    print(f"  duct thrust [N]     front {t['front']:.3f}   rear {t['rear']:.3f}")
    print(f"  attitude [deg]      roll {rec['roll_deg']:+.4f}   pitch {rec['pitch_deg']:+.4f}")
    print(f"  shaft power [W]     {rec['shaft_power_W']:.1f}")
    jt = rec["joint_holding_torque_Nm"]
    print(f"  joint torque [N m]  {jt[0]:+.4f} {jt[1]:+.4f} {jt[2]:+.4f}")
    u = rec["u_b"]
    print(f"  u_b                 alt {u['u_alt']:.6f} rol {u['u_rol']:+.6f} pit "
          f"{u['u_pit']:+.6f} yaw {u['u_yaw']:+.6f}")
    print(f"  residual            {rec['residual']:.2e} (max |acceleration|, "
          f"{rec['iterations']} Newton iterations)")
    for msg in rec["actuator_limits_exceeded"]:
        print(f"  WARNING: beyond actuator limits: {msg}")


def _cmd_trim(args: argparse.Namespace) -> int:
    from tandemarm.params import load_params
    from tandemarm.trim import hover_trim

    params = load_params(args.config)
    tr = hover_trim(params, _posture(args.posture), args.payload)
    rec = _trim_record(tr, params)
    if args.json:
        print(json.dumps(rec, indent=2))
    else:
        _print_trim(rec)
    return 0


def _fmt_matrix(M: np.ndarray, rows: tuple[str, ...], cols: tuple[str, ...]) -> str:
    head = " " * 8 + "".join(f"{c:>10}" for c in cols)
    lines = [head] + [f"{r:>8}" + "".join(f"{v:10.4f}" for v in row)
                      for r, row in zip(rows, M, strict=True)]
    return "\n".join(lines)


def _cmd_linearize(args: argparse.Namespace) -> int:
    from tandemarm.linearize import INPUT_NAMES, STATE_NAMES, linearize_hover
    from tandemarm.params import load_params

    params = load_params(args.config)
    m = linearize_hover(params, _posture(args.posture), args.payload)
    ev = m.eigenvalues
    ev = ev[np.lexsort((ev.imag, ev.real))]
    if args.json:
        print(json.dumps({"states": STATE_NAMES, "inputs": INPUT_NAMES, "A": m.A.tolist(),
                          "B": m.B.tolist(), "eigenvalues_real": ev.real.tolist(),
                          "eigenvalues_imag": ev.imag.tolist(),
                          "trim": _trim_record(m.trim, params)}, indent=2))
        return 0
    print(f"hover linearisation (eqs 16-17), posture {np.degrees(m.trim.x[12:15]).round(3)} deg, "
          f"payload {m.trim.payload:g} kg; x_b = [u v w p q r phi theta psi], SI units")
    print("A =")
    print(_fmt_matrix(m.A, STATE_NAMES, STATE_NAMES))
    print("B =")
    print(_fmt_matrix(m.B, STATE_NAMES, INPUT_NAMES))
    print("eigenvalues of A [1/s]:")
    for e in ev:
        print(f"  {e.real:+.5f} {e.imag:+.5f}j")
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from tandemarm.audit import printed_controller_checks, render_markdown, roll_authority
    from tandemarm.calibrate import calibrate, compare_with_published
    from tandemarm.params import load_params

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("[1/3] printed model and controller (eqs 19, 24, 28)", flush=True)
    checks = printed_controller_checks()
    params = load_params(args.config)
    print("[2/3] our hover Jacobian against eq. (19)", flush=True)
    comparison = compare_with_published(params)
    cal = None
    if not args.no_calibrate:
        print("[3/3] grey-box calibration (each step re-trims the nonlinear model; ~1 min)",
              flush=True)
        cal = calibrate(params, progress=lambda k, c: print(f"  evaluation {k}: cost {c:.4g}",
                                                             flush=True) if k % 20 == 0 else None)
    print("roll authority of the vanes against the arm's moment (C6)", flush=True)
    authority = roll_authority(params)
    md = render_markdown(checks, comparison, cal, authority)
    (out / "audit.md").write_text(md)
    (out / "audit.json").write_text(json.dumps(_jsonable({
        "printed": checks, "comparison": comparison, "roll_authority": authority,
        "calibration": None if cal is None else {
            k: getattr(cal, k) for k in ("names", "initial", "fitted", "targets", "paper",
                                         "model_initial", "model_fitted", "cost_initial",
                                         "cost_fitted", "evaluations", "seconds", "at_bound")},
    }), indent=2))
    print(md)
    print(f"wrote {out / 'audit.md'} and {out / 'audit.json'}")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    from tandemarm import published
    from tandemarm.control.analysis import loop_margins
    from tandemarm.control.hinf import loop_transfer, paper_disturbance_matrix, synthesize

    if args.model == "published":
        A, B = published.A, published.B
        source = "eq. (19) as printed"
    else:
        from tandemarm.linearize import linearize_hover
        from tandemarm.params import load_params

        params = load_params(args.config)
        from tandemarm.trim import require_flyable

        require_flyable(params)
        if args.model == "calibrated":
            from tandemarm.calibrate import calibrate

            print("calibrating the open parameters to eq. (19) ...", flush=True)
            params = calibrate(params).params
        print("trim and linearise the nonlinear model ...", flush=True)
        m = linearize_hover(params)
        A, B = m.A, m.B
        source = f"tandemarm hover Jacobian ({args.model})"
    print(f"structured H-inf synthesis on {source}: {args.starts} starts", flush=True)
    res = synthesize(A, B, published.C, n_starts=args.starts, seed=args.seed,
                     outer_states=("psi",), Bf=paper_disturbance_matrix(),
                     state_names=published.STATE_NAMES)
    # margins of the inner loop without ψ (left to the outer PD loop: its column of A is zero,
    # so it is a pure integrator outside the inner loop)
    keep = [i for i, n in enumerate(published.STATE_NAMES) if n != "psi"]
    L = loop_transfer(A[np.ix_(keep, keep)], B[keep], published.C[:, keep], res.Kb[:, keep],
                      res.Kf, input_names=published.INPUT_NAMES)
    mg = loop_margins(L, names=list(published.INPUT_NAMES))
    from tandemarm.control.pd import AXES, tune_pd

    print("tuning the outer PD loop on x, y, z, psi (ITAE, overshoot and effort bounds) ...",
          flush=True)
    outer = tune_pd(A, B, published.C, res.Kb, res.Kf)
    composite = None
    if args.model == "ours":  # cache it as the composite design the scenarios fly
        from tandemarm.control.composite import design_composite

        composite = design_composite(params, "ours", n_starts=args.starts, seed=args.seed,
                                     hinf=res, outer=outer)
    summary = {
        "outer_pd": {"axes": AXES, "kp": outer.kp, "kd": outer.kd, "tau_d_s": outer.tau_d,
                     "step": {a: vars(m) for a, m in outer.metrics.items()}},
        "model": args.model, "source": source, "A": A, "B": B, "Kb": res.Kb, "Kf": res.Kf,
        "gamma": res.gamma, "gamma_full_order": res.gamma_full, "ratio": res.ratio,
        "norms": res.norms, "constraints_met": res.constraints_met,
        "poles": res.poles, "time_s": res.time_s, "n_starts": res.n_starts,
        "margins": [{"channel": c.name, "pm_deg": c.pm_deg, "gm_upper_db": c.gm_upper_db,
                     "gm_lower_db": c.gm_lower_db, "disk_alpha": c.disk_alpha,
                     "disk_gm_db": c.disk_gm_db, "disk_pm_deg": c.disk_pm_deg}
                    for c in mg.channels],
        "multiloop_disk_alpha": mg.multiloop_disk_alpha,
        "closed_loop_stable": mg.closed_loop_stable,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(_jsonable(summary), indent=2))
    if composite is not None:  # with the L1 loop: what `tandemarm reproduce` flies
        out.with_suffix(".composite.json").write_text(composite.to_json())
    print(f"gamma = {res.gamma:.4f} (full-order bound {res.gamma_full:.4f}, ratio "
          f"{res.ratio:.4f}); {res.time_s:.1f} s")
    for k, v in res.norms.items():
        print(f"  {k:<28} {v:.4f}  {'met' if res.constraints_met[k] else 'NOT met'}")
    print("  margins at the plant input (loop at a time):")
    for c in mg.channels:
        print(f"    {c.name:<6} PM {c.pm_deg:6.1f} deg  GM +{c.gm_upper_db:.1f}/"
              f"{c.gm_lower_db:.1f} dB  disk alpha {c.disk_alpha:.3f} "
              f"(+-{c.disk_gm_db:.1f} dB, +-{c.disk_pm_deg:.1f} deg)")
    print("  outer PD (r_b = kp e - kd s/(tau s+1) p):")
    for i, a in enumerate(AXES):
        m = outer.metrics[a]
        print(f"    {a:<4} kp {outer.kp[i]:.3f} kd {outer.kd[i]:.3f}  rise {m.rise_time_s:.2f} s "
              f"settling {m.settling_time_s:.2f} s overshoot {m.overshoot_pct:.1f} %")
    from tandemarm.control.plots import plot_margins

    fig = plot_margins(L, mg, out.with_suffix(".margins.png"),
                       f"inner loop at the plant input, {source} (cf. paper Fig. 14)")
    print(f"wrote {out} and {fig}")
    return 0


def _cmd_design_wbc(args: argparse.Namespace) -> int:
    from tandemarm.control.wbc import design_wbc
    from tandemarm.params import load_params
    from tandemarm.sim.io import jsonable
    from tandemarm.sim.wbc_analysis import linear_loop, margins

    out = Path(args.out)  # not a folder: checked by the parser, before minutes of work
    params = load_params(args.config)
    from tandemarm.trim import require_flyable

    require_flyable(params)  # an impossible trim stops here, not after minutes
    t0 = time.perf_counter()
    print("designing tandemarm's whole-body controller ...", flush=True)
    des = design_wbc(params, progress=lambda s: print(f"  {s}", flush=True))
    out.parent.mkdir(parents=True, exist_ok=True)
    res = {"design": json.loads(des.to_json()), "margins": []}
    models = ("central", "jacobian") if args.both_models else ("central",)
    for model in models:
        for mode in ("joint", "task"):
            print(f"margins of the sampled loop, {model} model, arm in {mode} mode ...",
                  flush=True)
            m = margins(linear_loop(params, des, mode=mode, model=model))
            res["margins"].append(m)
            print(f"  {'input':<7}{'disk GM (dB)':>13}{'disk PM (deg)':>14}{'PM (deg)':>10}"
                  f"{'GM up/down (dB)':>18}")
            for name, ch in m["channels"].items():
                print(f"  {name:<7}{ch['disk_gm_db']:>13.2f}{ch['disk_pm_deg']:>14.1f}"
                      f"{ch['pm_deg']:>10.1f}{ch['gm_upper_db']:>9.1f}/{ch['gm_lower_db']:.1f}")
            mv = m["multiloop_vehicle"]
            print(f"  four vehicle inputs together: ±{mv['disk_gm_db']:.2f} dB, "
                  f"±{mv['disk_pm_deg']:.1f}°; closed loop "
                  f"{'stable' if m['closed_loop_stable'] else 'UNSTABLE'}")
    out.write_text(json.dumps(jsonable(res), indent=1))
    print(f"wrote {out} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from tandemarm import status
    from tandemarm.ident.pipeline import identify, write_summary
    from tandemarm.ident.plots import MAIN_PAIRS, plot_frequency_responses, plot_time_validation
    from tandemarm.params import load_params
    from tandemarm.sim.integrate import SimulationDiverged

    out = Path(args.out)
    params = load_params(args.config)
    from tandemarm.trim import require_flyable

    require_flyable(params)  # an impossible trim stops here, not after minutes
    t0 = time.perf_counter()
    try:
        res = identify(params, seed=args.seed, out=out,
                       progress=lambda msg: print(f"[{time.perf_counter() - t0:6.1f} s] {msg}",
                                                  flush=True))
    except SimulationDiverged as exc:  # a flight diverged or left the hover envelope
        print(f"tandemarm identify: {exc} (exit status {status.LOST})", file=sys.stderr)
        return status.LOST
    except ValueError as exc:
        print(f"tandemarm identify: error: {exc}", file=sys.stderr)
        return status.BAD_INPUT
    fit = res.fit
    print(f"\nidentified hover model ({fit.theta.size} parameters after stage 2; eq. 18 "
          f"cost per pair, fit range in rad/s)")
    print(f"  {'pair':<14}{'J':>9}{'J eq19 str.':>13}{'J Jacobian':>12}{'range':>16}")
    for pr in fit.pairs:
        j19 = res.fit_eq19.J_pairs.get(pr, float("nan")) if res.fit_eq19 else float("nan")
        jj = res.reference_costs["jacobian"]["J_pairs"].get(pr, float("nan"))
        w = fit.pair_omega[pr]
        print(f"  {pr[0] + '/' + pr[1]:<14}{fit.J_pairs[pr]:>9.2f}{j19:>13.2f}{jj:>12.2f}"
              f"{f'{w.min():.2f}-{w.max():.1f}':>16}")
    j19 = res.fit_eq19.J_ave if res.fit_eq19 else float("nan")
    print(f"  {'J_ave':<14}{fit.J_ave:>9.2f}{j19:>13.2f}"
          f"{res.reference_costs['jacobian']['J_ave']:>12.2f}   (guideline: J_ave < 100, "
          f"each pair < 200)")
    cr = fit.cramer_rao_percent
    worst = int(np.argmax(np.where(np.isfinite(cr), cr, -1.0)))
    print(f"  worst CR bound {cr[worst]:.1f} % ({fit.param_names[worst]}); largest "
          f"insensitivity {np.max(fit.insensitivity_percent):.1f} %")
    tic = res.validation["tic"].get("identified")
    if tic:
        print(f"  TIC (eq. 20) {tic['standard']:.4f} standard, {tic['printed_eq20']:.4f} as "
              f"printed (paper: 0.1596; < 0.25 is good)")
    print(f"\n  {'parameter':<16}{'identified':>11}{'CR':>9}{'Jacobian':>10}{'secant':>9}"
          f"{'eq. 19':>9}")
    for e in res.comparison["entries"]:
        print(f"  {e['name']:<16}{e['identified']:>11.4f}{e['cr']:>9.4f}{e['jacobian']:>10.4f}"
              f"{e['secant']:>9.4f}{e['eq19']:>9.4f}")
    figs = [plot_frequency_responses(res, out / "frf_velocities.png", MAIN_PAIRS[:3]),
            plot_frequency_responses(res, out / "frf_rates.png", MAIN_PAIRS[3:]),
            plot_time_validation(res, out / "time_validation.png")]
    path = write_summary(res, out / "identify.json")
    print(f"\nwrote {path}, {', '.join(str(f) for f in figs)} and the flight records under "
          f"{out / 'records'}/ ({time.perf_counter() - t0:.1f} s)")
    return 0


def _controllers(text: str, cmd: str) -> tuple[str, ...]:
    """``--controller``: registered names separated by commas, ``both`` (BC, AC) or ``all``."""
    from tandemarm.sim.controllers import names

    if text == "all":
        return names()
    if text == "both":
        return ("bc", "ac")
    out = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    bad = [c for c in out if c not in names()]
    if bad or not out:
        raise SystemExit(f"tandemarm {cmd}: --controller {text!r}: unknown {bad or 'none'}; "
                         f"allowed: {', '.join(names())} (comma-separated), both (bc,ac) or "
                         "all")
    return out


def _wbc_designs(args: argparse.Namespace, params, controllers, cmd: str) -> dict | None:
    """``--wbc-gain KEY=VALUE`` overrides: the whole-body controller designed with them."""
    items = getattr(args, "wbc_gain", None) or []
    if not items:
        return None
    from tandemarm.control.wbc import design_wbc, gains_with

    try:
        gains = gains_with(items)
    except ValueError as e:
        raise SystemExit(f"tandemarm {cmd}: --wbc-gain: {e}") from None
    if "wbc" not in controllers:
        raise SystemExit(f"tandemarm {cmd}: --wbc-gain needs the wbc controller "
                         f"(--controller {','.join(controllers)} has none)")
    return {"wbc": design_wbc(params, gains=gains)}


def _cmd_scenario(args: argparse.Namespace) -> int:
    from tandemarm.params import load_params
    from tandemarm.sim.scenarios import SCENARIOS, run_scenarios

    names = list(SCENARIOS) if "all" in args.names else args.names
    bad = [n for n in names if n not in SCENARIOS]
    if bad:
        raise SystemExit(f"tandemarm scenario: unknown scenario(s) {bad}; allowed "
                         f"{', '.join(SCENARIOS)} or all")
    controllers = _controllers(args.controller, "scenario")
    params = load_params(args.config)
    from tandemarm.trim import require_flyable

    require_flyable(params)  # an impossible trim stops here, not after minutes
    designs = _wbc_designs(args, params, controllers, "scenario")
    out = Path(args.out)
    t0 = time.perf_counter()
    results = run_scenarios(names, params, controllers=controllers, gains=args.gains,
                            designs=designs,
                            seed=args.seed, noise=args.noise, delay=args.delay, gust=args.gust,
                            sat_aware=not args.plain_l1,
                            progress=lambda s: print(f"  {s}", flush=True))
    print(f"simulated in {time.perf_counter() - t0:.1f} s; writing results", flush=True)
    _write_scenarios(results, out)
    return _lost_status("scenario", {n: r.metrics for n, r in results.items()})


def _lost_status(cmd: str, metrics: dict) -> int:
    """:data:`tandemarm.status.LOST` with the lost runs named on stderr, or OK."""
    from tandemarm import status
    from tandemarm.sim.metrics import describe_lost, lost_runs

    lost = lost_runs(metrics)
    if not lost:
        return status.OK
    runs = describe_lost(lost)
    print(f"tandemarm {cmd}: {len(lost)} run{'s' if len(lost) > 1 else ''} lost control "
          f"(results written; exit status {status.LOST}): {runs}", file=sys.stderr)
    return status.LOST


def _write_scenarios(results: dict, out: Path) -> None:
    from tandemarm.sim.figures import write_figures
    from tandemarm.sim.io import save_results
    from tandemarm.sim.report import render_markdown

    out.mkdir(parents=True, exist_ok=True)
    figs = write_figures(results, out / "figures")
    files = save_results(results, out)
    md = render_markdown(results, figs)
    (out / "scenarios.md").write_text(md)
    print(md)
    print(f"wrote {len(files)} data files, {len(figs)} figures and {out / 'scenarios.md'}")


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        if np.iscomplexobj(x):
            return {"real": x.real.tolist(), "imag": x.imag.tolist()}
        return x.tolist()
    if isinstance(x, complex | np.complexfloating):
        return {"real": float(np.real(x)), "imag": float(np.imag(x))}
    if isinstance(x, np.floating | np.integer | np.bool_):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


def _seeds(text: str) -> list[int]:
    """``--seeds``: ``A:B`` (A..B−1), ``A-B`` (A..B) or a comma list."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":"))
            out = list(range(a, b))
        elif "-" in text.strip("-"):
            a, b = (int(v) for v in text.split("-"))
            out = list(range(a, b + 1))
        else:
            out = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"tandemarm targets: --seeds {text!r}: expected A:B, A-B or a comma "
                         "list of non-negative integers") from None
    if not out or min(out) < 0:
        raise SystemExit(f"tandemarm targets: --seeds {text!r}: need at least one seed, all "
                         "non-negative")
    return out


def _cmd_targets(args: argparse.Namespace) -> int:
    from tandemarm.params import load_params
    from tandemarm.sim.io import jsonable
    from tandemarm.sim.targets import CORNERS, render_targets, run_targets

    seeds = _seeds(args.seeds)
    controllers = _controllers(args.controller, "targets")
    out = Path(args.out)  # not a file: checked by the parser
    from tandemarm.sim.scenarios import SCENARIOS

    names = list(SCENARIOS) if args.scenarios == "all" else [
        n.strip() for n in args.scenarios.split(",") if n.strip()]
    bad = [n for n in names if n not in SCENARIOS]
    if bad or not names:
        raise SystemExit(f"tandemarm targets: --scenarios {args.scenarios!r}: unknown "
                         f"{bad or 'none'}; allowed {', '.join(SCENARIOS)} (comma-separated) "
                         "or all")
    params = load_params(args.config)
    from tandemarm.trim import require_flyable

    require_flyable(params)  # an impossible trim stops here, not after minutes
    designs = _wbc_designs(args, params, controllers, "targets")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = run_targets(seeds, controllers, params, corners=args.robustness, names=names,
                      designs=designs,
                      progress=lambda s: print(f"[{time.perf_counter() - t0:6.1f} s] {s}",
                                               flush=True))
    lines = [f"# Targets of the whole-body controller over seeds {args.seeds}", "",
             f"`tandemarm targets --seeds {args.seeds} --controller {args.controller}"
             + (f" --scenarios {args.scenarios}" if args.scenarios != "all" else "")
             + "".join(f" --wbc-gain {g}" for g in (args.wbc_gain or []))
             + (" --robustness" if args.robustness else "") + "`; "
             + ("every scenario" if args.scenarios == "all" else f"scenarios {args.scenarios}")
             + f", sensor noise on; {res['seconds']:.0f} s on {os.cpu_count()} cores.", ""]
    lines += render_targets(res["seeds"])
    if args.robustness and res.get("corners"):
        lines += ["", "## Model errors (seed 0, the nominal design on each perturbed vehicle)",
                  "", "Every corner of " + ", ".join(f"{k} ±{100 * v:.0f} %"
                                                    for k, v in CORNERS.items())
                  + ": the worst corner of each target.", ""]
        vals = {c: [r["values"][c] for r in res["corners"]] for c in
                res["corners"][0]["values"]}
        lines += render_targets(vals, over="corner")
    md = "\n".join(lines) + "\n"
    (out / "targets.md").write_text(md)
    (out / "targets.json").write_text(json.dumps(jsonable(
        {k: v for k, v in res.items() if k != "metrics"}), indent=1))
    # every run's metrics, so the table can be re-derived without flying again
    (out / "targets_metrics.json").write_text(json.dumps(jsonable(res["metrics"])))
    print(md)
    print(f"wrote {out / 'targets.md'}, {out / 'targets.json'} and "
          f"{out / 'targets_metrics.json'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tandemarm.reproduce import reproduce

    if args.jobs is not None and args.jobs < 1:
        raise SystemExit(f"tandemarm reproduce: --jobs {args.jobs}: must be 1 or more")
    return reproduce(args.config, args.out, jobs=args.jobs)


def _seed_arg(text: str) -> int:
    """``--seed``: a non-negative integer (NumPy's generators refuse negative seeds)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}"
                                         ) from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {v}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more, got {v}")
    return v


def _out_dir(text: str) -> str:
    """``--out`` of a command that writes a folder: refused at once if it names a file."""
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file; give a directory")
    return text


def _out_file(text: str) -> str:
    """``--out`` of a command that writes one file: refused at once if it names a folder."""
    if Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name")
    return text


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tandemarm", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true",
                    help="show the full traceback of an error instead of its one line")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, helptext, fn in (
            ("trim", "hover trim of the nonlinear model", _cmd_trim),
            ("linearize", "hover Jacobians A, B (eqs 16-17) and eigenvalues", _cmd_linearize)):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
        p.add_argument("--posture", help="arm joint angles q1,q2,q3 in degrees (default 0,90,0)")
        p.add_argument("--payload", type=float, default=0.0, help="grasped mass [kg] (0..0.5)")
        p.add_argument("--json", action="store_true", help="print JSON instead of tables")
        p.set_defaults(fn=fn)
    p = sub.add_parser("audit", help="checks of the printed matrices, our model against "
                                     "eq. (19), grey-box calibration")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out/audit", type=_out_dir,
                   help="output directory (default: out/audit)")
    p.add_argument("--no-calibrate", action="store_true", help="skip the grey-box fit")
    p.set_defaults(fn=_cmd_audit)
    p = sub.add_parser("design", help="structured H-inf inner loop (eqs 21-27) for a model")
    p.add_argument("--model", choices=("published", "ours", "calibrated"), default="published",
                   help="plant: eq. (19) as printed, our hover Jacobian, or ours calibrated")
    p.add_argument("--config", help="TOML parameter file (for --model ours/calibrated)")
    p.add_argument("--starts", type=_positive_int, default=10, help="optimizer starts (default 10)")
    p.add_argument("--seed", type=_seed_arg, default=0)
    p.add_argument("--out", default="out/controller.json", type=_out_file,
                   help="controller file to write")
    p.set_defaults(fn=_cmd_design)
    p = sub.add_parser("design-wbc", help="tandemarm's whole-body controller: design and "
                                          "stability margins of the sampled loop")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--both-models", action="store_true",
                   help="margins on the one-sided hover Jacobian too (default: the "
                        "central-difference design model only)")
    p.add_argument("--out", default="out/controller_wbc.json", type=_out_file, help="file to write")
    p.set_defaults(fn=_cmd_design_wbc)
    p = sub.add_parser("reproduce", help="the main job: trims, audit, both designs and the "
                                         "section-4 scenarios, to files")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out", type=_out_dir, help="output directory (default: out/)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: one per core, at most 3; 1 runs every "
                        "stage in this process)")
    p.set_defaults(fn=_cmd_reproduce)
    p = sub.add_parser("identify", help="closed-loop frequency-domain identification of the "
                                        "hover model on simulated flight tests (eqs 18-20)")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--seed", type=_seed_arg, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--out", default="out/identify", type=_out_dir,
                   help="output directory (default: out/identify)")
    p.set_defaults(fn=_cmd_identify)
    p = sub.add_parser("scenario", help="closed-loop simulation of the paper's section 4 "
                                        "(scenarios 1, 2, 3.1-3.3)")
    p.add_argument("names", nargs="+", metavar="NAME",
                   help="scenario(s): 1, 2, 3.1, 3.2, 3.3 or all")
    p.add_argument("--controller", default="all",
                   help="controllers, comma-separated: bc (H-inf + PD), ac (+ L1), ac-rt (AC "
                        "with the PD retuned for the L1 filter), wbc (tandemarm's whole-body "
                        "controller); both = bc,ac; all (default)")
    p.add_argument("--gains", choices=("ours", "paper"), default="ours",
                   help="gains designed on our model (default) or the printed ones (eq. 28)")
    p.add_argument("--seed", type=_seed_arg, default=0, help="seed of random motions, gusts, noise")
    p.add_argument("--noise", action="store_true", help="add sensor noise (params.sensor)")
    p.add_argument("--delay", action="store_true",
                   help="add the sensor latency params.sensor.delay")
    p.add_argument("--plain-l1", action="store_true",
                   help="the AC's L1 predictor as printed (eqs 29-56), without the actuators' "
                        "clipping as a known input")
    p.add_argument("--gust", choices=("light", "moderate", "severe"), default="light",
                   help="Dryden severity in scenario 3.3 (default light)")
    p.add_argument("--wbc-gain", action="append", metavar="KEY=VALUE",
                   help="override a gain of the whole-body controller (control.wbc.WbcGains; "
                        "repeatable), e.g. heading_into_wind=true")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out/scenarios", type=_out_dir, help="output directory")
    p.set_defaults(fn=_cmd_scenario)
    p = sub.add_parser("targets", help="the whole-body controller's targets over seeds (and "
                                       "model errors), every scenario, sensor noise on")
    p.add_argument("--seeds", default="0:20", help="seeds: A:B (A..B-1), A-B or a list "
                                                   "(default 0:20)")
    p.add_argument("--controller", default="all",
                   help="controllers as for `tandemarm scenario` (default all)")
    p.add_argument("--robustness", action="store_true",
                   help="also fly the whole-body controller on every corner of mass, inertia "
                        "±10 %% and k_t, k_duct ±20 %% (seed 0)")
    p.add_argument("--scenarios", default="all",
                   help="scenarios to fly, comma-separated (default all)")
    p.add_argument("--wbc-gain", action="append", metavar="KEY=VALUE",
                   help="override a gain of the whole-body controller (control.wbc.WbcGains; "
                        "repeatable), e.g. heading_into_wind=true")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out/targets", type=_out_dir, help="output directory")
    p.set_defaults(fn=_cmd_targets)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tandemarm`` command."""
    args = _parser().parse_args(argv)
    _enable_cache()
    from tandemarm import status
    from tandemarm.control.arm import UnreachableError
    from tandemarm.params import ParameterError
    from tandemarm.sim.integrate import SimulationDiverged
    from tandemarm.trim import TrimError

    try:
        return args.fn(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"tandemarm {args.cmd}: interrupted (exit status {status.INTERRUPTED})",
              file=sys.stderr)
        return status.INTERRUPTED
    except SimulationDiverged as exc:
        if args.debug:
            raise
        print(f"tandemarm {args.cmd}: {exc} (exit status {status.LOST})", file=sys.stderr)
        return status.LOST
    except (ParameterError, TrimError, UnreachableError, ValueError, OSError) as exc:
        # one line for the user (the what, the field and the allowed range are in the
        # message); --debug shows where
        if args.debug:
            raise
        what = "" if isinstance(exc, ParameterError | TrimError | UnreachableError
                                ) else f"{type(exc).__name__}: "
        print(f"tandemarm {args.cmd}: error: {what}{exc}", file=sys.stderr)
        return status.BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
