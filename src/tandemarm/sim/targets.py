"""The targets of tandemarm's whole-body controller (issue 13), over seeds and model errors.

:data:`TARGETS` lists each figure of merit, where it comes from in a scenario's metrics
(:func:`tandemarm.sim.metrics.scenario_metrics`) and its bound. :func:`target_values` reads
them off one run of the scenarios (``reproduce``'s seed-0 table); :data:`CORNERS` is the box
of model errors of the robustness check (the controllers keep their nominal design: the plant
is what is wrong); :func:`render_targets` writes the table: per controller the median over the
seeds and the worst seed, and whether the median meets the bound. Flying the targets over
seeds and corners is :mod:`tandemarm.campaign.targets`' (``tandemarm targets``, as campaigns;
docs/simulation.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tandemarm.params import to_dict
from tandemarm.sim.controllers import CONTROLLERS
from tandemarm.sim.metrics import get_nested, lost_runs

__all__ = ["CORNERS", "TARGETS", "Target", "corner_params", "render_targets", "target_values"]


@dataclass(frozen=True)
class Target:
    """One figure of merit: ``key`` (table row), the scenario, a description, the bound
    (value ≤ bound; for ``lost`` the count of runs that lost control must be 0) and the
    unit."""

    key: str
    scenario: str
    text: str
    bound: float
    unit: str


TARGETS = (
    Target("3.1 max", "3.1", "3.1 gripper error, max", 0.01, "m"),
    Target("3.1 rms", "3.1", "3.1 gripper error, RMS", 0.004, "m"),
    Target("3.2 max", "3.2", "3.2 (+100 g at 1 s) gripper error, max", 0.02, "m"),
    Target("3.2 rms", "3.2", "3.2 gripper error, RMS", 0.006, "m"),
    Target("3.3 max", "3.3", "3.3 light turbulence gripper error, max", 0.10, "m"),
    Target("3.3 rms", "3.3", "3.3 gripper error, RMS", 0.03, "m"),
    Target("3.3 side gust", "3.3", "3.3 light: largest gust across the heading (reported)",
           math.inf, "m/s"),
    Target("3.3 moderate max", "3.3 moderate", "3.3 moderate turbulence, max (reported)",
           math.inf, "m"),
    Target("3.3 moderate rms", "3.3 moderate", "3.3 moderate turbulence, RMS (reported)",
           math.inf, "m"),
    Target("2 x", "2", "2 RMSE x", 0.02, "m"),
    Target("2 y", "2", "2 RMSE y", 0.08, "m"),
    Target("2 z", "2", "2 RMSE z", 0.02, "m"),
    Target("2 psi", "2", "2 RMSE ψ", 1.0, "deg"),
    Target("2 governor", "2", "2 joint reference reshaped (share of samples)", math.inf, "-"),
    Target("1 x", "1", "1 t5% x", 2.0, "s"),
    Target("1 y", "1", "1 t5% y", 2.5, "s"),
    Target("1 z", "1", "1 t5% z", 1.5, "s"),
    Target("1 psi", "1", "1 t5% ψ", 1.5, "s"),
    Target("1 overshoot", "1", "1 overshoot, largest axis", 5.0, "%"),
    Target("1 ss", "1", "1 steady error, largest axis (ψ: 1° counted as 1 cm)", 0.005, "m"),
    Target("4 displacement", "4", "4 gripper displaced by the 2 N push, worst run", 0.02, "m"),
    Target("4 recovery", "4", "4 back within 5 mm after the onset, worst run", 2.0, "s"),
    Target("lost", "*", "runs that lost control (every scenario flown, light turbulence)", 0.0,
           "runs"),
    Target("3.3 moderate lost", "3.3 moderate",
           "3.3 moderate turbulence: runs that lost control (reported)", math.inf, "runs"),
)


def target_values(metrics: Mapping[str, Mapping[str, Any]], controller: str
                  ) -> dict[str, float]:
    """The figures of :data:`TARGETS` for ``controller`` from one run of the scenarios
    (``metrics[name]`` as :func:`~tandemarm.sim.metrics.scenario_metrics` returns);
    scenarios not present give no entry."""
    out: dict[str, float] = {}
    lost = {"": 0, " moderate": 0}
    for name, _, c, _ in lost_runs(metrics):
        if c == controller:
            lost[" moderate" if name.endswith("moderate") else ""] += 1
    out["lost"] = float(lost[""])
    if any(name.endswith("moderate") for name in metrics):
        out["3.3 moderate lost"] = float(lost[" moderate"])

    def run(name, *keys):
        m = metrics.get(name)
        if m is None:
            return None
        lab = next(iter(m["runs"]))
        return get_nested(m, "runs", lab, controller, *keys)

    for name in ("3.1", "3.2", "3.3", "3.3 moderate"):
        e = run(name, "ee_error")
        if e:
            out[f"{name} max"] = float(e["max_norm_m"])
            out[f"{name} rms"] = float(e["rms_norm_m"])
    g = run("3.3", "wind", "max_side_m_s")
    if g is not None:
        out["3.3 side gust"] = float(g)
    r = run("2", "rmse")
    if r:
        out.update({"2 x": r["x"], "2 y": r["y"], "2 z": r["z"], "2 psi": r["psi_deg"]})
        gov = run("2", "limits", "governor_reshaped_fraction")
        out["2 governor"] = float(gov) if gov is not None else 0.0
    m1 = metrics.get("1")
    if m1:
        over, ss = [], []
        for ax in ("x", "y", "z", "psi"):
            st = get_nested(m1, "runs", f"{ax} step", controller, "step")
            if st is None:
                continue
            out[f"1 {ax}"] = float(st["response_time_5pct_s"])
            over.append(float(st["overshoot_pct"]))
            e = abs(float(st["steady_state_error"]))
            ss.append(e / 100.0 if ax == "psi" else e)  # 1° counts as 1 cm
        if over:
            out["1 overshoot"], out["1 ss"] = max(over), max(ss)
    m4 = metrics.get("4")
    if m4:
        push = [get_nested(per, controller, "push") for per in m4["runs"].values()]
        push = [p for p in push if p]
        if push:
            out["4 displacement"] = max(float(p["max_displacement_m"]) for p in push)
            out["4 recovery"] = max(float(p["recovery_s"]) for p in push)
    return out


def _fmt(v: float, unit: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if math.isinf(v):
        return "∞"
    if unit == "m":
        return f"{1000 * v:.1f} mm" if abs(v) < 0.1 else f"{v:.3f} m"
    if unit == "runs":
        return f"{v:.0f}"
    if unit == "-":
        return f"{100 * v:.1f} %"
    return f"{v:.2f}"


def render_targets(values: Mapping[str, Sequence[Mapping[str, float]]],
                   bounded: str = "wbc", over: str = "seed") -> list[str]:
    """Markdown table: one row per target flown, per controller the median over the runs (seeds,
    or the corners of the model errors: ``over`` names them) and the worst one when there
    are several (the largest value; for ``lost``, the total), the bound, and whether
    ``bounded``'s median meets it."""
    ctrls = list(values)
    n = max((len(v) for v in values.values()), default=0)
    head = ["target", "bound"] + [_label(c) for c in ctrls] + [f"{_label(bounded)} meets it"]
    rows = []
    for t in TARGETS:
        if not any(t.key in v for vals in values.values() for v in vals):
            continue  # not flown here (e.g. moderate turbulence in a single run)
        row = [t.text, "—" if math.isinf(t.bound) else
               (f"{_fmt(t.bound, t.unit)}" if t.unit != "runs" else "0")]
        med_b = None
        for c in ctrls:
            vs = [v[t.key] for v in values[c] if t.key in v]
            if not vs:
                row.append("—")
                continue
            if t.unit == "runs":
                total = sum(vs)
                row.append(f"{total:.0f} in {len(vs)} {over}s" if n > 1 else f"{total:.0f}")
                if c == bounded:
                    med_b = total
                continue
            med = float(np.median(vs))
            worst = float(np.max(vs))
            row.append(_fmt(med, t.unit) + (f" ({_fmt(worst, t.unit)})" if n > 1 else ""))
            if c == bounded:
                med_b = med
        if med_b is None or math.isinf(t.bound):
            row.append("—")
        else:
            row.append("yes" if med_b <= t.bound + 1e-12 else "**no**")
        rows.append(row)
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    if n > 1:
        out += ["", f"Median over {n} {over}s (worst {over} in parentheses); sensor noise on."]
    return out


def _label(c: str) -> str:
    return CONTROLLERS[c].label if c in CONTROLLERS else c


#: Model errors of the robustness corners (issue 13): mass and inertia ±10 %, the duct's
#: deflection factor and thrust share ±20 %; every combination of the bounds.
CORNERS = {"vehicle.mass": 0.10, "vehicle.inertia": 0.10, "duct.k_t": 0.20,
           "duct.k_duct": 0.20}


def corner_params(params, signs: Mapping[str, int]):
    """``params`` with each quantity of :data:`CORNERS` scaled by 1 ± its bound (``signs``
    maps a name to +1 or −1; missing names are left nominal)."""
    raw = to_dict(params)
    over = {}
    for name, rel in CORNERS.items():
        s = signs.get(name, 0)
        if not s:
            continue
        group, field = name.split(".")
        over[name] = (np.asarray(raw[group][field]) * (1.0 + s * rel)).tolist()
    return params.replace(**over) if over else params
