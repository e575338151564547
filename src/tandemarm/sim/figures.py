"""Figures of the simulation study (paper section 4, Figs 16–22) and of actuator usage.

matplotlib with the Agg canvas on :class:`matplotlib.figure.Figure` objects (no ``pyplot``,
no global state); every figure is written to a PNG file atomically.

* :func:`plot_steps` (Fig. 16, scenario 1): x, y, z, ψ step responses, one panel per axis
  from its own step run, BC and AC overlaid, reference dashed;
* :func:`plot_tracking` (Fig. 17, scenario 2): x, y, z, ψ against time;
* :func:`plot_joints` (Fig. 18, scenario 2): joint angles q1–q3 [deg], reference and actual;
* :func:`plot_disturbance` (Fig. 19, scenario 2, AC): the L1 estimate f̂ against the lumped
  disturbance it estimates and the arm's true disturbance, and the estimation error, on
  u v w [m/s²] and p q r [rad/s²];
* :func:`plot_end_effector` (Figs 20–22, scenarios 3.1–3.3): gripper x, y, z in the earth
  frame against the reference, its path in the Y–Z plane and the 3-D error norm;
* :func:`plot_actuators`: rotor speeds [rpm], vane angles [deg] and joint torques [N m]
  with their limits (dotted) and the samples where a command was clipped (shaded).

Diverged runs (:func:`divergence_time`) are drawn up to where they are still finite, the
axes are limited to a window around the reference (noted in the panel when data leave it),
and the legend says ``diverged at t = … s``.
"""

from __future__ import annotations

import functools
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tandemarm.files import fixed_margins, new_figure, save_figure
from tandemarm.params import load_params
from tandemarm.sim.controllers import CONTROLLERS
from tandemarm.sim.envelope import LOST_CONTROL, trajectory_exit

__all__ = [
    "POSITION_BOUND_M",
    "TILT_BOUND_RAD",
    "ActuatorLimits",
    "actuator_limits",
    "divergence_index",
    "divergence_time",
    "figure_names",
    "plot_actuators",
    "plot_disturbance",
    "plot_end_effector",
    "plot_joints",
    "plot_steps",
    "plot_tracking",
    "write_figures",
]

#: A run counts as diverged where the vehicle is this far from the origin [m] (Euclidean) …
POSITION_BOUND_M = LOST_CONTROL.distance_m
#: … or rolled or pitched beyond this [rad] (flipped), or its state stopped being finite
#: (:data:`tandemarm.sim.envelope.LOST_CONTROL`, where the reasons for the numbers are).
TILT_BOUND_RAD = LOST_CONTROL.tilt_rad



def _color(ctrl: str, default: str = "0.4") -> str:
    """Trace colour of a registered controller (:mod:`tandemarm.sim.controllers`)."""
    c = CONTROLLERS.get(ctrl)
    return c.color if c is not None else default


def _name(ctrl: str) -> str:
    """Short label of a registered controller, the name itself otherwise."""
    c = CONTROLLERS.get(ctrl)
    return c.label if c is not None else ctrl
_DPI = 120
_PAPER_FIG = {"3.1": 20, "3.2": 21, "3.3": 22}
_AXES = (("x", 0, "x (m)", 1.0), ("y", 1, "y (m)", 1.0), ("z", 2, "z (m, down +)", 1.0),
         ("psi", 5, "ψ (deg)", 180.0 / math.pi))
_L1_ROWS = (("u", "m/s²"), ("v", "m/s²"), ("w", "m/s²"), ("p", "rad/s²"), ("q", "rad/s²"),
            ("r", "rad/s²"))


class ActuatorLimits(NamedTuple):
    """Actuator limits drawn in :func:`plot_actuators` (SI)."""

    omega_min: float  # rad/s, rotor speed
    omega_max: float  # rad/s
    delta_max: float  # rad, vane deflection (±)
    torque_max: float  # N m, joint torque (±, stall torque of the servo)


def actuator_limits(params=None) -> ActuatorLimits:
    """The limits of ``params`` (default :func:`tandemarm.params.load_params`)."""
    if params is None:
        params = load_params()
    mx = params.mixer
    return ActuatorLimits(float(mx.omega_min), float(mx.omega_max), float(mx.delta_max),
                          float(params.joint.torque_max))


# --------------------------------------------------------------------------- helpers


