"""Figures of the identification (matplotlib, Agg backend: files only, no display).

Like the paper's Figures 8–10:

* `plot_frequency_responses`: magnitude (dB), phase (deg) and coherence of the main
  input/output pairs: the composite frequency response from the flight data, the identified
  model, the exact hover Jacobian (automatic differentiation) and its central-difference
  (secant) version; the fit range of each pair shaded. The models carry the ``T_s/2`` delay of
  the zero-order hold, as the fit does (`tandemarm.ident.pipeline`), so they compare with the
  data like for like.
* `plot_time_validation`: the validation flight (filtered 3-2-1-1 square waves, one channel
  after the other): the measured outputs of the nonlinear simulation against the identified
  model flown in the same PID loop, per output with its Theil inequality coefficient (eq. 20).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tandemarm.files import new_figure, save_figure
from tandemarm.ident.flight import OUTPUT_NAMES
from tandemarm.ident.frf import model_frf

__all__ = ["MAIN_PAIRS", "plot_frequency_responses", "plot_time_validation"]

#: The on-axis pairs of Figures 8 (velocities) and 9 (rates): (output, input).
MAIN_PAIRS: tuple[tuple[str, str], ...] = (
    ("u", "u_pit"), ("v", "u_rol"), ("w", "u_alt"),
    ("p", "u_rol"), ("q", "u_pit"), ("r", "u_yaw"),
)
_UNITS = {"u": "m/s", "v": "m/s", "w": "m/s", "p": "rad/s", "q": "rad/s", "r": "rad/s"}
_STYLE = {  # reference name -> (label, line style, colour)
    "identified": ("identified", "-", "tab:red"),
    "jacobian": ("hover Jacobian (AD)", "--", "tab:blue"),
    "secant": ("secant Jacobian", ":", "tab:green"),
    "truth": ("truth", "--", "tab:purple"),
    "eq19": ("eq. (19)", "-.", "0.5"),
}


def plot_frequency_responses(result, path: str | Path, pairs=MAIN_PAIRS,
                             references=("jacobian", "secant"), title: str = "") -> Path:
    """Bode magnitude, phase and coherence of ``pairs`` (cf. the paper's Figs. 8 and 9).

    Parameters
    ----------
    result : IdentificationResult
        Output of `tandemarm.ident.pipeline.identify`.
    path : str or Path
        PNG file to write (parents created).
    pairs : sequence of (output, input)
        Pairs to draw, one column each.
    references : sequence of str
        Reference models of ``result.references`` to overlay.
    title : str
        Figure title.

    Returns
    -------
    Path
        The file written.
    """
    frf = result.frf
    om = frf.omega
    Ts = result.sample_time
    delays = np.full(4, 0.5 * Ts)
    C = np.eye(9)[:6]
    models = {"identified": model_frf(result.fit.A, result.fit.B, C, None, om, delays=delays)}
    for name in references:
        if name in result.references:
            A, B = result.references[name]
            models[name] = model_frf(A, B, C, None, om, delays=delays)
    n = len(pairs)
    fig = new_figure(3.1 * n, 7.6)
    axes = fig.subplots(3, n, sharex=True, squeeze=False)
    for col, (o, i) in enumerate(pairs):
        io, ii = frf.index(o, i)
        H = frf.H[io, ii]
        ok = np.isfinite(H)
        ax_m, ax_p, ax_c = axes[:, col]
        rng = result.fit_ranges.get((o, i), (0.0, 0.0))
        for ax in (ax_m, ax_p, ax_c):
            if rng[1] > rng[0]:
                ax.axvspan(rng[0], rng[1], color="0.92", zorder=0)
            ax.grid(True, which="both", lw=0.3)
        ph_data = np.full(om.size, np.nan)
        ph_data[ok] = np.degrees(np.unwrap(np.angle(H[ok])))
        # models drawn on the data's 360° branch, matched inside the fit range (or at the
        # best-coherence point): outside it the data phase wanders with the noise
        g2 = np.nan_to_num(frf.coherence[io, ii], nan=-1.0)
        fit_idx = np.flatnonzero(ok & (om >= rng[0]) & (om <= rng[1]))
        k0 = int(fit_idx[fit_idx.size // 2]) if fit_idx.size else int(np.argmax(
            np.where(ok, g2, -1.0)))
        ax_m.semilogx(om[ok], 20 * np.log10(np.abs(H[ok])), ".", ms=3, color="k",
                      label="flight data")
        ax_p.semilogx(om, ph_data, ".", ms=3, color="k")
        for name, Hm in models.items():
            label, ls, colour = _STYLE.get(name, (name, "-", None))
            h = Hm[io, ii]
            ph = np.degrees(np.unwrap(np.angle(h)))
            if np.any(ok):
                ph -= 360.0 * np.round((ph[k0] - ph_data[k0]) / 360.0)
            ax_m.semilogx(om, 20 * np.log10(np.abs(h)), ls, color=colour, lw=1.2, label=label)
            ax_p.semilogx(om, ph, ls, color=colour, lw=1.2)
        ax_c.semilogx(om, frf.coherence[io, ii], "-", color="k", lw=1.0)
        ax_c.axhline(result.config.min_coherence, color="tab:orange", lw=0.8, ls="--")
        ax_c.set_ylim(0, 1.05)
        J = result.fit.J_pairs.get((o, i))
        ax_m.set_title(f"{o} / {i}" + (f"\nJ = {J:.1f}" if J is not None else "\n(not fitted)"),
                       fontsize=9)
        ax_m.set_ylabel(f"|{o}/{i}| [dB re 1 {_UNITS[o]}]", fontsize=8)
        ax_p.set_ylabel("phase [deg]", fontsize=8)
        ax_c.set_ylabel("coherence γ² [-]", fontsize=8)
        ax_c.set_xlabel("frequency [rad/s]", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title or f"frequency responses, {result.plant_kind} plant (shaded: fit range; "
                 f"models with the T_s/2 hold delay)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_time_validation(result, path: str | Path, models=("identified", "jacobian"),
                         title: str = "") -> Path:
    """Validation flight: measured outputs vs the models in the PID loop (cf. Fig. 10).

    Parameters
    ----------
    result : IdentificationResult
        Output of `tandemarm.ident.pipeline.identify`.
    path : str or Path
        PNG file to write (parents created).
    models : sequence of str
        Models of ``result.validation["y_sim"]`` to draw (unstable ones are skipped).
    title : str
        Figure title.

    Returns
    -------
    Path
        The file written.
    """
    val = result.validation
    t, y = val["t"], val["y_test"]
    fig = new_figure(9.0, 13.0)
    axes = fig.subplots(9, 1, sharex=True)
    scale = np.array([1.0] * 3 + [np.degrees(1.0)] * 6)
    units = ["m/s"] * 3 + ["deg/s"] * 3 + ["deg"] * 3
    drawn = [m for m in models if m in val["y_sim"]]
    for k, ax in enumerate(axes):
        name = OUTPUT_NAMES[k]
        ax.plot(t, scale[k] * y[:, k], color="0.35", lw=0.8,
                label=f"{result.plant_kind} flight (measured)")
        tics = []
        for m in drawn:
            label, ls, colour = _STYLE.get(m, (m, "-", None))
            tics.append(f"{label} {val['tic'][m]['per_output'][name]:.3f}")
            ax.plot(t, scale[k] * val["y_sim"][m][:, k], ls, color=colour, lw=1.0, label=label)
        ax.set_ylabel(f"{name} [{units[k]}]", fontsize=8)
        ax.grid(True, lw=0.3)
        ax.text(1.005, 0.5, "TIC\n" + "\n".join(tics), transform=ax.transAxes, fontsize=6,
                va="center", ha="left")
    axes[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=3)
    axes[-1].set_xlabel("time [s]")
    tic = val["tic"].get("identified", {})
    head = (f"TIC (eq. 20) all outputs: {tic.get('standard', float('nan')):.4f} standard, "
            f"{tic.get('printed_eq20', float('nan')):.4f} as printed" if tic else
            "identified model unstable in the loop")
    fig.suptitle(title or f"time-domain verification, filtered 3-2-1-1 square waves in u_alt, "
                 f"u_rol, u_pit, u_yaw in turn\n{head}", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 0.93, 0.97))
    return save_figure(fig, path, dpi=110)
