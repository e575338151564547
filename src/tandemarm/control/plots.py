"""Figures of the control design (matplotlib, Agg backend: files only, no display)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tandemarm.files import new_figure, save_figure

__all__ = ["plot_margins"]


def plot_margins(L, margins, path: str | Path, title: str = "") -> Path:
    """Loop-at-a-time Bode plots at the plant input with the margins marked (cf. Fig. 14).

    ``L`` is the loop broken at the plant input (``control.StateSpace``), ``margins`` the
    ``LoopMargins`` of ``tandemarm.control.analysis.loop_margins`` for it.
    """
    A, B, C = np.asarray(L.A), np.asarray(L.B), np.asarray(L.C)
    n = A.shape[0]
    w = np.logspace(-2, 2, 800)
    m = B.shape[1]
    fig = new_figure(3.2 * m, 5.2)
    axes = fig.subplots(2, m, sharex=True)
    for i, ch in enumerate(margins.channels):
        others = [k for k in range(m) if k != i]
        Ai = A - B[:, others] @ C[others, :]
        Li = np.array([complex(C[i] @ np.linalg.solve(1j * wk * np.eye(n) - Ai, B[:, i]))
                       for wk in w])
        mag = 20 * np.log10(np.abs(Li))
        ph = np.degrees(np.unwrap(np.angle(Li)))
        # shift the phase so that the −180° crossings sit at −180 (+ k 360)
        ph -= 360 * np.round((ph[len(ph) // 2] + 180) / 360)
        ax0, ax1 = axes[0, i], axes[1, i]
        ax0.semilogx(w, mag, lw=1.4)
        ax0.axhline(0, color="k", lw=0.6)
        ax1.semilogx(w, ph, lw=1.4)
        ax1.axhline(-180, color="k", lw=0.6)
        for wc in ch.gain_crossover_freqs:
            ax0.axvline(wc, color="tab:green", ls="--", lw=0.8)
            ax1.axvline(wc, color="tab:green", ls="--", lw=0.8)
        for wp in ch.phase_crossover_freqs:
            ax0.axvline(wp, color="tab:red", ls=":", lw=0.8)
        gm = min(abs(ch.gm_upper_db), abs(ch.gm_lower_db))
        ax0.set_title(f"{ch.name}\nPM {ch.pm_deg:.0f}°, GM {gm:.1f} dB\n"
                      f"disk ±{ch.disk_gm_db:.1f} dB / ±{ch.disk_pm_deg:.0f}°", fontsize=9)
        ax1.set_xlabel("frequency [rad/s]")
        if i == 0:
            ax0.set_ylabel("|L_i| [dB]")
            ax1.set_ylabel("∠L_i [deg]")
        ax0.grid(True, which="both", alpha=0.3)
        ax1.grid(True, which="both", alpha=0.3)
    fig.suptitle(title or "loop-at-a-time margins at the plant input (green: gain "
                 "crossovers, red: phase crossovers)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