def divergence_index(tr: Mapping[str, np.ndarray]) -> int | None:
    """Index of the first sample at which a run is diverged, or None.

    Diverged: outside :data:`tandemarm.sim.envelope.LOST_CONTROL`
    (:func:`tandemarm.sim.envelope.trajectory_exit`, as :func:`tandemarm.sim.metrics.
    lost_control`): the loop flagged the state non-finite (``ok`` False), or the state at the
    sample is non-finite, farther than :data:`POSITION_BOUND_M` from the origin (Euclidean)
    or tilted beyond :data:`TILT_BOUND_RAD` in roll or pitch.
    """
    ex = trajectory_exit(tr, LOST_CONTROL)
    return None if ex is None else ex.index


def divergence_time(tr: Mapping[str, np.ndarray]) -> float | None:
    """Time [s] of the sample :func:`divergence_index` finds, or None."""
    k = divergence_index(tr)
    return None if k is None else float(np.asarray(tr["t"], dtype=float)[k])


def _trusted(tr: Mapping[str, np.ndarray], y: Any) -> np.ndarray:
    """``y`` up to where the run diverged (the part the axis limits are fitted to)."""
    y = np.asarray(y, dtype=float)
    k = divergence_index(tr)
    return y if k is None else y[:k + 1]


def _label(ctrl: str, tr: Mapping[str, np.ndarray], extra: str = "") -> str:
    s = _name(ctrl) + extra
    td = divergence_time(tr)
    return s + (f" (diverged at t = {td:.2f} s)" if td is not None else "")


def _finite(arrays: Sequence[Any]) -> np.ndarray:
    parts = [np.asarray(a, dtype=float).ravel() for a in arrays if a is not None]
    if not parts:
        return np.zeros(0)
    v = np.concatenate(parts)
    return v[np.isfinite(v)]


def _window(refs: Sequence[Any], data: Sequence[Any], floor: float, factor: float = 1.0,
            trusted: Sequence[Any] | None = None) -> tuple[tuple[float, float], bool]:
    """Axis limits and whether some data fall outside them.

    The base range is that of the references and the ``trusted`` data (the runs before
    they diverged; all of ``data`` by default), or, without references, the 0.5–99.5 %
    range of the trusted data; it is widened by ``factor`` times its span (at least
    ``floor``) and then narrowed to the data.
    """
    d = _finite(data)
    r = _finite(refs)
    tr = _finite(data if trusted is None else trusted)
    if r.size:
        both = np.concatenate([r, tr])
        lo_b, hi_b = float(both.min()), float(both.max())
    elif tr.size or d.size:
        lo_b, hi_b = (float(v) for v in np.percentile(tr if tr.size else d, [0.5, 99.5]))
    else:
        return (-floor, floor), False
    span = max(hi_b - lo_b, floor)
    wlo, whi = lo_b - factor * span, hi_b + factor * span
    lo, hi = lo_b, hi_b
    if d.size:
        lo, hi = max(min(lo, float(d.min())), wlo), min(max(hi, float(d.max())), whi)
    if hi - lo < floor:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * floor, mid + 0.5 * floor
    pad = 0.05 * (hi - lo)
    nonfinite = any(not np.all(np.isfinite(np.asarray(a, dtype=float))) for a in data
                    if a is not None)
    outside = bool(d.size and (d.min() < wlo or d.max() > whi)) or nonfinite
    return (lo - pad, hi + pad), outside


def _clip(y: Any, lim: tuple[float, float]) -> np.ndarray:
    """Values clipped just beyond the axis window, so off-scale lines leave the panel."""
    y = np.asarray(y, dtype=float)
    w = lim[1] - lim[0]
    with np.errstate(invalid="ignore"):
        return np.clip(y, lim[0] - 0.5 * w, lim[1] + 0.5 * w)


def _set_ylim(ax, refs: Sequence[Any], data: Sequence[Any], floor: float,
              trusted: Sequence[Any] | None = None) -> tuple[float, float]:
    lim, outside = _window(refs, data, floor, trusted=trusted)
    ax.set_ylim(*lim)
    if outside:
        ax.text(0.995, 0.97, "data off scale (clipped)", transform=ax.transAxes, ha="right",
                va="top", fontsize=7, color="0.35")
    return lim


