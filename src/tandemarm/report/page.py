"""One self-contained HTML page of an output directory: :func:`write_report`.

The page holds, in this order, what the directory has (:mod:`tandemarm.report.contents`):

* an overview (the manifest's stages, exit status, runs that lost control, versions);
* the parameters with their units (the parameter set's field metadata) and sources (the
  comment beside each value in the TOML file they were read from);
* the audit of the published model, its verdicts first (from ``audit.json``), then
  ``audit.md``;
* the controller designs (norms, margins, poles, gains from ``controller_*.json``) and the
  hover trims;
* the simulation study: the tables of :func:`tandemarm.sim.report.render_markdown` (ours
  beside the paper's values) and every scenario's figures as interactive Plotly plots
  (:mod:`tandemarm.report.plots`);
* a 3-D replay of every run (three.js; :mod:`tandemarm.report.replay`);
* a campaign's summary, its distributions and its kept runs' replays.

Every library is inlined (:mod:`tandemarm.report.bundle`): the file opens from disk with no
network. Every number comes from the files; nothing is computed here that the files'
writers compute (the tables are theirs).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm.files import atomic_write
from tandemarm.report.contents import Contents, ReportError, load_contents
from tandemarm.report.markdown import md_to_html, split_sections

__all__ = ["REPORT_NAME", "parameter_sources", "render_report", "write_report"]

#: File name of the report in the directory it describes.
REPORT_NAME = "report.html"

Say = Callable[[str], None]


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def _fmt(v: Any, digits: int = 4) -> str:
    from tandemarm.sim.report import fmt  # the tables' one number format

    if isinstance(v, list | tuple | np.ndarray):
        a = np.asarray(v, dtype=object)
        if a.ndim == 2:
            return "[" + "; ".join(", ".join(fmt(x, digits) for x in r) for r in a) + "]"
        return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"
    if isinstance(v, dict) and set(v) == {"real", "imag"}:
        return _complex(v["real"], v["imag"])
    if isinstance(v, float | int) and not isinstance(v, bool):
        x = float(v)
        if x != 0 and math.isfinite(x) and abs(x) < 10 ** -digits:
            return f"{x:.3e}"
    return fmt(v, digits)


def _complex(re_: Any, im: Any) -> str:
    re_, im = np.atleast_1d(np.asarray(re_, dtype=float)), np.atleast_1d(np.asarray(im, float))
    return ", ".join(f"{a:+.4f}" + (f"{b:+.4f}j" if b else "") for a, b in zip(re_, im,
                                                                              strict=True))


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], cls: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c if isinstance(c, _Raw) else _e(c)}</td>"
                                    for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


class _Raw(str):
    """Cell text that is HTML already."""


# ------------------------------------------------------------------------------ parameters


def parameter_sources(text: str) -> dict[str, str]:
    """``group.key`` → the comment beside it (and its continuation lines) in a TOML
    parameter file; a ``*_deg`` key is given under its field's name without ``_deg``.

    Parameters
    ----------
    text : str
        The TOML file's text (``src/tandemarm/data/paper.toml`` or a user's config).
    """
    out: dict[str, str] = {}
    group = ""
    cur: str | None = None
    for line in text.splitlines():
        st = line.strip()
        if not st:
            cur = None
            continue
        if m := re.match(r"^\[([A-Za-z0-9_.]+)\]", st):
            group, cur = m.group(1), None
            continue
        if m := re.match(r"^([A-Za-z0-9_]+)\s*=", line):
            key = m.group(1).removesuffix("_deg")
            cur = f"{group}.{key}"
            out[cur] = line.split("#", 1)[1].strip() if "#" in line else ""
            continue
        if cur is not None and "#" in line:
            extra = line.split("#", 1)[1].strip()
            out[cur] = (out[cur] + " " + extra).strip()
    return out


def _params_section(c: Contents, say: Say) -> tuple[str, Any]:
    from tandemarm.params import load_params

    config = (c.manifest or {}).get("config")
    texts = []
    src_note = "the package's parameter set (src/tandemarm/data/paper.toml)"
    try:
        params = load_params(config) if config else load_params()
        if config:
            src_note = f"{config} merged over the package's parameter set"
            texts.append(Path(config).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        note = (f"parameters: the run's file {config} could not be read ({err}); the "
                "package's parameter set is shown")
        say(note)
        c.notes.append(note)
        params, config = load_params(), None
    texts.append((resources.files("tandemarm") / "data" / "paper.toml").read_text("utf-8"))
    sources: dict[str, str] = {}
    for t in reversed(texts):  # the config's comments over the defaults'
        sources.update({k: v for k, v in parameter_sources(t).items() if v})
    rows = []
    for g in dataclasses.fields(params):
        grp = getattr(params, g.name)
        for f in dataclasses.fields(grp):
            v = getattr(grp, f.name)
            unit = f.metadata.get("unit", "")
            if f.metadata.get("deg"):
                v, unit = np.degrees(np.asarray(v, dtype=float)), "deg"
                v = v.tolist() if np.ndim(v) else float(v)
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            val = v if isinstance(v, str) else _fmt(v)
            rows.append([f"{g.name}.{f.name}", val, unit.replace("^2", "²").replace("^3", "³"),
                         sources.get(f"{g.name}.{f.name}", "")])
    where = ("" if c.manifest is not None else
             " (no manifest.json here: the run's own parameter file is not known)")
    body = (f"<p>Values of {_e(src_note)}{_e(where)}; angles in degrees, SI units otherwise. "
            "The source is the comment written beside the value.</p>"
            + _table(["parameter", "value", "unit", "source"], rows, "params"))
    return body, params


# ------------------------------------------------------------------------------ overview


def _overview(c: Contents, status_text: Mapping[int, str]) -> str:
    parts = []
    m = c.manifest
    if m:
        code = m.get("exit_status")
        parts.append(f"<p>Exit status of the run: <strong>{_e(code)}</strong> "
                     f"({_e(status_text.get(code, 'unknown'))}).</p>")
        st = m.get("stages") or {}
        parts.append(_table(["stage", "status"], [[k, v] for k, v in st.items()]))
        lost = m.get("lost_control") or []
        if lost:
            parts.append("<p>Runs that lost control:</p>" + _table(
                ["scenario", "run", "controller", "at t (s)"],
                [[r.get("scenario"), r.get("run"), r.get("controller"), _fmt(r.get("time_s"), 2)]
                 for r in lost]))
        ver = m.get("versions") or {}
        parts.append("<p>Versions: " + _e(", ".join(f"{k} {v}" for k, v in ver.items()))
                     + f"; parameters SHA-256 <code>{_e(m.get('parameters_sha256', '—'))}"
                     "</code>.</p>")
    if c.missing:
        parts.append("<p>Not in this directory (left out of the report): "
                     + _e(", ".join(c.missing)) + ".</p>")
    if c.notes:
        parts.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in c.notes) + "</ul>")
    return "\n".join(parts) or "<p>No manifest.json in this directory.</p>"


# ------------------------------------------------------------------------------ audit


def _verdicts(a: Mapping[str, Any]) -> list[str]:
    """One line per finding of ``audit.json``, from its numbers."""
    out = []
    for v in (a.get("printed") or {}).get("variants", []):
        sa = v.get("spectral_abscissa")
        stable = v.get("stable")
        out.append(f"Printed inner loop, K_f reading <code>{_e(v.get('variant'))}</code>: "
                   + ("<strong>stable</strong>" if stable else
                      "<strong>unstable</strong>")
                   + f" (spectral abscissa {_e(_fmt(sa, 6))} 1/s).")
    cmp_ = a.get("comparison") or {}
    if cmp_.get("eig_model") and cmp_.get("eig_paper"):
        em = max(np.asarray(cmp_["eig_model"]["real"], dtype=float))
        ep = max(np.asarray(cmp_["eig_paper"]["real"], dtype=float))
        out.append(f"Open-loop spectral abscissa: our hover Jacobian {em:+.4f} 1/s, eq. (19) "
                   f"as printed {ep:+.4f} 1/s.")
    cal = a.get("calibration") or {}
    if "cost_initial" in cal:
        bound = cal.get("at_bound") or []
        out.append(f"Grey-box calibration to eq. (19): cost {_e(_fmt(cal['cost_initial']))} → "
                   f"{_e(_fmt(cal.get('cost_fitted')))}"
                   + (f"; at a bound: {_e(', '.join(bound))}" if bound else "") + ".")
    ra = a.get("roll_authority") or {}
    if "peak_Nm" in ra and "arm_max_Nm_payload_0" in ra:
        peak, arm = float(ra["peak_Nm"]), float(ra["arm_max_Nm_payload_0"])
        out.append(f"Roll authority: the vanes' peak roll moment {peak:.3f} N m "
                   + ("<strong>is below</strong>" if arm > peak else "exceeds")
                   + f" the arm's largest static roll moment {arm:.3f} N m.")
    return out


def _audit(c: Contents) -> str:
    parts = []
    if c.audit:
        v = _verdicts(c.audit)
        if v:
            parts.append('<div class="verdicts"><h3>Verdicts</h3><ul>'
                         + "".join(f"<li>{x}</li>" for x in v) + "</ul></div>")
    if c.audit_md:
        parts.append(md_to_html(c.audit_md, shift=2))
    return "\n".join(parts)


# ------------------------------------------------------------------------------ designs


def _margins_table(ms: Sequence[Mapping[str, Any]]) -> str:
    return _table(["channel", "GM up (dB)", "GM down (dB)", "PM (deg)", "disk α",
                   "disk GM (dB)", "disk PM (deg)"],
                  [[m.get("channel"), _fmt(m.get("gm_upper_db"), 2), _fmt(m.get("gm_lower_db"), 2),
                    _fmt(m.get("pm_deg"), 1), _fmt(m.get("disk_alpha"), 3),
                    _fmt(m.get("disk_gm_db"), 2), _fmt(m.get("disk_pm_deg"), 1)] for m in ms])


def _matrix(name: str, M: Any, rows_names: Sequence[str] = (),
            col_names: Sequence[str] = ()) -> str:
    """A gain matrix as a table; rows and columns named where the names fit its shape."""
    a = np.asarray(M, dtype=float)
    if a.ndim != 2:
        return f"<p>{_e(name)} = {_e(_fmt(M))}</p>"
    cols = list(col_names) if len(col_names) == a.shape[1] else [
        str(j + 1) for j in range(a.shape[1])]
    rnames = list(rows_names) if len(rows_names) == a.shape[0] else [
        str(i + 1) for i in range(a.shape[0])]
    rows = [[rn, *[f"{v:+.4g}" for v in r]] for rn, r in zip(rnames, a, strict=True)]
    return (f'<div class="matrix"><div class="mname">{_e(name)} ({a.shape[0]}×{a.shape[1]})'
            f"</div>" + _table(["", *cols], rows) + "</div>")


def _hinf(name: str, d: Mapping[str, Any], root: Path, images: bool) -> str:
    parts = [f"<p>Plant: {_e(d.get('source', d.get('model', '')))}. γ = {_e(_fmt(d.get('gamma')))}"
             f" (full order {_e(_fmt(d.get('gamma_full_order')))}); closed loop "
             f"{'stable' if d.get('closed_loop_stable') else '<strong>not stable</strong>'}; "
             f"multiloop disk α = {_e(_fmt(d.get('multiloop_disk_alpha'), 3))}.</p>"]
    norms = d.get("norms") or {}
    met = d.get("constraints_met") or {}
    if norms:
        parts.append(_table(["closed-loop channel", "‖·‖∞", "constraint met"],
                            [[k, _fmt(v), "yes" if met.get(k) else "no"]
                             for k, v in norms.items()]))
    if d.get("margins"):
        parts.append("<p>Loop-at-a-time margins at the plant input:</p>"
                     + _margins_table(d["margins"]))
    poles = d.get("poles")
    if isinstance(poles, Mapping):
        parts.append(f"<p>Closed-loop poles [1/s]: {_e(_complex(poles['real'], poles['imag']))}"
                     "</p>")
    from tandemarm.linearize import INPUT_NAMES, STATE_NAMES

    if "Kb" in d:  # rows: the inputs u_b, columns: the paper's states x_b (eq. 24)
        parts.append(_matrix("Kb", d["Kb"], INPUT_NAMES, STATE_NAMES))
    if "Kf" in d:
        parts.append(_matrix("Kf", d["Kf"], INPUT_NAMES))
    pd = d.get("outer_pd") or {}
    if pd:
        ax = pd.get("axes", [])
        rows = [[a, _fmt(kp), _fmt(kd)] for a, kp, kd in zip(ax, pd.get("kp", []),
                                                             pd.get("kd", []), strict=False)]
        parts.append(f"<p>Outer PD (eq. 28), derivative filter τ = "
                     f"{_e(_fmt(pd.get('tau_d_s')))} s:</p>" + _table(["axis", "kp", "kd"], rows))
        step = pd.get("step") or {}
        if step:
            keys = list(next(iter(step.values())).keys())
            parts.append(_table(["axis", *keys], [[a, *[_fmt(s.get(k), 3) for k in keys]]
                                                  for a, s in step.items()]))
    png = root / f"controller_{name}.margins.png"
    if images and png.is_file():
        b64 = base64.b64encode(png.read_bytes()).decode("ascii")
        parts.append(f'<img class="png" alt="margins of {_e(name)}" '
                     f'src="data:image/png;base64,{b64}">')
    return "\n".join(parts)


def _wbc(d: Mapping[str, Any]) -> str:
    parts = []
    des = d.get("design") or {}
    for m in d.get("margins") or []:
        ch = m.get("channels") or {}
        parts.append(f"<p>Sampled loop on the {_e(m.get('model'))} model, {_e(m.get('mode'))} "
                     f"mode: {_e(m.get('states'))} states, closed loop "
                     f"{'stable' if m.get('closed_loop_stable') else '<strong>not stable</strong>'}"
                     f".</p>")
        if ch:
            parts.append(_margins_table([{"channel": k, **v} for k, v in ch.items()]))
        mv = m.get("multiloop_vehicle")
        if isinstance(mv, Mapping):
            parts.append(f"<p>Multiloop (vehicle inputs together): disk α = "
                         f"{_e(_fmt(mv.get('disk_alpha'), 3))}, GM "
                         f"{_e(_fmt(mv.get('disk_gm_db'), 2))} dB, PM "
                         f"{_e(_fmt(mv.get('disk_pm_deg'), 1))}°.</p>")
    gains = des.get("gains") or {}
    if gains:
        parts.append("<details><summary>Gains (control.wbc.WbcGains)</summary>"
                     + _table(["gain", "value"], [[k, _fmt(v) if not isinstance(v, str) else v]
                                                  for k, v in gains.items()]) + "</details>")
    return "\n".join(parts)


def _composite(d: Mapping[str, Any]) -> str:
    l1 = d.get("l1") or {}
    info = d.get("info") or {}
    parts = [f"<p>The design the scenarios fly (gains: {_e(d.get('gains'))}); controller "
             f"sample time {_e(_fmt(d.get('ts')))} s; L1 loop: adaptation law "
             f"{_e(l1.get('law'))}, Γ = {_e(_fmt(l1.get('gamma')))}, θ_max = "
             f"{_e(_fmt(l1.get('theta_max')))}, ε = {_e(_fmt(l1.get('eps')))}.</p>"]
    ip = info.get("inner_poles")
    if isinstance(ip, Mapping):
        parts.append(f"<p>Inner-loop poles [1/s]: {_e(_complex(ip['real'], ip['imag']))}</p>")
    return "\n".join(parts)


def _designs(c: Contents, images: bool) -> str:
    parts = []
    for name, d in c.controllers.items():
        parts.append(f"<h3>controller_{_e(name)}.json</h3>")
        if name == "wbc":
            parts.append(_wbc(d))
        elif name.endswith(".composite"):
            parts.append(_composite(d))
        else:
            parts.append(_hinf(name, d, c.root, images))
    if c.trims:
        rows = []
        for t in c.trims:
            rows.append([_fmt(t.get("posture_deg"), 1), _fmt(t.get("payload_kg"), 3),
                         _fmt(list((t.get("u_b") or {}).values())),
                         _fmt(list((t.get("rotor_speed_rpm") or {}).values()), 0),
                         _fmt(list((t.get("vane_deg") or {}).values()), 3),
                         _fmt(t.get("roll_deg"), 3), _fmt(t.get("pitch_deg"), 3),
                         _fmt(t.get("shaft_power_W"), 1),
                         _fmt(t.get("joint_holding_torque_Nm"), 3),
                         ", ".join(map(str, t.get("actuator_limits_exceeded") or [])) or "none"])
        parts.append("<h3>Hover trims (trim.json)</h3>" + _table(
            ["posture (deg)", "payload (kg)", "u_b (alt, rol, pit, yaw)", "rotor speeds (rpm)",
             "vanes (deg)", "roll (deg)", "pitch (deg)", "shaft power (W)",
             "joint holding torques (N m)", "limits exceeded"], rows))
    return "\n".join(parts)


# ------------------------------------------------------------------------------ the page


def _asset(name: str) -> str:
    return (resources.files("tandemarm.report") / "assets" / name).read_text(encoding="utf-8")


def _script(text: str) -> str:
    return "<script>" + text.replace("</script", "<\\/script") + "</script>"


def render_report(directory: str | os.PathLike[str], *, say: Say | None = None,
                  images: bool = True) -> str:
    """The report of ``directory`` as one HTML document (module docstring). Pure: nothing
    is written.

    Parameters
    ----------
    directory : path
        An output folder of ``tandemarm reproduce``, ``tandemarm scenario`` or a campaign.
    say : callable, optional
        Progress lines (default: none).
    images : bool
        Inline the controllers' margin PNGs.

    Returns
    -------
    str

    Raises
    ------
    ReportError
        The directory does not exist or holds nothing to report (the message names what
        was looked for).
    """
    from tandemarm import status
    from tandemarm.report.bundle import plotly_js, three_js
    from tandemarm.report.plots import ArrayStore, scenario_figures
    from tandemarm.report.replay import geometry, replay_runs
    from tandemarm.sim.figures import actuator_limits
    from tandemarm.sim.io import load_result
    from tandemarm.sim.report import render_markdown

    say = say or (lambda s: None)
    c = load_contents(directory)
    status_text = {status.OK: "every stage done, every run in control",
                   status.FAILED: "a stage failed", status.BAD_INPUT: "bad input",
                   status.LOST: "done, but a flown run lost control",
                   status.INTERRUPTED: "interrupted"}
    store = ArrayStore()
    sections: list[tuple[str, str, str]] = []  # (id, title, html)
    figures: list[dict[str, Any]] = []
    params_html, params = _params_section(c, say)
    sections.append(("parameters", "Parameters", params_html))
    if c.audit or c.audit_md:
        sections.append(("audit", "Audit of the published model", _audit(c)))
    if c.controllers or c.trims:
        sections.append(("designs", "Controller designs and trims", _designs(c, images)))

    def fig_div(f: dict[str, Any]) -> str:
        figures.append(f)
        i = len(figures) - 1
        return (f'<div class="plot" id="plot-{i}" data-fig="{i}" data-traces="{len(f["traces"])}"'
                f' style="height:{int(f["height"])}px"></div>')

    replay_groups: list[dict[str, Any]] = []
    if c.scenario_files:
        results = {}
        for name, path in c.scenario_files.items():
            try:
                results[name] = load_result(path)
            except (OSError, ValueError) as err:
                c.notes.append(f"{path.name}: not readable ({err}); left out")
        say(f"read {len(results)} scenario file(s)")
        limits = actuator_limits(params)
        md = render_markdown(results, [p.name for p in c.scenario_figures]) if results else ""
        per: dict[str, list[str]] = {n: [] for n in results}
        general: list[str] = []
        md = "\n".join(ln for ln in md.splitlines() if not ln.startswith("# "))
        for head, text in split_sections(md):
            if head.startswith("Figures"):
                continue
            m = re.match(r"Scenario (\S+)", head)
            if m and m.group(1) in per:
                per[m.group(1)].append(text)
            else:
                general.append(text)
        parts = [md_to_html("\n".join(general), shift=1)]
        runs = []
        for name, res in results.items():
            parts.append(f'<h3 id="scenario-{_e(name)}">Scenario {_e(name)}: '
                         f'{_e(res.scenario.title)}</h3>')
            parts += [md_to_html(t, shift=2) for t in per[name]]
            parts += [fig_div(f) for f in scenario_figures(res, store, limits)]
            runs += [((name, lb, ctrl), tr) for (lb, ctrl), tr in res.traj.items()]
        if c.scenario_figures:
            rel = [p.relative_to(c.root).as_posix() for p in c.scenario_figures]
            parts.append("<details><summary>PNG figures (files beside this report)</summary><ul>"
                         + "".join(f'<li><a href="{_e(r)}">{_e(r)}</a></li>' for r in rel)
                         + "</ul></details>")
        sections.append(("scenarios", "Simulation study", "\n".join(parts)))
        frames = replay_runs(params, runs, store)
        for name, res in results.items():
            grp = {"id": f"scenario {name}", "title": f"Scenario {name}: {res.scenario.title}",
                   "runs": []}
            for r in res.scenario.runs:
                ctrls = {ctrl: frames[(name, r.label, ctrl)] for ctrl in res.controllers
                         if (name, r.label, ctrl) in frames}
                if ctrls:
                    grp["runs"].append({"label": r.label, "controllers": ctrls})
            if grp["runs"]:
                replay_groups.append(grp)
        say(f"{len(figures)} figures, {len(frames)} replays")
    if c.campaign is not None:
        sections.append(("campaign", "Campaign", _campaign(c, store, fig_div, replay_groups,
                                                           params, say)))
    if replay_groups:
        from tandemarm.report.plots import controller_colors
        from tandemarm.sim.controllers import CONTROLLERS

        labels = {k: v.label for k, v in CONTROLLERS.items()}
        colors = controller_colors(list(CONTROLLERS))
        sections.insert(len(sections) - (1 if c.campaign is not None else 0), (
            "replay", "3-D replay",
            '<p>The vehicle, its arm and gripper as simulated; gripper reference dashed, '
            'actual path solid; wind as an arrow (length 0.1 m per m/s). Drag to orbit, '
            'scroll to zoom, right-drag to pan.</p>'
            '<div id="replay"><div class="controls">'
            '<label>flight <select id="rp-group"></select></label>'
            '<label>run <select id="rp-run"></select></label>'
            '<label>controller <select id="rp-ctrl"></select></label>'
            '<button id="rp-play" type="button">▶ play</button>'
            '<input id="rp-slider" type="range" min="0" max="0" value="0" step="1">'
            '<span id="rp-time">t = 0.00 s</span>'
            '<label>speed <select id="rp-speed"><option>0.25</option><option>0.5</option>'
            '<option selected>1</option><option>2</option><option>4</option></select>×</label>'
            '<label><input id="rp-follow" type="checkbox" checked> follow</label>'
            '</div><div id="rp-info"></div><div id="rp-view"></div></div>'))
    else:
        labels, colors = {}, {}
    # last: it lists what the other sections found missing or unreadable
    sections.insert(0, ("overview", "Overview", _overview(c, status_text)))
    data = {"arrays": "__ARRAYS__", "figures": figures,
            "replay": {"geometry": geometry(params), "groups": replay_groups,
                       "labels": labels, "colors": colors}}
    blob = json.dumps(data, allow_nan=False, separators=(",", ":"))
    blob = blob.replace('"__ARRAYS__"', store.to_json()).replace("</", "<\\/")
    nav = "".join(f'<a href="#{sid}">{_e(t)}</a>' for sid, t, _ in sections)
    body = "".join(f'<section id="{sid}"><h2>{_e(t)}</h2>{h}</section>' for sid, t, h in sections)
    title = f"tandemarm report — {c.root.resolve().name}"
    say(f"{store.size} numbers on the page")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\"><title>{_e(title)}</title>"
            f"<style>{_asset('report.css')}</style></head><body>"
            f"<header><h1>{_e(title)}</h1><nav>{nav}</nav></header><main>{body}</main>"
            f'<script type="application/json" id="report-data">{blob}</script>'
            + _script(plotly_js()) + _script(three_js()) + _script(_asset("report.js"))
            + "</body></html>\n")


def _campaign(c: Contents, store: Any, fig_div: Callable[[dict[str, Any]], str],
              groups: list[dict[str, Any]], params: Any, say: Say) -> str:
    from tandemarm.campaign.summary import SummaryError, load_rows, summarize
    from tandemarm.report.plots import campaign_figures
    from tandemarm.report.replay import replay_runs

    parts = []
    tables = c.campaign_summary
    try:
        if tables is None:
            say("no summary.json: summarizing the campaign (tandemarm campaign summarize)")
            s = summarize(c.root, figures=False)
            tables, c.campaign_md = s.tables, s.text
        rows = load_rows(c.root)
    except (SummaryError, OSError, ValueError) as err:
        return f"<p>The campaign could not be read: {_e(err)}</p>"
    if c.campaign_md:
        parts.append(md_to_html(c.campaign_md, shift=1))
    parts += [fig_div(f) for f in campaign_figures(rows, tables, store)]
    kept = []
    for p in sorted((c.root / "traj").glob("*.npz")):
        try:
            with np.load(p, allow_pickle=False) as z:
                labels = [str(x) for x in z["labels"]] if "labels" in z.files else ["0"]
                for i, lb in enumerate(labels):
                    tr = {"t": z["t"]}
                    tr.update({k.split(".", 1)[1]: z[k] for k in z.files
                               if k.startswith(f"{i}.")})
                    kept.append((p.stem, lb, tr, len(labels)))
        except (OSError, ValueError, KeyError) as err:
            c.notes.append(f"{p.name}: not readable ({err}); not replayed")
    if kept:
        frames = replay_runs(params, [(("campaign", s, lb), tr) for s, lb, tr, _ in kept],
                             store)
        by_index: dict[str, dict[str, Any]] = {}
        known = list(tables.get("controllers_order") or [])
        for stem, lb, _, nlab in kept:
            ctrl, _, idx = stem.rpartition("-")
            rec = frames.get(("campaign", stem, lb))
            if rec is None:
                continue
            by_index.setdefault(f"run {int(idx)}" + (f" ({lb})" if nlab > 1 else ""),
                                {})[ctrl] = rec
        runs = [{"label": k, "controllers": dict(sorted(v.items(), key=lambda kv: (
            known.index(kv[0]) if kv[0] in known else len(known), kv[0])))}
            for k, v in sorted(by_index.items(), key=lambda kv: int(kv[0].split()[1]))]
        groups.append({"id": "campaign", "title": f"Campaign: {tables.get('name', '')} "
                       f"(mission {tables.get('mission')}), kept runs", "runs": runs})
        parts.append(f"<p>{len(kept)} kept trajectories (traj/) are in the 3-D replay.</p>")
    return "\n".join(parts)


def write_report(directory: str | os.PathLike[str], *, out: str | os.PathLike[str] | None = None,
                 say: Say | None = None) -> Path:
    """Write ``DIR/report.html`` (:func:`render_report`), atomically.

    Parameters
    ----------
    directory : path
        An output folder of ``tandemarm reproduce``, ``tandemarm scenario`` or a campaign.
    out : path, optional
        The file to write (default ``directory / "report.html"``).
    say : callable, optional
        Progress lines.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ReportError
        The directory does not exist or holds nothing to report.
    """
    t0 = time.perf_counter()
    text = render_report(directory, say=say)
    path = Path(out) if out is not None else Path(directory) / REPORT_NAME
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    if say:
        say(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) in "
            f"{time.perf_counter() - t0:.1f} s")
    return path


_ = ReportError  # re-exported by tandemarm.report
