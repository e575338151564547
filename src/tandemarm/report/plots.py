"""Interactive figures of the HTML report: Plotly figure specifications as plain data.

Each builder returns a figure as a dict ``{"title", "traces", "layout", "height"}`` in
Plotly's JSON schema, except that a trace's ``x``/``y`` are references ``{"$a": i}`` into a
shared :class:`ArrayStore` (the page resolves them), so the time axis of a run is written
once for all its traces. The figures mirror the PNG ones of :mod:`tandemarm.sim.figures`
(Figs 16–22 and the actuator usage) and the campaign's (:mod:`tandemarm.campaign.summary`):
one legend entry per controller toggles that controller in every panel, references are
dashed black, values show on hover, and a run that left the flight envelope is drawn up to
the sample where it did (:func:`tandemarm.sim.figures.divergence_index`) and labelled with
its time.

Long traces are decimated for the page only (every k-th sample, at most
:data:`MAX_POINTS` per trace, the last sample kept); the data files are untouched.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tandemarm.sim.controllers import CONTROLLERS
from tandemarm.sim.figures import divergence_index, divergence_time

__all__ = ["MAX_POINTS", "ArrayStore", "campaign_figures", "controller_colors",
           "scenario_figures"]

#: Most samples a trace keeps on the page.
MAX_POINTS = 600
_REF = {"color": "black", "dash": "dash", "width": 1.2}
_AXES = (("x", 0, "x (m)", 1.0), ("y", 1, "y (m)", 1.0), ("z", 2, "z (m, down +)", 1.0),
         ("psi", 5, "ψ (deg)", 180.0 / math.pi))
_L1_ROWS = (("u", "m/s²"), ("v", "m/s²"), ("w", "m/s²"), ("p", "rad/s²"), ("q", "rad/s²"),
            ("r", "rad/s²"))
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
            "#7f7f7f", "#bcbd22")


class ArrayStore:
    """Numeric arrays shared by the figures of one page, written once each.

    Values are rounded to :attr:`digits` significant digits for the page; NaN and ±∞
    become ``null`` (a gap in the line)."""

    def __init__(self, digits: int = 5) -> None:
        self.digits = digits
        self._arrays: list[np.ndarray] = []
        self._keys: dict[Any, int] = {}

    def add(self, values: Any, key: Any = None) -> dict[str, int]:
        """Store ``values`` (1-D); a second call with the same ``key`` reuses the first."""
        if key is not None and key in self._keys:
            return {"$a": self._keys[key]}
        self._arrays.append(np.asarray(values, dtype=float).ravel())
        i = len(self._arrays) - 1
        if key is not None:
            self._keys[key] = i
        return {"$a": i}

    @property
    def size(self) -> int:
        """Numbers stored."""
        return int(sum(a.size for a in self._arrays))

    def to_json(self) -> str:
        """The arrays as one JSON list of lists."""
        fmt = f"{{:.{self.digits}g}}".format
        parts = []
        for a in self._arrays:
            ok = np.isfinite(a)
            if ok.all():
                parts.append("[" + ",".join(map(fmt, a.tolist())) + "]")
            else:
                parts.append("[" + ",".join(fmt(v) if k else "null"
                                            for v, k in zip(a.tolist(), ok.tolist(),
                                                            strict=True)) + "]")
        return "[" + ",".join(parts) + "]"


def _hex(color: str) -> str:
    from matplotlib.colors import to_hex  # lazy: only where a report is written

    try:
        return to_hex(color)
    except ValueError:
        return "#666666"


def _name(c: str) -> str:
    return CONTROLLERS[c].label if c in CONTROLLERS else c


def _color(c: str, i: int = 0) -> str:
    return _hex(CONTROLLERS[c].color) if c in CONTROLLERS else _PALETTE[i % len(_PALETTE)]


def controller_colors(names: Sequence[str]) -> dict[str, str]:
    """Trace colour (``#rrggbb``) of each controller: the registry's
    (:mod:`tandemarm.sim.controllers`), a palette colour for others."""
    return {c: _color(c, i) for i, c in enumerate(names)}


def _stride(n: int) -> int:
    return max(1, math.ceil(n / MAX_POINTS))


def _decimate(y: np.ndarray, k: int) -> np.ndarray:
    idx = np.arange(0, y.shape[0], k)
    if idx[-1] != y.shape[0] - 1:
        idx = np.append(idx, y.shape[0] - 1)
    return y[idx]


class _Run:
    """One trajectory prepared for the page: decimated time axis, cut after divergence."""

    def __init__(self, store: ArrayStore, key: tuple[str, ...], tr: Mapping[str, Any]) -> None:
        self.store, self.key, self.tr = store, key, tr
        self.n = int(np.shape(tr["t"])[0])
        self.k = _stride(self.n)
        self.div = divergence_index(tr)
        self.div_t = divergence_time(tr)
        self.t = store.add(_decimate(np.asarray(tr["t"], dtype=float), self.k), ("t", *key))

    def series(self, y: Any, tag: str | None = None, cut: bool = True) -> dict[str, int]:
        y = np.array(np.asarray(y, dtype=float)[:self.n], dtype=float)
        if cut and self.div is not None:
            y[self.div + 1:] = np.nan
        key = None if tag is None else (tag, *self.key)
        return self.store.add(_decimate(y, self.k), key)

    def state(self, i: int) -> np.ndarray:
        return np.asarray(self.tr["x"], dtype=float)[:self.n, i]


def _grid(rows: int, cols: int, *, vgap: float = 0.07, hgap: float = 0.07,
          share_x: bool = True, widths: Sequence[float] | None = None) -> tuple[dict, list]:
    """Layout axes of a rows × cols grid and the (xref, yref) of each cell, row-major."""
    widths = list(widths or [1.0] * cols)
    tot = sum(widths)
    avail_w = 1.0 - hgap * (cols - 1)
    h = (1.0 - vgap * (rows - 1)) / rows
    layout: dict[str, Any] = {}
    cells = []
    x0s, acc = [], 0.0
    for w in widths:
        x0s.append(acc)
        acc += avail_w * w / tot + hgap
    for r in range(rows):
        for c in range(cols):
            k = r * cols + c + 1
            sx = "" if k == 1 else str(k)
            xd = [x0s[c], x0s[c] + avail_w * widths[c] / tot]
            top = 1.0 - r * (h + vgap)
            layout[f"xaxis{sx}"] = {"domain": xd, "anchor": f"y{sx}", "showgrid": True,
                                    "zeroline": False}
            layout[f"yaxis{sx}"] = {"domain": [top - h, top], "anchor": f"x{sx}",
                                    "zeroline": False}
            if share_x and r > 0:
                layout[f"xaxis{sx}"]["matches"] = "x" if c == 0 else f"x{c + 1}"
            cells.append((f"x{sx}", f"y{sx}"))
    return layout, cells


def _axis_key(ref: str) -> str:
    return ref[0] + "axis" + ref[1:]


def _fig(title: str, traces: list, layout: dict, height: int, kind: str) -> dict[str, Any]:
    base = {"margin": {"l": 60, "r": 20, "t": 50, "b": 80}, "hovermode": "x unified",
            # below the axes' titles, at the foot of the figure
            "legend": {"groupclick": "togglegroup", "orientation": "h", "yref": "container",
                       "y": 0.0, "yanchor": "bottom"},
            "title": {"text": title, "font": {"size": 14}}}
    return {"title": title, "kind": kind, "traces": traces, "layout": base | layout,
            "height": height}


def _line(x, y, name: str, color: str, cell: tuple[str, str], *, group: str,
          show: bool, dash: str | None = None, width: float = 1.3) -> dict[str, Any]:
    line: dict[str, Any] = {"color": color, "width": width}
    if dash:
        line["dash"] = dash
    return {"type": "scatter", "mode": "lines", "x": x, "y": y, "name": name,
            "legendgroup": group, "showlegend": show, "line": line, "xaxis": cell[0],
            "yaxis": cell[1], "hovertemplate": "%{y:.4g}"}


def _label(c: str, run: _Run, extra: str = "") -> str:
    s = _name(c) + extra
    return s + (f" (diverged at t = {run.div_t:.2f} s)" if run.div_t is not None else "")


def _runs_of(result: Any, label: str, store: ArrayStore, name: str) -> list[tuple[str, _Run]]:
    return [(c, _Run(store, (name, label, c), result.traj[(label, c)]))
            for c in result.controllers if (label, c) in result.traj]


def _title(result: Any, what: str) -> str:
    return f"Scenario {result.scenario.name}: {what} — gains: {result.gains}"


def _pose_fig(result: Any, store: ArrayStore, label_of, title: str, grid: tuple[int, int],
              kind: str) -> dict[str, Any]:
    name = result.scenario.name
    layout, cells = _grid(*grid)
    traces: list = []
    shown: set[str] = set()
    ref_shown = False
    for (axis, i, ylab, scale), cell in zip(_AXES, cells, strict=True):
        label = label_of(axis)
        runs = _runs_of(result, label, store, name) if label else []
        layout[_axis_key(cell[1])]["title"] = {"text": ylab}
        if not runs:
            continue
        ref = np.asarray(runs[0][1].tr["p_ref"], dtype=float)[:, min(i, 3)] * scale
        traces.append(_line(runs[0][1].t, runs[0][1].series(ref, cut=False), "reference",
                            "black", cell, group="reference", show=not ref_shown, dash="dash"))
        ref_shown = True
        for j, (c, run) in enumerate(runs):
            traces.append(_line(run.t, run.series(run.state(i) * scale), _label(c, run),
                                _color(c, j), cell, group=c, show=c not in shown))
            shown.add(c)
        layout[_axis_key(cell[0])]["title"] = {"text": "t (s)"} if cell in cells[-2:] else {}
    return _fig(_title(result, title), traces, layout, 180 * grid[0] + 150, kind)


def _joints_fig(result: Any, store: ArrayStore, label: str) -> dict[str, Any]:
    name = result.scenario.name
    layout, cells = _grid(3, 1)
    runs = _runs_of(result, label, store, name)
    traces: list = []
    for j, cell in enumerate(cells):
        layout[_axis_key(cell[1])]["title"] = {"text": f"q{j + 1} (deg)"}
        if not runs:
            continue
        ref = np.degrees(np.asarray(runs[0][1].tr["q_ref"], dtype=float)[:, j])
        traces.append(_line(runs[0][1].t, runs[0][1].series(ref, cut=False), "reference",
                            "black", cell, group="reference", show=j == 0, dash="dash"))
        for i, (c, run) in enumerate(runs):
            traces.append(_line(run.t, run.series(np.degrees(run.state(12 + j))),
                                _label(c, run), _color(c, i), cell, group=c, show=j == 0))
    layout["xaxis3"]["title"] = {"text": "t (s)"}
    return _fig(_title(result, "joint motions (cf. paper Fig. 18)"), traces, layout, 650,
                "joints")


def _disturbance_fig(result: Any, store: ArrayStore, label: str, ctrl: str) -> dict[str, Any]:
    name = result.scenario.name
    run = _Run(store, (name, label, ctrl), result.traj[(label, ctrl)])
    layout, cells = _grid(6, 2, vgap=0.03)
    traces: list = []
    series = (("f_hat", "f̂ (L1 estimate)", "#d62728", None),
              ("f_lumped", "lumped disturbance", "black", "dash"),
              ("f_arm", "arm's true disturbance", "#2ca02c", None))
    for i, (ax, unit) in enumerate(_L1_ROWS):
        cell, cell_e = cells[2 * i], cells[2 * i + 1]
        layout[_axis_key(cell[1])]["title"] = {"text": f"f_{ax} ({unit})"}
        layout[_axis_key(cell_e[1])]["title"] = {"text": f"error ({unit})"}
        for key, lab, col, dash in series:
            if key in run.tr:
                y = np.asarray(run.tr[key], dtype=float)[:, i]
                traces.append(_line(run.t, run.series(y), lab, col, cell, group=key,
                                    show=i == 0, dash=dash))
        if "f_hat" in run.tr and "f_lumped" in run.tr:
            e = (np.asarray(run.tr["f_hat"], dtype=float)[:, i]
                 - np.asarray(run.tr["f_lumped"], dtype=float)[:, i])
            traces.append(_line(run.t, run.series(e), "f̂ − lumped", "#9467bd", cell_e,
                                group="error", show=i == 0))
    layout["xaxis11"]["title"] = {"text": "t (s)"}
    layout["xaxis12"]["title"] = {"text": "t (s)"}
    return _fig(_title(result, f"disturbance estimation, {_label(ctrl, run)} (cf. paper "
                               "Fig. 19)"), traces, layout, 1040, "disturbance")


_PAPER_FIG = {"3.1": 20, "3.2": 21, "3.3": 22}


def _ee_fig(result: Any, store: ArrayStore, label: str) -> dict[str, Any]:
    name = result.scenario.name
    runs = [(c, r) for c, r in _runs_of(result, label, store, name) if "ee" in r.tr]
    layout, cells = _grid(3, 2, widths=(1.6, 1.0), share_x=False)
    for r in (1, 2):  # the time panels share their axis
        layout[_axis_key(cells[2 * r][0])]["matches"] = "x"
    # right column: the Y–Z path over rows 1–2, the error norm in row 3
    top = layout["yaxis2"]["domain"][1]
    layout["yaxis2"]["domain"] = [layout["yaxis4"]["domain"][0] + 0.05, top]  # room: x title
    del layout["xaxis4"], layout["yaxis4"]
    traces: list = []
    ref_run = next((r for _, r in runs if "ee_ref" in r.tr), None)
    claim = result.metrics.get("paper_ee_error_m") if isinstance(result.metrics, Mapping) else None
    for k in range(3):
        cell = cells[2 * k]
        layout[_axis_key(cell[1])]["title"] = {
            "text": f"gripper {'xyz'[k]} (m{', down +' if k == 2 else ''})"}
        if ref_run is not None:
            ref = np.asarray(ref_run.tr["ee_ref"], dtype=float)[:, k]
            traces.append(_line(ref_run.t, ref_run.series(ref, cut=False), "reference",
                                "black", cell, group="reference", show=k == 0, dash="dash"))
        for i, (c, run) in enumerate(runs):
            y = np.asarray(run.tr["ee"], dtype=float)[:, k]
            traces.append(_line(run.t, run.series(y, f"ee{k}"), _label(c, run), _color(c, i),
                                cell, group=c, show=k == 0))
    layout["xaxis5"]["title"] = {"text": "t (s)"}
    path = cells[1]
    layout["yaxis2"].update(title={"text": "gripper z (m, down +)"}, autorange="reversed")
    layout["xaxis2"]["title"] = {"text": "gripper y (m)"}
    if ref_run is not None:
        ref = np.asarray(ref_run.tr["ee_ref"], dtype=float)
        traces.append(_line(ref_run.series(ref[:, 1], "ref1", cut=False),
                            ref_run.series(ref[:, 2], "ref2", cut=False), "reference", "black",
                            path, group="reference", show=False, dash="dash"))
    for i, (c, run) in enumerate(runs):
        traces.append(_line(run.series(run.tr["ee"][:, 1], "ee1"),
                            run.series(run.tr["ee"][:, 2], "ee2"), _name(c), _color(c, i), path,
                            group=c, show=False))
    norm = cells[5]
    layout[_axis_key(norm[1])].update(type="log", title={"text": "‖gripper error‖ (m)"})
    layout[_axis_key(norm[0])]["title"] = {"text": "t (s)"}
    if ref_run is not None:
        ref = np.asarray(ref_run.tr["ee_ref"], dtype=float)
        for i, (c, run) in enumerate(runs):
            e = np.linalg.norm(np.asarray(run.tr["ee"], dtype=float)[:run.n] - ref[:run.n],
                               axis=1)
            traces.append(_line(run.t, run.series(e), _name(c), _color(c, i), norm, group=c,
                                show=False))
        if isinstance(claim, int | float) and not isinstance(claim, bool):
            x = ref_run.series(np.asarray(ref_run.tr["t"], dtype=float)[[0, -1]], cut=False)
            traces.append(_line(x, store.add([claim, claim]), f"paper: {claim:g} m", "#555555",
                                norm, group="paper", show=True, dash="dot"))
    fig_no = _PAPER_FIG.get(name)
    which = f", run '{label}'" if len(result.scenario.runs) > 1 else ""
    cf = f" (cf. paper Fig. {fig_no})" if fig_no else ""
    f = _fig(_title(result, result.scenario.title + which + cf), traces, layout, 680,
             "end_effector")
    # traces on the path panel are drawn with markers-free lines: x is y, not time
    f["layout"]["hovermode"] = "closest"
    return f


def _actuator_fig(result: Any, store: ArrayStore, label: str, limits: Any) -> dict[str, Any]:
    name = result.scenario.name
    runs = _runs_of(result, label, store, name)
    ncol = max(1, len(runs))
    layout, cells = _grid(3, ncol, hgap=0.04)
    rpm = 30.0 / math.pi
    rows = (("omega", rpm, "rotor speed (rpm)", ("fu", "fl", "ru", "rl"),
             None if limits is None else (limits.omega_min * rpm, limits.omega_max * rpm)),
            ("delta", 180.0 / math.pi, "vane angle (deg)", ("front", "rear"),
             None if limits is None else (-math.degrees(limits.delta_max),
                                          math.degrees(limits.delta_max))),
            ("tau", 1.0, "joint torque (N m)", ("j1", "j2", "j3"),
             None if limits is None else (-limits.torque_max, limits.torque_max)))
    traces: list = []
    annotations = []
    for col, (c, run) in enumerate(runs):
        for row, (key, scale, ylab, comps, lim) in enumerate(rows):
            cell = cells[row * ncol + col]
            if col == 0:
                layout[_axis_key(cell[1])]["title"] = {"text": ylab}
            if key not in run.tr:
                continue
            v = np.asarray(run.tr[key], dtype=float) * scale
            for j in range(v.shape[1]):
                comp = comps[j] if j < len(comps) else str(j)
                traces.append(_line(run.t, run.series(v[:, j]), comp, _PALETTE[j], cell,
                                    group=comp, show=col == 0, width=1.0))
            if lim is not None:
                x = run.series(np.asarray(run.tr["t"], dtype=float)[[0, -1]], cut=False)
                for b in lim:
                    traces.append(_line(x, store.add([b, b]), "limit", "black", cell,
                                        group="limit", show=col == 0 and row == 0 and b == lim[0],
                                        dash="dot", width=1.0))
        xa = layout[_axis_key(cells[col][0])]
        annotations.append({"text": _label(c, run), "xref": "paper", "yref": "paper",
                            "x": float(np.mean(xa["domain"])), "y": 1.0, "yanchor": "bottom",
                            "showarrow": False, "font": {"size": 11}})
        layout[_axis_key(cells[2 * ncol + col][0])]["title"] = {"text": "t (s)"}
    layout["annotations"] = annotations
    f = _fig(_title(result, f"actuator usage, run '{label}' (limits dotted)"), traces, layout,
             650, "actuators")
    f["layout"]["margin"]["t"] = 70
    return f


def scenario_figures(result: Any, store: ArrayStore, limits: Any = None) -> list[dict[str, Any]]:
    """The interactive figures of one scenario result (module docstring).

    Parameters
    ----------
    result : ScenarioResult
        As :func:`tandemarm.sim.io.load_result` reads it back (any scenario, any
        controllers).
    store : ArrayStore
        Where the figures' arrays go.
    limits : tandemarm.sim.figures.ActuatorLimits, optional
        Drawn dotted in the actuator figures (rotor speed [rad/s], vane [rad], torque
        [N m]); none drawn if None.

    Returns
    -------
    list of dict
        Figure specifications; for scenario 1 the step responses (Fig. 16), for a one-run
        scenario with position references the tracking (Fig. 17), joints (Fig. 18) and, with
        an L1 estimate, the disturbance (Fig. 19); for every run with a gripper reference
        its end-effector figure (Figs 20–22); for every run its actuator usage.
    """
    with np.errstate(all="ignore"):
        return _scenario_figures(result, store, limits)


def _scenario_figures(result: Any, store: ArrayStore, limits: Any) -> list[dict[str, Any]]:
    labels = [r.label for r in result.scenario.runs]
    figs = []
    steps = {ax: next((lb for lb in labels if lb == f"{ax} step"), None) for ax, *_ in _AXES}
    has_ee = {lb: any("ee_ref" in tr and "ee" in tr for (l2, _), tr in result.traj.items()
                      if l2 == lb) for lb in labels}
    if any(steps.values()):
        figs.append(_pose_fig(result, store, steps.get, "step responses (cf. paper Fig. 16)",
                              (2, 2), "steps"))
    elif labels and not any(has_ee.values()):
        figs.append(_pose_fig(result, store, lambda ax: labels[0],
                              "platform position and heading (cf. paper Fig. 17)", (4, 1),
                              "tracking"))
        figs.append(_joints_fig(result, store, labels[0]))
        for c in result.controllers:
            tr = result.traj.get((labels[0], c), {})
            if "f_hat" in tr and np.any(np.asarray(tr["f_hat"]) != 0):
                figs.append(_disturbance_fig(result, store, labels[0], c))
                break
    for lb in labels:
        if has_ee[lb]:
            figs.append(_ee_fig(result, store, lb))
    for lb in labels:
        figs.append(_actuator_fig(result, store, lb, limits))
    return figs


def campaign_figures(rows: Mapping[str, np.ndarray], tables: Mapping[str, Any],
                     store: ArrayStore) -> list[dict[str, Any]]:
    """A campaign's distributions (one box per controller and metric, every flown run a
    point, runs that lost control marked ×) and the sensitivity of its primary metric (the
    Spearman ρ of each draw, dimensionless, with its interval), from
    :func:`tandemarm.campaign.summary.load_rows` and ``summary.json``.

    Parameters
    ----------
    rows : mapping column → array
        The campaign's rows.
    tables : mapping
        :attr:`tandemarm.campaign.summary.Summary.tables` (``summary.json``).
    store : ArrayStore

    Returns
    -------
    list of dict
    """
    cs = list(tables.get("controllers_order") or [])
    names = [n for n in tables.get("metrics", []) if n in rows]
    figs = []
    if names and cs:
        ncol = min(3, len(names))
        nrow = math.ceil(len(names) / ncol)
        layout, cells = _grid(nrow, ncol, share_x=False, vgap=0.3 / nrow)
        ctrl = np.asarray(rows["controller"]).astype(str)
        n = ctrl.size
        error = np.asarray(rows.get("error", np.full(n, "", dtype=object))).astype(str)
        lost = np.asarray(rows.get("lost", np.zeros(n, dtype=bool))).astype(bool)
        index = np.asarray(rows.get("index", np.arange(n)))
        traces: list = []
        annotations = []
        for m_i, (name, cell) in enumerate(zip(names, cells, strict=False)):
            meta = tables["controllers"][cs[0]]["metrics"].get(name, {})
            x_all = np.asarray(rows[name], dtype=float)
            for i, c in enumerate(cs):
                sel = (ctrl == c) & (error == "") & np.isfinite(x_all)
                if not sel.any():
                    continue
                traces.append({"type": "box", "y": store.add(x_all[sel]), "name": _name(c),
                               "legendgroup": c, "showlegend": m_i == 0,
                               "marker": {"color": _color(c, i), "size": 4},
                               "boxpoints": "all", "jitter": 0.4, "pointpos": 0,
                               "text": [f"run {int(k)}" + (" (lost control)" if lo else "")
                                        for k, lo in zip(index[sel], lost[sel], strict=True)],
                               "hovertemplate": "%{text}: %{y:.4g}", "xaxis": cell[0],
                               "yaxis": cell[1]})
                if (lost & sel).any():
                    traces.append({"type": "scatter", "mode": "markers",
                                   "x": [_name(c)] * int((lost & sel).sum()),
                                   "y": store.add(x_all[lost & sel]), "name": "lost control",
                                   "legendgroup": "lost", "showlegend": False,
                                   "marker": {"symbol": "x", "color": "#d62728", "size": 8},
                                   "xaxis": cell[0], "yaxis": cell[1],
                                   "hovertemplate": "lost control: %{y:.4g}"})
            ya = layout[_axis_key(cell[1])]
            ya["title"] = {"text": f"{name} ({meta.get('unit', '')})"}
            pos = x_all[np.isfinite(x_all) & (x_all > 0)]
            if pos.size >= 2 and pos.max() >= 100 * pos.min() and pos.size == np.isfinite(
                    x_all).sum():
                ya["type"] = "log"
            xa = layout[_axis_key(cell[0])]
            text = meta.get("text", name) + (" (primary)" if name == tables.get("primary")
                                             else "")
            annotations.append({"text": "<br>".join(textwrap.wrap(text, 48)), "xref": "paper",
                "yref": "paper", "x": float(np.mean(xa["domain"])),
                "y": float(ya["domain"][1]), "yanchor": "bottom", "showarrow": False,
                "font": {"size": 10}})
        layout["annotations"] = annotations
        state = "" if tables.get("complete", True) else (
            f" — incomplete: {tables.get('rows')} of {tables.get('expected')} rows")
        f = _fig(f"Campaign, mission {tables.get('mission')}: metric distributions per "
                 f"controller (flown runs){state}", traces, layout, 300 * nrow + 120,
                 "campaign_distributions")
        f["layout"]["hovermode"] = "closest"
        figs.append(f)
    sens = tables.get("sensitivity") or {}
    done = [c for c in cs if c in (sens.get("controllers") or {})]
    if done:
        layout, cells = _grid(1, len(done), share_x=False)
        traces = []
        for i, (c, cell) in enumerate(zip(done, cells, strict=True)):
            res = sens["controllers"][c]
            qs = list(res)
            rho = [res[q]["value"] for q in qs]
            lo = [res[q]["value"] - res[q]["low"] for q in qs]
            hi = [res[q]["high"] - res[q]["value"] for q in qs]
            traces.append({"type": "bar", "orientation": "h", "x": rho, "y": qs,
                           "name": _name(c), "marker": {"color": _color(c, i)},
                           "error_x": {"type": "data", "symmetric": False, "array": hi,
                                       "arrayminus": lo},
                           "xaxis": cell[0], "yaxis": cell[1],
                           "hovertemplate": "%{y}: ρ = %{x:.3f}"})
            layout[_axis_key(cell[0])].update(range=[-1.05, 1.05], title={
                "text": f"Spearman ρ with {sens.get('metric')} (–)"})
        f = _fig(f"Campaign, mission {tables.get('mission')}: sensitivity of "
                 f"{sens.get('metric')} to the draws", traces, layout, 160 + 40 * max(
                     len(sens['controllers'][c]) for c in done), "campaign_sensitivity")
        f["layout"]["hovermode"] = "closest"
        figs.append(f)
    return figs