def _mark_divergence(ax, ctrl: str, tr: Mapping[str, np.ndarray]) -> None:
    td = divergence_time(tr)
    if td is not None:
        ax.axvline(td, color=_color(ctrl, "0.3"), ls=":", lw=1.0)


def _title(result, what: str) -> str:
    sc = result.scenario
    return f"Scenario {sc.name}: {what or sc.title} — gains: {result.gains}"


def _run_label(result, prefix: str | None = None) -> str | None:
    labels = [r.label for r in result.scenario.runs]
    if prefix is None:
        return labels[0] if labels else None
    return next((lb for lb in labels if lb.startswith(prefix + " ") or lb == prefix), None)


def _trajs(result, label: str | None) -> list[tuple[str, dict[str, np.ndarray]]]:
    """(controller, trajectory) of run ``label``, BC first."""
    if label is None:
        return []
    order = list(result.controllers) or ["bc", "ac"]
    return [(c, result.traj[(label, c)]) for c in order if (label, c) in result.traj]


def _state(tr: Mapping[str, np.ndarray], i: int) -> np.ndarray:
    n = np.shape(tr["t"])[0]
    return np.asarray(tr["x"], dtype=float)[:n, i]


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")


def _metric(result, label: str, ctrl: str, *keys: str) -> Any:
    d: Any = result.metrics.get("runs", {}).get(label, {}).get(ctrl, {})
    for k in keys:
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d


def _pose_panels(result, axes, label_of) -> None:
    """x, y, z, ψ panels: reference dashed, BC/AC; ``label_of(axis)`` picks the run."""
    for ax, (name, i, ylabel, scale) in zip(axes, _AXES, strict=True):
        label = label_of(name)
        trs = _trajs(result, label)
        if not trs:
            _no_data(ax, f"no run for {name}")
            ax.set_ylabel(ylabel)
            continue
        t = np.asarray(trs[0][1]["t"], dtype=float)
        ref = np.asarray(trs[0][1]["p_ref"], dtype=float)[:, min(i, 3)] * scale
        data = [_state(tr, i) * scale for _, tr in trs]
        lim = _set_ylim(ax, [ref], data, floor=0.05 if scale == 1.0 else 2.0,
                        trusted=[_trusted(tr, y) for (_, tr), y in zip(trs, data, strict=True)])
        ax.plot(t, ref, "k--", lw=1.0, label="reference", zorder=3)
        for (c, tr), y in zip(trs, data, strict=True):
            t5 = _metric(result, label, c, "step", "response_time_5pct_s")
            extra = (f", t₅% = {t5:.2f} s" if isinstance(t5, (int, float)) and math.isfinite(t5)
                     else "")
            ax.plot(tr["t"], _clip(y, lim), color=_color(c), lw=1.2,
                    label=_label(c, tr, extra))
            _mark_divergence(ax, c, tr)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        _legend(ax)


# --------------------------------------------------------------------------- figures


