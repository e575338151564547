"""A Markdown summary of the simulation study (paper section 4) beside the paper's claims.

:func:`render_markdown` turns ``run_scenarios`` results into one Markdown document:

* the runs that diverged (:func:`tandemarm.sim.figures.divergence_time`, or the metrics'
  ``lost_control_at_s``: outside :data:`tandemarm.sim.envelope.LOST_CONTROL`), flagged
  wherever their numbers appear;
* Table 3 (scenario 2): RMSE of x, y, z [m] and ψ [deg], ours and the paper's, the AC/BC
  ratios and the paper's claim that the adaptive loop reduces the lateral error by more than
  40 %;
* scenario 1: the 5 % response time, overshoot and steady-state error of each step against
  the paper's response times (BC about 4 s longitudinal and lateral, 3 s altitude, 2.5 s
  yaw; AC 2.5 s longitudinal, 2 s lateral, the others close to BC);
* scenarios 3.1–3.3: the gripper error (RMS and maximum per axis, the maximum and RMS of
  its norm) against the paper's ±0.01 m (nominal) and 0.02 m (100 g object);
* the actuator limits hit per run;
* the figure files.

The numbers come from each result's ``metrics`` (:func:`tandemarm.sim.metrics.
scenario_metrics`); a result without them gets them computed from its trajectories.
Lengths are given in m with 4 decimals (the paper's precision), angles in deg, times in s
with 2 decimals; values of 10⁴ or more in scientific notation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tandemarm.params import load_params
from tandemarm.published import PAPER_CLAIMS
from tandemarm.sim.controllers import CONTROLLERS
from tandemarm.sim.envelope import LOST_CONTROL
from tandemarm.sim.figures import divergence_time, figure_names
from tandemarm.sim.metrics import get_nested, scenario_metrics
from tandemarm.sim.scenarios import STEPS
from tandemarm.sim.targets import render_targets, target_values

__all__ = ["PAPER_LATERAL_REDUCTION", "fmt", "render_markdown", "run_status"]

#: The paper's claim on Table 3: the adaptive loop reduces the lateral (y) RMSE by more
#: than this fraction.
PAPER_LATERAL_REDUCTION = 0.40



class _Names:
    """Controller name → its short label (the registry's, :mod:`tandemarm.sim.controllers`)."""

    def __getitem__(self, c: str) -> str:
        return CONTROLLERS[c].label if c in CONTROLLERS else c

    def get(self, c: str, default: str | None = None) -> str:
        return self[c]


_NAME = _Names()
_AXIS_TEXT = {"x": "x (longitudinal)", "y": "y (lateral)", "z": "z (altitude)",
              "psi": "ψ (yaw)"}
_T3_COLS = (("x", "x (m)"), ("y", "y (m)"), ("z", "z (m)"), ("psi_deg", "ψ (deg)"))


def fmt(v: Any, digits: int = 4) -> str:
    """A number for the tables: ``digits`` decimals, scientific from 10⁴ up, ``—`` for
    missing, ``NaN``, ``∞``."""
    if v is None or isinstance(v, bool):
        return "—" if v is None else str(v)
    if isinstance(v, str):
        if v in ("inf", "-inf"):
            return "∞" if v == "inf" else "−∞"
        return v
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "∞" if x > 0 else "−∞"
    if abs(x) >= 1e4:
        return f"{x:.3e}"
    s = f"{x:.{digits}f}"
    return s[1:] if s.startswith("-") and not s.strip("-0.") else s  # no "-0.0000"


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, str):
        return {"inf": math.inf, "-inf": -math.inf}.get(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _metrics(res) -> tuple[dict[str, Any], str | None]:
    """The result's metrics, computed from the trajectories if it carries none."""
    m = res.metrics if isinstance(res.metrics, Mapping) else {}
    if "runs" in m:
        return dict(m), None
    try:
        return scenario_metrics(load_params(), res.scenario, res.traj, res.controllers), None
    except Exception as exc:  # the report still lists what it can
        return dict(m), f"metrics could not be computed: {type(exc).__name__}: {exc}"


def run_status(tr: Mapping[str, Any], metrics: Mapping[str, Any] | None = None
               ) -> float | None:
    """Time [s] at which a run diverged (left :data:`tandemarm.sim.envelope.LOST_CONTROL`),
    or None: the earlier of :func:`~tandemarm.sim.figures.divergence_time` of the trajectory
    and the metrics' ``limits.lost_control_at_s`` (:func:`tandemarm.sim.metrics.
    lost_control`, the same test where the metrics were computed)."""
    times = [divergence_time(tr)]
    if metrics is not None and get_nested(metrics, "limits", "lost_control"):
        times.append(_num(get_nested(metrics, "limits", "lost_control_at_s")))
    times = [t for t in times if t is not None]
    return min(times) if times else None


def _flag(td: float | None) -> str:
    return "" if td is None else f" **DIVERGED at t = {td:.2f} s**"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


class _Ctx:
    """Per-scenario metrics and divergence times."""

    def __init__(self, res) -> None:
        self.res = res
        self.metrics, self.note = _metrics(res)
        self.div: dict[tuple[str, str], float | None] = {}
        for (label, c), tr in res.traj.items():
            self.div[(label, c)] = run_status(tr, get_nested(self.metrics, "runs", label, c))

    def run(self, label: str, c: str, *keys: str) -> Any:
        return get_nested(self.metrics, "runs", label, c, *keys)

    def first_label(self) -> str | None:
        runs = self.res.scenario.runs
        return runs[0].label if runs else None


def _section_table3(ctx: _Ctx) -> list[str]:

    res = ctx.res
    label = ctx.first_label()
    out = ["## Scenario 2 — Table 3: RMSE under random joint motions", ""]
    ours = get_nested(ctx.metrics, "table3", "ours") or {
        c: ctx.run(label, c, "rmse") for c in res.controllers if ctx.run(label, c, "rmse")}
    paper = get_nested(ctx.metrics, "table3", "paper") or PAPER_CLAIMS["table3_rmse"]
    # simulated rows: "ours" with our gains; with the printed gains say so (both simulated)
    tag = "ours" if getattr(res, "gains", "ours") == "ours" else "simulated, printed gains"
    rows = []
    for c in res.controllers:
        if ours.get(c):
            rows.append([f"{_NAME[c]} ({tag}){_flag(ctx.div.get((label, c)))}"]
                        + [fmt(ours[c].get(k)) for k, _ in _T3_COLS])
    for c in ("bc", "ac"):
        if c in paper:
            rows.append([f"{_NAME[c]} (paper)"] + [fmt(paper[c].get(k)) for k, _ in _T3_COLS])

    def ratio(d: Mapping[str, Any], k: str) -> float | None:
        a, b = _num(get_nested(d, "ac", k)), _num(get_nested(d, "bc", k))
        return a / b if a is not None and b not in (None, 0.0) else None

    have_both = all(ours.get(c) for c in ("bc", "ac"))
    if have_both:
        rows.append([f"AC/BC ({tag})"] + [fmt(ratio(ours, k), 3) for k, _ in _T3_COLS])
    rows.append(["AC/BC (paper)"] + [fmt(ratio(paper, k), 3) for k, _ in _T3_COLS])
    out += _table(["controller", *[h for _, h in _T3_COLS]], rows)
    out.append("")
    rp = ratio(paper, "y")
    claim = (f"The paper claims the adaptive loop reduces the lateral (y) tracking error by "
             f"more than {100 * PAPER_LATERAL_REDUCTION:.0f} %")
    if rp is not None:
        claim += f" (its own Table 3 gives {100 * (1 - rp):.1f} %)"
    out.append(claim + ".")
    if have_both:
        ro = ratio(ours, "y")
        ac_div = ctx.div.get((label, "ac"))
        bc_div = ctx.div.get((label, "bc"))
        if ro is None:
            verdict = "not assessable (no finite lateral RMSE)"
        elif bc_div is not None and ac_div is None:
            # a ratio against a run that left the envelope says nothing about the claim
            verdict = (f"not assessable: the BC run diverged at t = {bc_div:.2f} s (AC/BC = "
                       f"{fmt(ro, 3)} compares the AC with a lost vehicle)")
        else:
            change = (f"AC/BC = {fmt(ro, 3)}: the lateral error is "
                      + (f"reduced by {100 * (1 - ro):.1f} %" if ro < 1
                         else f"increased by {100 * (ro - 1):.1f} %"))
            ok = ro < 1 - PAPER_LATERAL_REDUCTION and ac_div is None
            verdict = change + (": **claim reproduced**" if ok else ": **claim not reproduced**")
            if ac_div is not None:
                verdict += f" (the AC run diverged at t = {ac_div:.2f} s)"
        out.append(f"Ours: {verdict}.")
    else:
        out.append("Ours: not assessable (BC and AC are not both in this result).")
    out.append("")
    return out


def _section_steps(ctx: _Ctx) -> list[str]:

    res = ctx.res
    paper = get_nested(ctx.metrics, "paper_response_s") or PAPER_CLAIMS["scenario1_response_s"]
    ctrls = list(res.controllers)
    out = ["## Scenario 1 — step responses (Fig. 16)", "",
           "t₅%: time after the step of the last entry into ±5 % of the step; overshoot in % "
           "of the step; steady-state error: mean over the last 2 s, in the axis' unit.", ""]
    header = ["axis", "step"]
    header += [f"t₅% {_NAME[c]} (s)" for c in ctrls]
    header += [f"paper {_NAME[c]} (s)" for c in ("bc", "ac")]
    header += [f"overshoot {_NAME[c]} (%)" for c in ctrls]
    header += [f"ss error {_NAME[c]}" for c in ctrls]
    rows = []
    for ax, _, amp in STEPS:
        label = f"{ax} step"
        unit = "deg" if ax == "psi" else "m"
        step = f"{math.degrees(amp):+.0f}°" if ax == "psi" else f"{amp:+g} m"
        row = [_AXIS_TEXT[ax], step]
        for c in ctrls:
            t5 = _num(ctx.run(label, c, "step", "response_time_5pct_s"))
            txt = "not within 5 %" if t5 is not None and math.isinf(t5) else fmt(t5, 2)
            row.append(txt + _flag(ctx.div.get((label, c))))
        for c in ("bc", "ac"):
            p = _num(get_nested(paper, c, ax))
            approx = "≈ " if c == "ac" and ax in ("z", "psi") else ""
            row.append("—" if p is None else f"{approx}{p:.1f}")
        for c in ctrls:
            row.append(fmt(ctx.run(label, c, "step", "overshoot_pct"), 1))
        for c in ctrls:
            row.append(f"{fmt(ctx.run(label, c, 'step', 'steady_state_error'), 4)} {unit}")
        rows.append(row)
    out += _table(header, rows)
    out += ["", "Paper: the BC tracks the steps \"with no overshoot and steady-state error\"; "
            "the AC values for z and ψ are given only as \"close to\" the BC's.", ""]
    return out


def _section_ee(ctx: _Ctx) -> list[str]:

    res = ctx.res
    name = res.scenario.name
    label = ctx.first_label()
    out = [f"## Scenario {name} — gripper tracking: {res.scenario.title}", "",
           "Error of the gripper in the earth frame, ee − ee_ref (m).", ""]
    header = ["controller", "RMS x", "RMS y", "RMS z", "max \\|x\\|", "max \\|y\\|",
              "max \\|z\\|", "max ‖e‖", "RMS ‖e‖"]
    rows = []
    for c in res.controllers:
        e = ctx.run(label, c, "ee_error")
        if not e:
            continue
        rows.append([_NAME[c] + _flag(ctx.div.get((label, c)))]
                    + [fmt(get_nested(e, "rms_m", a)) for a in "xyz"]
                    + [fmt(get_nested(e, "max_abs_m", a)) for a in "xyz"]
                    + [fmt(e.get("max_norm_m")), fmt(e.get("rms_norm_m"))])
    if not rows:
        return [*out, "No end-effector error recorded.", ""]
    out += _table(header, rows)
    out.append("")
    claim = _num(ctx.metrics.get("paper_ee_error_m"))
    if claim is None:
        claim = _num(PAPER_CLAIMS["scenario3_ee_error_m"].get(name))
    e_ac = ctx.run(label, "ac", "ee_error")
    if name == "3.1":
        out.append(f"Paper: with the AC the tracking error is \"approximately ±{claim:g} m\"; "
                   "the BC deviates seriously in Y." if claim else "")
    elif name == "3.2":
        out.append(f"Paper: with the AC the maximum fluctuation in Y is about {claim:g} m "
                   "(and a 0.04 m offset in altitude right after the grasp); the BC deviates "
                   "in Y and diverges in Z." if claim else "")
    else:
        out.append("Paper: larger fluctuations in all three directions; the AC \"can still "
                   "basically achieve the tracking\" (no number given).")
    if claim and e_ac:
        worst = max((_num(get_nested(e_ac, "max_abs_m", a)) or 0.0) for a in "xyz")
        td = ctx.div.get((label, "ac"))
        within = worst <= claim and td is None
        out.append(f"Ours (AC): largest per-axis error {fmt(worst)} m, "
                   f"{'within' if within else 'beyond'} the paper's {claim:g} m"
                   + (f" ({worst / claim:.1f}×)" if worst > claim and claim > 0 else "")
                   + (f"; the run diverged at t = {td:.2f} s" if td is not None else "") + ".")
    out.append("")
    return out


def _section_push(ctx: _Ctx) -> list[str]:
    res = ctx.res
    info = res.scenario.info
    first = ctx.run(ctx.first_label(), res.controllers[0], "push")
    band_mm = 1000 * (_num(get_nested(first, "band_m")) or 0.005)
    out = [f"## Scenario {res.scenario.name} — {res.scenario.title} (ours)", "",
           f"A {fmt(info.get('force_N'), 1)} N force on the gripper from t = "
           f"{fmt(info.get('push_on_s'), 1)} s to {fmt(info.get('push_off_s'), 1)} s; "
           "displacement: largest ‖ee − ee_ref‖ while pushed (after the release); recovery: "
           f"time from the onset (the release) to the last exit from ±{band_mm:.0f} mm.", ""]
    rows = []
    for r in res.scenario.runs:
        for c in res.controllers:
            pm = ctx.run(r.label, c, "push")
            if not pm:
                continue
            rows.append([r.label, _NAME[c] + _flag(ctx.div.get((r.label, c))),
                         fmt(pm.get("max_displacement_m")), fmt(pm.get("recovery_s"), 2),
                         fmt(pm.get("max_displacement_release_m")),
                         fmt(pm.get("recovery_release_s"), 2)])
    out += _table(["run", "controller", "displacement (m)", "recovery (s)",
                   "after release (m)", "recovery after release (s)"], rows)
    return [*out, ""]


def _limits_rows(ctx: _Ctx) -> list[list[str]]:
    rows = []
    for (label, c) in ctx.res.traj:
        lim = ctx.run(label, c, "limits") or {}
        td = ctx.div.get((label, c))

        def sat(k: str, lim: Mapping[str, Any] = lim) -> str:
            f = _num(lim.get(f"{k}_saturated_fraction"))
            if f is None:
                return "—"
            if f == 0:
                return "no"
            first = _num(lim.get(f"{k}_first_saturated_s"))
            return f"{100 * f:.1f} % (from {fmt(first, 2)} s)"

        speed = (f"{fmt(lim.get('joint_speed_max_rad_s'), 2)} / "
                 f"{fmt(lim.get('joint_speed_limit_rad_s'), 2)}")
        rpm = f"{fmt(lim.get('rotor_speed_min_rpm'), 0)}–{fmt(lim.get('rotor_speed_max_rpm'), 0)}"
        gov = _num(lim.get("governor_reshaped_fraction"))
        gov_txt = "—" if gov is None else ("no" if gov == 0 else (
            f"{100 * gov:.1f} % (RMS {fmt(lim.get('governor_rms_change_deg'), 2)}°)"))
        rows.append([ctx.res.scenario.name, label, _NAME.get(c, c),
                     "ok" if td is None else f"**DIVERGED at t = {td:.2f} s**",
                     sat("omega"), sat("delta"), sat("tau"), sat("speed"), speed, rpm,
                     fmt(lim.get("vane_max_deg"), 1), fmt(lim.get("attitude_max_deg"), 1),
                     gov_txt])
    return rows


def render_markdown(results: Mapping[str, Any],
                    figures: Sequence[str | Path] | None = None, *,
                    title: str = "Simulation study (paper section 4)") -> str:
    """The Markdown summary of ``results`` (module docstring). Pure: nothing is printed or
    written.

    Parameters
    ----------
    results : mapping name → ScenarioResult
        As returned by :func:`tandemarm.sim.scenarios.run_scenarios` (any subset).
    figures : sequence of path, optional
        Figure files to list (e.g. the return of
        :func:`tandemarm.sim.figures.write_figures`); default the names ``write_figures``
        would give.
    title : str
        Top heading.

    Returns
    -------
    str
        The document, ending with a newline.
    """
    ctxs = {name: _Ctx(res) for name, res in results.items()}
    out = [f"# {title}", ""]
    conds = []
    for name, ctx in ctxs.items():
        m = ctx.metrics
        parts = [f"gains: {ctx.res.gains}"]
        for key, text in (("seed", "seed"), ("noise", "sensor noise"),
                          ("delay_samples", "delay (samples)"), ("ts_s", "controller Ts (s)"),
                          ("plant_dt_s", "plant step (s)"),
                          ("l1_sat_aware", "L1 predictor takes the actuator clipping")):
            if key in m:
                parts.append(f"{text}: {m[key]}")
        conds.append(f"- Scenario {name} ({ctx.res.scenario.title}): " + ", ".join(parts))
    out += ["Conditions:", "", *conds, ""]
    notes = [f"- Scenario {n}: {c.note}" for n, c in ctxs.items() if c.note]
    diverged = [f"- Scenario {n}, run '{lb}', {_NAME.get(c, c)}: diverged at t = {td:.2f} s"
                for n, ctx in ctxs.items() for (lb, c), td in ctx.div.items() if td is not None]
    if diverged:
        out += [f"**Diverged runs** (non-finite state, more than {LOST_CONTROL.distance_m:g} m "
                f"from the origin, or tilted beyond {LOST_CONTROL.tilt_deg:g}°); their numbers "
                "below are not meaningful:", "",
                *diverged, ""]
    if notes:
        out += ["Notes:", "", *notes, ""]
    if "2" in ctxs:
        out += _section_table3(ctxs["2"])
    if "1" in ctxs:
        out += _section_steps(ctxs["1"])
    for name in ("3.1", "3.2", "3.3"):
        if name in ctxs:
            out += _section_ee(ctxs[name])
    if "4" in ctxs:
        out += _section_push(ctxs["4"])
    if any("wbc" in ctx.res.controllers for ctx in ctxs.values()):
        vals = {c: target_values({n: ctx.metrics for n, ctx in ctxs.items()}, c)
                for c in next(iter(ctxs.values())).res.controllers}
        out += ["## Targets of the whole-body controller (issue 13), this run", "",
                "One seed: the 20-seed medians and worst seeds are in docs/simulation.md "
                "(`tandemarm targets`).", ""]
        out += render_targets({c: [v] for c, v in vals.items()})
        out.append("")
    rows = [r for ctx in ctxs.values() for r in _limits_rows(ctx)]
    out += ["## Actuator limits hit", "",
            "Clipped: share of the samples where a command was clipped (rotor speed, vane "
            "angle, joint torque; torque–speed line: a joint torque cut by the servo's "
            "back-EMF) and the first time; joint speed: largest |q̇| against the servo's "
            "no-load speed.", ""]
    out += _table(["scenario", "run", "controller", "status", "rotor speed clipped",
                   "vane clipped", "joint torque clipped", "on torque–speed line",
                   "joint speed max / limit (rad/s)",
                   "rotor speed range (rpm)", "vane max (deg)", "tilt max (deg)",
                   "posture reshaped (governor)"], rows)
    out.append("")
    if figures is None:
        figs = figure_names(results)
        out += ["## Figures", "", "(file names as written by `write_figures`)", ""]
    else:
        figs = [str(f) for f in figures]
        out += ["## Figures", ""]
    out += [f"- `{f}`" for f in figs] or ["(none)"]
    return "\n".join(out).rstrip("\n") + "\n"
