"""The stages of the study, each from its inputs to its files: the library's main job.

``tandemarm reproduce`` (:mod:`tandemarm.reproduce`) schedules them and the command line
(:mod:`tandemarm.cli`) calls them one at a time; neither computes anything itself. Every
stage takes a :class:`~tandemarm.params.Params`, writes under the folder or file it is given
(:mod:`tandemarm.files`: strict JSON, atomic writes) and reports its progress and results,
line by line, to ``say`` (``print`` by default).

=================  =====================================================  ======================
stage              what                                                   files
=================  =====================================================  ======================
:func:`trims`      hover trims of :data:`REFERENCE_TRIMS`                 ``trim.json``
:func:`audit`      printed matrices, our model against eq. (19), the      ``audit.md``,
                   grey-box calibration, the vanes' authority (C6)        ``audit.json``
:func:`design`     structured H∞ inner loop (eqs 21–27) and outer PD on   ``controller_*.json``
                   eq. (19) or our hover Jacobian                         (+ margins, composite)
:func:`design_wbc` the whole-body controller and its sampled loop's       ``controller_wbc.json``
                   margins
:func:`scenarios`  figures, Parquet, metrics and the Markdown report of   ``scenarios/``
                   flown scenarios
:func:`identify`   closed-loop identification (eqs 18–20)                 ``identify/``
:func:`targets`    the whole-body controller's targets over seeds         ``targets/``
=================  =====================================================  ======================
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm import published
from tandemarm.control.composite import design_composite, design_inner
from tandemarm.control.plots import plot_margins
from tandemarm.control.wbc import design_wbc as _design_wbc
from tandemarm.files import write_json, write_text
from tandemarm.linearize import linearize_hover
from tandemarm.params import Params
from tandemarm.published import INPUT_NAMES
from tandemarm.sim.figures import write_figures
from tandemarm.sim.io import save_results
from tandemarm.sim.report import render_markdown
from tandemarm.sim.scenarios import SCENARIOS
from tandemarm.sim.targets import CORNERS, render_targets
from tandemarm.sim.wbc_analysis import linear_loop, margins
from tandemarm.trim import hover_trim, require_flyable

__all__ = ["DESIGN_MODELS", "REFERENCE_TRIMS", "Say", "audit", "design", "design_wbc",
           "format_trim", "identify", "scenarios", "targets", "trim_record", "trims"]

Say = Callable[[str], None]

REFERENCE_TRIMS = (  # (posture [deg], payload [kg]) reported by `reproduce`
    ((0.0, 90.0, 0.0), 0.0),
    ((0.0, 90.0, 0.0), 0.1),
    ((0.0, 90.0, 0.0), 0.5),
    ((0.0, 60.0, -30.0), 0.0),
    ((30.0, 90.0, -45.0), 0.1),
)

#: Plants :func:`design` synthesises on: eq. (19) as printed, our hover Jacobian, or ours
#: with the open parameters calibrated to eq. (19).
DESIGN_MODELS = ("published", "ours", "calibrated")


def _say(say: Say | None) -> Say:
    return say if say is not None else (lambda s: print(s, flush=True))


# ------------------------------------------------------------------------------ trim


def trim_record(tr: Any, params: Params) -> dict:
    """A hover trim (:class:`tandemarm.trim.Trim`) as a JSON-ready record, SI units (rotor
    speeds in rpm, angles in degrees, as named)."""
    rpm = tr.omega * 30 / math.pi
    return {
        "posture_deg": np.degrees(tr.x[12:15]).round(6).tolist(),
        "payload_kg": tr.payload,
        "u_b": dict(zip(INPUT_NAMES, tr.ub.tolist(), strict=True)),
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


def format_trim(rec: dict) -> str:
    """:func:`trim_record` as the console table of ``tandemarm trim``."""
    r, v, t = rec["rotor_speed_rpm"], rec["vane_deg"], rec["duct_thrust_N"]
    jt, u = rec["joint_holding_torque_Nm"], rec["u_b"]
    lines = [
        f"hover trim: posture {rec['posture_deg']} deg, payload {rec['payload_kg']:.3f} kg "
        f"(weight {rec['weight_N']:.2f} N)",
        f"  rotor speed [rpm]   front upper {r['front_upper']:8.1f}   front lower "
        f"{r['front_lower']:8.1f}",
        f"                      rear upper  {r['rear_upper']:8.1f}   rear lower  "
        f"{r['rear_lower']:8.1f}",
        f"  vanes [deg]         front {v['front']:+.3f}   rear {v['rear']:+.3f}",
        f"  duct thrust [N]     front {t['front']:.3f}   rear {t['rear']:.3f}",
        f"  attitude [deg]      roll {rec['roll_deg']:+.4f}   pitch {rec['pitch_deg']:+.4f}",
        f"  shaft power [W]     {rec['shaft_power_W']:.1f}",
        f"  joint torque [N m]  {jt[0]:+.4f} {jt[1]:+.4f} {jt[2]:+.4f}",
        f"  u_b                 alt {u['u_alt']:.6f} rol {u['u_rol']:+.6f} pit "
        f"{u['u_pit']:+.6f} yaw {u['u_yaw']:+.6f}",
        f"  residual            {rec['residual']:.2e} (max |acceleration|, "
        f"{rec['iterations']} Newton iterations)",
    ]
    lines += [f"  WARNING: beyond actuator limits: {m}" for m in rec["actuator_limits_exceeded"]]
    return "\n".join(lines)


def trims(params: Params, out: Path, *, say: Say | None = None) -> list[dict]:
    """Hover trims of :data:`REFERENCE_TRIMS` → ``out/trim.json``; returns the records."""
    say = _say(say)
    records = []
    t0 = time.perf_counter()
    for k, (q, m) in enumerate(REFERENCE_TRIMS, 1):
        say(f"[{k}/{len(REFERENCE_TRIMS)}] trim at posture {q} deg, payload {m} kg")
        rec = trim_record(hover_trim(params, np.radians(q), m), params)
        records.append(rec)
        say(format_trim(rec))
    path = write_json(Path(out) / "trim.json", records)
    say(f"wrote {path} ({time.perf_counter() - t0:.1f} s)")
    return records


# ------------------------------------------------------------------------------ audit


def audit(params: Params, out: Path, *, calibrate: bool = True, say: Say | None = None) -> str:
    """The audit of the printed model and controller and of our model against eq. (19) →
    ``out/audit.md``, ``out/audit.json``; returns the Markdown."""
    # lazy (heavy): python-control, SciPy's signal and optimize, kept off the CLI's start
    from tandemarm import audit as au
    from tandemarm import calibrate as cb

    say = _say(say)
    out = Path(out)
    say("[1/3] printed model and controller (eqs 19, 24, 28)")
    checks = au.printed_controller_checks()
    say("[2/3] our hover Jacobian against eq. (19)")
    comparison = cb.compare_with_published(params)
    cal = None
    if calibrate:
        say("[3/3] grey-box calibration (each step re-trims the nonlinear model; ~1 min)")
        cal = cb.calibrate(params, progress=lambda k, c: say(f"  evaluation {k}: cost {c:.4g}")
                           if k % 20 == 0 else None)
    say("roll authority of the vanes against the arm's moment (C6)")
    authority = au.roll_authority(params)
    md = au.render_markdown(checks, comparison, cal, authority)
    write_text(out / "audit.md", md)
    write_json(out / "audit.json", {
        "printed": checks, "comparison": comparison, "roll_authority": authority,
        "calibration": None if cal is None else {
            k: getattr(cal, k) for k in ("names", "initial", "fitted", "targets", "paper",
                                         "model_initial", "model_fitted", "cost_initial",
                                         "cost_fitted", "evaluations", "seconds", "at_bound")},
    })
    say(md)
    say(f"wrote {out / 'audit.md'} and {out / 'audit.json'}")
    return md


# ------------------------------------------------------------------------------ designs


def design(model: str, params: Params | None, out: Path, *, starts: int = 10, seed: int = 0,
           say: Say | None = None) -> dict:
    """Structured H∞ inner loop (eqs 21–27) and outer PD for ``model``
    (:data:`DESIGN_MODELS`) → ``out`` (JSON), ``out.margins.png`` and, for ``ours``,
    ``out.composite.json`` (the composite design the scenarios fly). ``params`` is unused
    for ``published``. Returns the summary written."""
    # lazy (heavy): the design tools (python-control, SciPy's signal: ~6 s of imports) load
    # with the stage that needs them, not with the command line
    from tandemarm.control.analysis import loop_margins
    from tandemarm.control.hinf import loop_transfer
    from tandemarm.control.pd import AXES, tune_pd

    say = _say(say)
    out = Path(out)
    if model not in DESIGN_MODELS:
        raise ValueError(f"model {model!r}: allowed {', '.join(DESIGN_MODELS)}")
    if model == "published":
        A, B = published.A, published.B
        source = "eq. (19) as printed"
    else:
        require_flyable(params)
        if model == "calibrated":
            from tandemarm.calibrate import calibrate  # lazy (heavy): scipy.optimize

            say("calibrating the open parameters to eq. (19) ...")
            params = calibrate(params).params
        say("trim and linearise the nonlinear model ...")
        m = linearize_hover(params)
        A, B = m.A, m.B
        source = f"tandemarm hover Jacobian ({model})"
    say(f"structured H-inf synthesis on {source}: {starts} starts")
    res = design_inner(A, B, n_starts=starts, seed=seed)
    # margins of the inner loop without ψ (left to the outer PD loop: its column of A is zero,
    # so it is a pure integrator outside the inner loop)
    keep = [i for i, n in enumerate(published.STATE_NAMES) if n != "psi"]
    L = loop_transfer(A[np.ix_(keep, keep)], B[keep], published.C[:, keep], res.Kb[:, keep],
                      res.Kf, input_names=published.INPUT_NAMES)
    mg = loop_margins(L, names=list(published.INPUT_NAMES))
    say("tuning the outer PD loop on x, y, z, psi (ITAE, overshoot and effort bounds) ...")
    outer = tune_pd(A, B, published.C, res.Kb, res.Kf)
    composite = None
    if model == "ours":  # cache it as the composite design the scenarios fly
        composite = design_composite(params, "ours", n_starts=starts, seed=seed,
                                     hinf=res, outer=outer)
    summary = {
        "outer_pd": {"axes": AXES, "kp": outer.kp, "kd": outer.kd, "tau_d_s": outer.tau_d,
                     "step": {a: vars(m) for a, m in outer.metrics.items()}},
        "model": model, "source": source, "A": A, "B": B, "Kb": res.Kb, "Kf": res.Kf,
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
    write_json(out, summary)
    if composite is not None:  # with the L1 loop: what `tandemarm reproduce` flies
        write_text(out.with_suffix(".composite.json"), composite.to_json())
    say(f"gamma = {res.gamma:.4f} (full-order bound {res.gamma_full:.4f}, ratio "
        f"{res.ratio:.4f}); {res.time_s:.1f} s")
    for k, v in res.norms.items():
        say(f"  {k:<28} {v:.4f}  {'met' if res.constraints_met[k] else 'NOT met'}")
    say("  margins at the plant input (loop at a time):")
    for c in mg.channels:
        say(f"    {c.name:<6} PM {c.pm_deg:6.1f} deg  GM +{c.gm_upper_db:.1f}/"
            f"{c.gm_lower_db:.1f} dB  disk alpha {c.disk_alpha:.3f} "
            f"(+-{c.disk_gm_db:.1f} dB, +-{c.disk_pm_deg:.1f} deg)")
    say("  outer PD (r_b = kp e - kd s/(tau s+1) p):")
    for i, a in enumerate(AXES):
        m = outer.metrics[a]
        say(f"    {a:<4} kp {outer.kp[i]:.3f} kd {outer.kd[i]:.3f}  rise {m.rise_time_s:.2f} s "
            f"settling {m.settling_time_s:.2f} s overshoot {m.overshoot_pct:.1f} %")
    fig = plot_margins(L, mg, out.with_suffix(".margins.png"),
                       f"inner loop at the plant input, {source} (cf. paper Fig. 14)")
    say(f"wrote {out} and {fig}")
    return summary


def design_wbc(params: Params, out: Path, *, both_models: bool = False,
               say: Say | None = None) -> dict:
    """tandemarm's whole-body controller and the stability margins of its sampled loop (the
    central-difference design model; with ``both_models`` the one-sided hover Jacobian too)
    → ``out`` (JSON); returns what was written."""
    say = _say(say)
    out = Path(out)
    require_flyable(params)  # an impossible trim stops here, not after minutes
    t0 = time.perf_counter()
    say("designing tandemarm's whole-body controller ...")
    des = _design_wbc(params, progress=lambda s: say(f"  {s}"))
    res: dict[str, Any] = {"design": json.loads(des.to_json()), "margins": []}
    for model in ("central", "jacobian") if both_models else ("central",):
        for mode in ("joint", "task"):
            say(f"margins of the sampled loop, {model} model, arm in {mode} mode ...")
            m = margins(linear_loop(params, des, mode=mode, model=model))
            res["margins"].append(m)
            say(f"  {'input':<7}{'disk GM (dB)':>13}{'disk PM (deg)':>14}{'PM (deg)':>10}"
                f"{'GM up/down (dB)':>18}")
            for name, ch in m["channels"].items():
                say(f"  {name:<7}{ch['disk_gm_db']:>13.2f}{ch['disk_pm_deg']:>14.1f}"
                    f"{ch['pm_deg']:>10.1f}{ch['gm_upper_db']:>9.1f}/{ch['gm_lower_db']:.1f}")
            mv = m["multiloop_vehicle"]
            say(f"  four vehicle inputs together: ±{mv['disk_gm_db']:.2f} dB, "
                f"±{mv['disk_pm_deg']:.1f}°; closed loop "
                f"{'stable' if m['closed_loop_stable'] else 'UNSTABLE'}")
    write_json(out, res, indent=1)
    say(f"wrote {out} ({time.perf_counter() - t0:.1f} s)")
    return res


# ------------------------------------------------------------------------------ flights


def scenarios(results: Mapping[str, Any], out: Path, *, say: Say | None = None) -> str:
    """Flown scenarios (``run_scenarios``' results) → ``out/``: figures, one Parquet and
    one metrics file per scenario, and ``scenarios.md``; returns the Markdown."""
    say = _say(say)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = write_figures(results, out / "figures")
    files = save_results(results, out)
    md = render_markdown(results, figs)
    write_text(out / "scenarios.md", md)
    say(md)
    say(f"wrote {len(files)} data files, {len(figs)} figures and {out / 'scenarios.md'}")
    return md


def identify(params: Params, out: Path, *, seed: int = 0, say: Say | None = None) -> Any:
    """Closed-loop frequency-domain identification on simulated flight tests (eqs 18–20)
    → ``out/``: ``identify.json``, three figures and the flight records; returns the
    :class:`~tandemarm.ident.pipeline.IdentificationResult`. Raises
    :class:`~tandemarm.ident.flight.FlightDeparted` if a flight leaves the hover envelope."""
    # lazy (heavy): the identification loads python-control and SciPy's signal
    from tandemarm.ident.pipeline import identify as _identify
    from tandemarm.ident.pipeline import write_summary
    from tandemarm.ident.plots import MAIN_PAIRS, plot_frequency_responses, plot_time_validation

    say = _say(say)
    out = Path(out)
    require_flyable(params)  # an impossible trim stops here, not after minutes
    t0 = time.perf_counter()
    res = _identify(params, seed=seed, out=out,
                    progress=lambda msg: say(f"[{time.perf_counter() - t0:6.1f} s] {msg}"))
    fit = res.fit
    nan = float("nan")
    say(f"\nidentified hover model ({fit.theta.size} parameters after stage 2; eq. 18 "
        f"cost per pair, fit range in rad/s)")
    say(f"  {'pair':<14}{'J':>9}{'J eq19 str.':>13}{'J Jacobian':>12}{'range':>16}")
    for pr in fit.pairs:
        j19 = res.fit_eq19.J_pairs.get(pr, nan) if res.fit_eq19 else nan
        jj = res.reference_costs["jacobian"]["J_pairs"].get(pr, nan)
        w = fit.pair_omega[pr]
        say(f"  {pr[0] + '/' + pr[1]:<14}{fit.J_pairs[pr]:>9.2f}{j19:>13.2f}{jj:>12.2f}"
            f"{f'{w.min():.2f}-{w.max():.1f}':>16}")
    j19 = res.fit_eq19.J_ave if res.fit_eq19 else nan
    say(f"  {'J_ave':<14}{fit.J_ave:>9.2f}{j19:>13.2f}"
        f"{res.reference_costs['jacobian']['J_ave']:>12.2f}   (guideline: J_ave < 100, "
        f"each pair < 200)")
    cr = fit.cramer_rao_percent
    worst = int(np.argmax(np.where(np.isfinite(cr), cr, -1.0)))
    say(f"  worst CR bound {cr[worst]:.1f} % ({fit.param_names[worst]}); largest "
        f"insensitivity {np.max(fit.insensitivity_percent):.1f} %")
    tic = res.validation["tic"].get("identified")
    if tic:
        say(f"  TIC (eq. 20) {tic['standard']:.4f} standard, {tic['printed_eq20']:.4f} as "
            f"printed (paper: 0.1596; < 0.25 is good)")
    say(f"\n  {'parameter':<16}{'identified':>11}{'CR':>9}{'Jacobian':>10}{'secant':>9}"
        f"{'eq. 19':>9}")
    for e in res.comparison["entries"]:
        say(f"  {e['name']:<16}{e['identified']:>11.4f}{e['cr']:>9.4f}{e['jacobian']:>10.4f}"
            f"{e['secant']:>9.4f}{e['eq19']:>9.4f}")
    figs = [plot_frequency_responses(res, out / "frf_velocities.png", MAIN_PAIRS[:3]),
            plot_frequency_responses(res, out / "frf_rates.png", MAIN_PAIRS[3:]),
            plot_time_validation(res, out / "time_validation.png")]
    path = write_summary(res, out / "identify.json")
    say(f"\nwrote {path}, {', '.join(str(f) for f in figs)} and the flight records under "
        f"{out / 'records'}/ ({time.perf_counter() - t0:.1f} s)")
    return res


def targets(params: Params, out: Path, seeds: Sequence[int], controllers: Sequence[str], *,
            names: Sequence[str], corners: bool = False, designs: Mapping[str, Any] | None = None,
            workers: int = 2, config: str | None = None, command: str = "",
            say: Say | None = None) -> dict:
    """The whole-body controller's targets over ``seeds`` (and, with ``corners``, every
    model-error corner), flown as campaigns (:mod:`tandemarm.campaign.targets`, their
    directories under ``out/campaigns/``: rerun, a killed run resumes) → ``out/targets.md``
    and ``targets.json``; ``command`` is the command line quoted in the Markdown. Returns
    :func:`tandemarm.campaign.targets.run_targets`' result."""
    from tandemarm.campaign.targets import run_targets  # lazy: Dask, only for campaigns

    say = _say(say)
    out = Path(out)
    require_flyable(params)  # an impossible trim stops here, not after minutes
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = run_targets(list(seeds), tuple(controllers), params, out, corners=corners,
                      names=list(names), designs=designs, workers=workers, config=config,
                      progress=lambda s: say(f"[{time.perf_counter() - t0:6.1f} s] {s}"))
    flown = ("every scenario" if list(names) == list(SCENARIOS)
             else f"scenarios {','.join(names)}")
    lines = [f"# Targets of the whole-body controller over seeds {_seed_text(seeds)}", "",
             f"`{command}`; {flown}, sensor noise on; {res['seconds']:.0f} s on "
             f"{os.cpu_count()} cores ({workers or 'no'} worker processes). Flown as "
             f"campaigns, one per mission (their rows: `campaigns/*/runs.parquet`); a "
             "mission with several runs (scenario 1's four steps, 4's three pushes) counts "
             "once in the lost runs.", ""]
    if res["errors"]:
        lines += [f"{res['errors']} run(s) could not be flown (the rows' `error` column) and "
                  "are left out of the figures.", ""]
    lines += render_targets(res["seeds"])
    if corners and res.get("corners"):
        lines += ["", "## Model errors (seed 0, the nominal design on each perturbed vehicle)",
                  "", "Every corner of " + ", ".join(f"{k} ±{100 * v:.0f} %"
                                                    for k, v in CORNERS.items())
                  + ": the worst corner of each target.", ""]
        vals = {c: [r["values"][c] for r in res["corners"]] for c in
                res["corners"][0]["values"]}
        lines += render_targets(vals, over="corner")
    md = "\n".join(lines) + "\n"
    write_text(out / "targets.md", md)
    write_json(out / "targets.json", res, indent=1)
    say(md)
    say(f"wrote {out / 'targets.md'} and {out / 'targets.json'}; the campaigns' rows in "
        f"{out / 'campaigns'}")
    return res


def _seed_text(seeds: Sequence[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}:{s[-1] + 1}"
    return ",".join(map(str, s))