def _quiet(fn: Callable[..., Path]) -> Callable[..., Path]:
    """Run a plotting function with NumPy's floating-point warnings off (diverged runs
    overflow on purpose)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Path:
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


@_quiet
def plot_steps(result, path: str | os.PathLike[str], *, dpi: int = _DPI) -> Path:
    """Fig. 16: step responses of x, y, z [m] and ψ [deg] of scenario 1, one panel per axis
    from its own step run (``"x step"`` …), BC and AC overlaid, reference dashed.

    Parameters
    ----------
    result : ScenarioResult
        Scenario ``"1"`` (runs labelled ``"<axis> step"``).
    path : path
        PNG file to write.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
        The file written.
    """
    fig = new_figure(11.0, 7.0)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    _pose_panels(result, axes, lambda name: _run_label(result, name))
    for ax in axes[2:]:
        ax.set_xlabel("t (s)")
    fig.suptitle(_title(result, "step responses (cf. paper Fig. 16)"))
    fixed_margins(fig)
    return save_figure(fig, path, dpi)


@_quiet
def plot_tracking(result, path: str | os.PathLike[str], *, dpi: int = _DPI) -> Path:
    """Fig. 17: x, y, z [m] and ψ [deg] against time of a one-run scenario (scenario 2),
    BC and AC, reference dashed.

    Parameters
    ----------
    result : ScenarioResult
    path : path
        PNG file to write.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
    """
    fig = new_figure(10.0, 9.0)
    axes = fig.subplots(4, 1, sharex=True)
    label = _run_label(result)
    _pose_panels(result, axes, lambda name: label)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_title(result, "platform position and heading (cf. paper Fig. 17)"))
    fixed_margins(fig)
    return save_figure(fig, path, dpi)


@_quiet
def plot_joints(result, path: str | os.PathLike[str], *, dpi: int = _DPI) -> Path:
    """Fig. 18: joint angles q1, q2, q3 [deg], reference dashed and actual for BC/AC.

    Parameters
    ----------
    result : ScenarioResult
    path : path
        PNG file to write.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
    """
    fig = new_figure(10.0, 7.5)
    axes = fig.subplots(3, 1, sharex=True)
    trs = _trajs(result, _run_label(result))
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"q{j + 1} (deg)")
        ax.grid(alpha=0.3)
        if not trs:
            _no_data(ax, "no run")
            continue
        t = np.asarray(trs[0][1]["t"], dtype=float)
        ref = np.degrees(np.asarray(trs[0][1]["q_ref"], dtype=float)[:, j])
        data = [np.degrees(_state(tr, 12 + j)) for _, tr in trs]
        lim = _set_ylim(ax, [ref], data, floor=5.0,
                        trusted=[_trusted(tr, y) for (_, tr), y in zip(trs, data, strict=True)])
        ax.plot(t, ref, "k--", lw=1.0, label="reference", zorder=3)
        for (c, tr), y in zip(trs, data, strict=True):
            ax.plot(tr["t"], _clip(y, lim), color=_color(c), lw=1.0, alpha=0.85,
                    label=_label(c, tr))
            _mark_divergence(ax, c, tr)
        _legend(ax)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_title(result, "joint motions (cf. paper Fig. 18)"))
    fixed_margins(fig)
    return save_figure(fig, path, dpi)


@_quiet
def plot_disturbance(result, path: str | os.PathLike[str], *, controller: str = "ac",
                     dpi: int = _DPI) -> Path:
    """Fig. 19: the L1 estimate f̂ against the lumped disturbance ``f_lumped`` (what f̂
    estimates) and the arm's true disturbance ``f_arm``, and the error f̂ − f_lumped, for
    u, v, w [m/s²] and p, q, r [rad/s²].

    Parameters
    ----------
    result : ScenarioResult
    path : path
        PNG file to write.
    controller : str
        Whose run (``"ac"``: the L1 loop is active; ``f_hat`` is zero for BC).
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        No run of ``controller`` in ``result``.
    """
    label = _run_label(result)
    if label is None or (label, controller) not in result.traj:
        raise ValueError(f"scenario {result.scenario.name}: no {controller!r} run to plot")
    tr = result.traj[(label, controller)]
    t = np.asarray(tr["t"], dtype=float)
    fig = new_figure(12.0, 11.0)
    axes = fig.subplots(len(_L1_ROWS), 2, sharex=True)
    series = (("f_hat", "f̂ (L1 estimate)", "tab:red", "-"),
              ("f_lumped", "lumped disturbance", "k", "--"),
              ("f_arm", "arm's true disturbance", "tab:green", "-"))
    for i, (name, unit) in enumerate(_L1_ROWS):
        ax, ax_e = axes[i]
        have = [(k, lab, col, ls) for k, lab, col, ls in series if k in tr]
        data = [np.asarray(tr[k], dtype=float)[:, i] for k, *_ in have]
        lim = _set_ylim(ax, [], data, floor=1e-3, trusted=[_trusted(tr, y) for y in data])
        for (_, lab, col, ls), y in zip(have, data, strict=True):
            ax.plot(t, _clip(y, lim), color=col, ls=ls, lw=1.0, label=lab)
        _mark_divergence(ax, controller, tr)
        ax.set_ylabel(f"f_{name} ({unit})")
        ax.grid(alpha=0.3)
        if i == 0:
            _legend(ax)
        if "f_hat" in tr and "f_lumped" in tr:
            e = np.asarray(tr["f_hat"], dtype=float)[:, i] - np.asarray(tr["f_lumped"],
                                                                        dtype=float)[:, i]
            lim_e = _set_ylim(ax_e, [], [e], floor=1e-3, trusted=[_trusted(tr, e)])
            ax_e.plot(t, _clip(e, lim_e), color="tab:purple", lw=1.0,
                      label="f̂ − lumped")
            if i == 0:
                _legend(ax_e)
        else:
            _no_data(ax_e, "no f̂ / lumped disturbance recorded")
        ax_e.set_ylabel(f"error ({unit})")
        ax_e.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    who = _label(controller, tr)
    fig.suptitle(_title(result, f"disturbance estimation, {who} (cf. paper Fig. 19)"))
    fixed_margins(fig)
    return save_figure(fig, path, dpi)


@_quiet
def plot_end_effector(result, path: str | os.PathLike[str], *, run: str | None = None,
                      dpi: int = _DPI) -> Path:
    """Figs 20–22: gripper x, y, z [m] in the earth frame against the reference (dashed),
    BC and AC; its path in the Y–Z plane; the 3-D error norm ‖ee − ee_ref‖ [m] with the
    paper's claimed error (dotted) where it gives one.

    Parameters
    ----------
    result : ScenarioResult
        A scenario with ``ee`` and ``ee_ref`` records (3.1–3.3, 4).
    path : path
        PNG file to write.
    run : str, optional
        Which run (default the first).
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
    """
    run = _run_label(result) if run is None else run
    fig = new_figure(13.0, 8.5)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax_t = [fig.add_subplot(gs[0, 0])]
    ax_t += [fig.add_subplot(gs[k, 0], sharex=ax_t[0]) for k in (1, 2)]
    ax_p = fig.add_subplot(gs[0:2, 1])
    ax_n = fig.add_subplot(gs[2, 1])
    trs = [(c, tr) for c, tr in _trajs(result, run) if "ee" in tr]
    ref_tr = next((tr for _, tr in trs if "ee_ref" in tr), None)
    ref = None if ref_tr is None else np.asarray(ref_tr["ee_ref"], dtype=float)
    for k, ax in enumerate(ax_t):
        ax.set_ylabel(f"gripper {'xyz'[k]} (m{', down +' if k == 2 else ''})")
        ax.grid(alpha=0.3)
        if not trs:
            _no_data(ax, "no end-effector record")
            continue
        data = [np.asarray(tr["ee"], dtype=float)[:, k] for _, tr in trs]
        lim = _set_ylim(ax, [] if ref is None else [ref[:, k]], data, floor=0.05,
                        trusted=[_trusted(tr, y) for (_, tr), y in zip(trs, data, strict=True)])
        if ref is not None:
            ax.plot(ref_tr["t"], ref[:, k], "k--", lw=1.0, label="reference", zorder=3)
        for (c, tr), y in zip(trs, data, strict=True):
            ax.plot(tr["t"], _clip(y, lim), color=_color(c), lw=1.1, label=_label(c, tr))
            _mark_divergence(ax, c, tr)
        if k == 0:
            _legend(ax)
    ax_t[-1].set_xlabel("t (s)")
    # path in the Y–Z plane (z down: the axis is inverted so up is up)
    if trs:
        ys = [np.asarray(tr["ee"], dtype=float)[:, 1] for _, tr in trs]
        zs = [np.asarray(tr["ee"], dtype=float)[:, 2] for _, tr in trs]
        rr = [] if ref is None else [ref[:, 1]]
        rz = [] if ref is None else [ref[:, 2]]
        ly, out_y = _window(rr, ys, 0.05, trusted=[_trusted(tr, y)
                                                   for (_, tr), y in zip(trs, ys, strict=True)])
        lz, out_z = _window(rz, zs, 0.05, trusted=[_trusted(tr, z)
                                                   for (_, tr), z in zip(trs, zs, strict=True)])
        if ref is not None:
            ax_p.plot(ref[:, 1], ref[:, 2], "k--", lw=1.0, label="reference", zorder=3)
        for (c, tr), y, z in zip(trs, ys, zs, strict=True):
            ax_p.plot(_clip(y, ly), _clip(z, lz), color=_color(c), lw=1.0,
                      label=_label(c, tr))
        ax_p.set_xlim(*ly)
        ax_p.set_ylim(lz[1], lz[0])
        if out_y or out_z:
            ax_p.text(0.995, 0.97, "data off scale (clipped)", transform=ax_p.transAxes,
                      ha="right", va="top", fontsize=7, color="0.35")
        _legend(ax_p)
    else:
        _no_data(ax_p, "no end-effector record")
    ax_p.set_xlabel("gripper y (m)")
    ax_p.set_ylabel("gripper z (m, down +; axis up = up)")
    ax_p.set_title("path in the Y–Z plane", fontsize=9)
    ax_p.grid(alpha=0.3)
    # error norm
    if ref is not None and trs:
        norms = [np.linalg.norm(np.asarray(tr["ee"], dtype=float) - ref, axis=1)
                 for _, tr in trs]
        claim = result.metrics.get("paper_ee_error_m")
        claim = claim if isinstance(claim, (int, float)) else None
        # logarithmic: millimetres and metres side by side
        top = max([float(np.nanmax(_trusted(tr, e))) for (_, tr), e in zip(trs, norms,
                                                                             strict=True)]
                  + [claim or 0.0, 1e-3])
        lim = (1e-4, min(10.0 ** math.ceil(math.log10(top * 1.05)), 1e2))
        ax_n.set_yscale("log")
        ax_n.set_ylim(*lim)
        for (c, tr), e in zip(trs, norms, strict=True):
            ax_n.plot(tr["t"], np.clip(e, lim[0], lim[1] * 1.5), color=_color(c), lw=1.0,
                      label=_name(c))
            _mark_divergence(ax_n, c, tr)
        if claim:
            ax_n.axhline(claim, color="0.3", ls=":", lw=1.0, label=f"paper: {claim:g} m")
        _legend(ax_n)
    else:
        _no_data(ax_n, "no end-effector reference")
    ax_n.set_xlabel("t (s)")
    ax_n.set_ylabel("‖gripper error‖ (m)")
    ax_n.grid(alpha=0.3)
    fig_no = _PAPER_FIG.get(result.scenario.name)
    cf = f" (cf. paper Fig. {fig_no})" if fig_no else ""
    which = f", run '{run}'" if len(result.scenario.runs) > 1 else ""
    fig.suptitle(_title(result, result.scenario.title + which + cf))
    fixed_margins(fig, hgap=0.65)  # every left panel has its time axis labelled
    return save_figure(fig, path, dpi)


@_quiet
def plot_actuators(result, path: str | os.PathLike[str], *, run: str | None = None,
                   limits: ActuatorLimits | None = None, dpi: int = _DPI) -> Path:
    """Actuator usage of one run: rotor speeds [rpm], vane angles [deg] and joint torques
    [N m], one column per controller, limits dotted, clipped samples shaded.

    Parameters
    ----------
    result : ScenarioResult
    path : path
        PNG file to write.
    run : str, optional
        Run label; default the scenario's first run.
    limits : ActuatorLimits, optional
        Default :func:`actuator_limits` of the default parameters.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
    """
    lim_a = actuator_limits() if limits is None else limits
    label = _run_label(result) if run is None else run
    trs = _trajs(result, label)
    ncol = max(1, len(trs))
    fig = new_figure(6.0 * ncol + 1.0, 8.0)
    axes = np.asarray(fig.subplots(3, ncol, sharex=True, squeeze=False))
    rpm = 30.0 / math.pi
    rows = (("omega", "sat_omega", rpm, "rotor speed (rpm)", ("fu", "fl", "ru", "rl"),
             (lim_a.omega_min * rpm, lim_a.omega_max * rpm), 50.0),
            ("delta", "sat_delta", 180.0 / math.pi, "vane angle (deg)", ("front", "rear"),
             (-math.degrees(lim_a.delta_max), math.degrees(lim_a.delta_max)), 1.0),
            ("tau", "sat_tau", 1.0, "joint torque (N m)", ("j1", "j2", "j3"),
             (-lim_a.torque_max, lim_a.torque_max), 0.1))
    if not trs:
        for ax in axes.ravel():
            _no_data(ax, "no run")
    for col, (c, tr) in enumerate(trs):
        t = np.asarray(tr["t"], dtype=float)
        for row, (key, sat, scale, ylabel, comps, (lo, hi), floor) in enumerate(rows):
            ax = axes[row, col]
            ax.grid(alpha=0.3)
            if key not in tr:
                _no_data(ax, f"no {key} record")
                continue
            v = np.asarray(tr[key], dtype=float) * scale
            lim = _set_ylim(ax, [[lo, hi]], [v], floor=floor, trusted=[_trusted(tr, v)])
            for j in range(v.shape[1]):
                name = comps[j] if j < len(comps) else str(j)
                ax.plot(t, _clip(v[:, j], lim), lw=0.9, label=name)
            for b in (lo, hi):
                ax.axhline(b, color="k", ls=":", lw=1.0)
            if sat in tr:
                hit = np.any(np.asarray(tr[sat]) > 0, axis=-1)
                if hit.any():
                    ax.fill_between(t, 0, 1, where=hit, step="mid", color="tab:orange",
                                    alpha=0.2, lw=0, transform=ax.get_xaxis_transform(),
                                    label=f"clipped ({100 * hit.mean():.1f} % of samples)")
            _mark_divergence(ax, c, tr)
            if col == 0:
                ax.set_ylabel(ylabel)
            if row == 0:
                ax.set_title(_label(c, tr), fontsize=10)
            _legend(ax)
        axes[-1, col].set_xlabel("t (s)")
    fig.suptitle(_title(result, f"actuator usage, run '{label}' (limits dotted)"))
    fixed_margins(fig)
    return save_figure(fig, path, dpi)


# --------------------------------------------------------------------------- all of them


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", s).strip("-") or "run"


def _plan(results: Mapping[str, Any]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(scenario name, file name, figure kind, options) of every figure."""
    plan = []
    for name, res in results.items():
        if name == "1":
            plan.append((name, "fig16_scenario_1_steps.png", "steps", {}))
        elif name == "2":
            plan.append((name, "fig17_scenario_2_tracking.png", "tracking", {}))
            plan.append((name, "fig18_scenario_2_joints.png", "joints", {}))
            if "ac" in res.controllers:
                plan.append((name, "fig19_scenario_2_disturbance.png", "disturbance", {}))
        elif name in _PAPER_FIG:
            plan.append((name, f"fig{_PAPER_FIG[name]}_scenario_{name}_end_effector.png",
                         "end_effector", {}))
        elif any(r.ee_ref is not None for r in res.scenario.runs):  # ours (scenario 4)
            for r in res.scenario.runs:
                plan.append((name, f"scenario_{_slug(name)}_{_slug(r.label)}_end_effector.png",
                             "end_effector", {"run": r.label}))
        runs = [r.label for r in res.scenario.runs]
        for lb in runs:
            suffix = f"_{_slug(lb)}" if len(runs) > 1 else ""
            plan.append((name, f"actuators_scenario_{_slug(name)}{suffix}.png", "actuators",
                         {"run": lb}))
    return plan


def figure_names(results: Mapping[str, Any]) -> list[str]:
    """File names :func:`write_figures` writes for ``results``, in order (nothing drawn).

    Parameters
    ----------
    results : mapping name → ScenarioResult

    Returns
    -------
    list of str
    """
    return [f for _, f, _, _ in _plan(results)]


def write_figures(results: Mapping[str, Any], out_dir: str | os.PathLike[str], *,
                  params=None, limits: ActuatorLimits | None = None,
                  dpi: int = _DPI) -> list[Path]:
    """Write every figure of the scenarios present (PNG).

    Scenario 1 → Fig. 16; 2 → Figs 17, 18 and (with AC) 19; 3.1–3.3 → Figs 20–22; each
    scenario's runs → actuator usage (:func:`figure_names`).

    Parameters
    ----------
    results : mapping name → ScenarioResult
        As returned by :func:`tandemarm.sim.scenarios.run_scenarios`.
    out_dir : path
        Folder for the PNG files (created if needed).
    params : Params, optional
        For the actuator limits (default parameters if neither this nor ``limits``).
    limits : ActuatorLimits, optional
        Actuator limits to draw; overrides ``params``.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    plan = _plan(results)
    if limits is None and any(kind == "actuators" for _, _, kind, _ in plan):
        limits = actuator_limits(params)
    draw = {"steps": plot_steps, "tracking": plot_tracking, "joints": plot_joints,
            "disturbance": plot_disturbance, "end_effector": plot_end_effector}
    written = []
    for name, fname, kind, opts in plan:
        res = results[name]
        if kind == "actuators":
            written.append(plot_actuators(res, out / fname, limits=limits, dpi=dpi, **opts))
        else:
            written.append(draw[kind](res, out / fname, dpi=dpi, **opts))
    return written
