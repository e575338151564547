"""The flight envelope: the one definition of a run that diverged, lost control or departed.

A run leaves an :class:`Envelope` at the first sample ``k`` where

* its state is not finite: the loop flagged the step out of sample ``k`` non-finite
  (``ok[k]`` False; the loops then freeze the state at the last finite one) or ``x[k]``
  itself holds a NaN or inf;
* it is rolled or pitched beyond ``tilt_deg``: ``max(|φ_k|, |θ_k|) > tilt_deg``;
* it is farther than ``distance_m`` from ``origin``: ``‖p_k − origin‖₂ > distance_m``
  (Euclidean norm of the earth-frame position, NED).

``x[k]`` is the plant state *at* sample ``k`` (the state the controllers measured then), so
a trajectory of ``n`` samples is judged on ``x[:n]`` and ``ok[:n]``; when several tests fail
at the same sample, the reason names the first of: non-finite, tilt, distance.

Two envelopes are used:

* :data:`LOST_CONTROL`: the flown scenarios (section 4) — "lost control"
  (:func:`tandemarm.sim.metrics.lost_control`, the figures' and report's "diverged");
* :data:`HOVER_DEPARTURE`: the identification flight tests
  (:func:`tandemarm.ident.flight.fly`) — "departed from hover", measured from the hover trim
  point.

Only numpy is imported: every layer (the integrator, the loops, metrics, figures, report,
identification) can use this module.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "HOVER_DEPARTURE",
    "LOST_CONTROL",
    "Envelope",
    "Exit",
    "first_nonfinite",
    "nonfinite",
    "trajectory_exit",
]

#: Columns of the plant state (``tandemarm.model.plant.STATE_NAMES``) the envelope reads:
#: earth-frame position x, y, z [m] and roll φ, pitch θ [rad].
POSITION = slice(0, 3)
TILT = slice(3, 5)


class Exit(NamedTuple):
    """Where and why a run left an :class:`Envelope`."""

    index: int  # first sample outside the envelope
    quantity: str  # "non-finite", "tilt" or "distance"
    value: float  # the quantity at that sample: deg (tilt), m (distance), nan (non-finite)
    bound: float  # the envelope's bound on it: deg, m (nan for non-finite)
    reason: str  # e.g. "tilt 93.2 deg > 90 deg"


def nonfinite(x: Any = None, ok: Any = None) -> np.ndarray:
    """Per-sample non-finite flags (..., n) of a run or batch.

    Parameters
    ----------
    x : array_like, (..., n, n_x), optional
        State at each sample; a sample with any NaN or inf component is flagged.
    ok : array_like, (..., n), optional
        The loop's flags (True: the step out of the sample stayed finite); False is flagged.

    Returns
    -------
    numpy.ndarray of bool, (..., n)
    """
    if x is None and ok is None:
        raise ValueError("nonfinite needs the states x, the loop's flags ok, or both")
    bad = None
    if ok is not None:
        bad = ~np.asarray(ok).astype(bool)
    if x is not None:
        xb = ~np.all(np.isfinite(np.asarray(x, dtype=float)), axis=-1)
        if bad is not None and bad.shape != xb.shape:
            raise ValueError(f"ok has shape {bad.shape}; the states x have {xb.shape} samples")
        bad = xb if bad is None else bad | xb
    return bad


def first_nonfinite(ok: Any = None, x: Any = None) -> int | None:
    """Index of the first non-finite sample of one run (:func:`nonfinite`), or None."""
    bad = nonfinite(x, ok).reshape(-1)
    return int(np.argmax(bad)) if bad.any() else None


@dataclass(frozen=True)
class Envelope:
    """Bounds on roll/pitch and on the distance from an origin.

    Parameters
    ----------
    tilt_deg : float
        Bound on |φ| and on |θ| [deg], in (0, 180].
    distance_m : float
        Bound on the Euclidean distance from the origin [m], > 0.
    """

    tilt_deg: float
    distance_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tilt_deg) and 0.0 < self.tilt_deg <= 180.0):
            raise ValueError(f"tilt_deg = {self.tilt_deg!r}: must be in (0, 180] deg")
        if not (math.isfinite(self.distance_m) and self.distance_m > 0.0):
            raise ValueError(f"distance_m = {self.distance_m!r}: must be a finite distance "
                             "> 0 m")

    @property
    def tilt_rad(self) -> float:
        """The tilt bound [rad]."""
        return math.radians(self.tilt_deg)

    def _quantities(self, x: Any, origin: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x as float array, tilt [deg] (..., n), distance [m] (..., n))."""
        x = np.asarray(x, dtype=float)
        if x.ndim < 2 or x.shape[-1] < 5:
            raise ValueError(f"x has shape {x.shape}: expected (..., n samples, n_x ≥ 5) "
                             "with x y z [m] and φ θ [rad] first")
        o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float)
        if o.shape[-1:] != (3,):
            raise ValueError(f"origin has shape {o.shape}: expected (3,) or (..., 3) [m]")
        with np.errstate(invalid="ignore", over="ignore"):
            tilt = np.degrees(np.abs(x[..., TILT]).max(axis=-1))
            dist = np.linalg.norm(x[..., POSITION] - o[..., None, :], axis=-1)
        return x, tilt, dist

    def outside(self, x: Any, ok: Any = None, origin: Any = None) -> np.ndarray:
        """Per-sample flags (..., n): the run is outside the envelope at the sample.

        Parameters
        ----------
        x : array_like, (..., n, n_x)
            Plant state at each sample (x y z [m] and φ θ [rad] in columns 0–4).
        ok : array_like, (..., n), optional
            The loop's finite flags (False: the step out of the sample turned non-finite).
        origin : array_like, (3,) or (..., 3), optional
            Point [m] the distance is measured from (default the earth origin).

        Returns
        -------
        numpy.ndarray of bool, (..., n)
        """
        x, tilt, dist = self._quantities(x, origin)
        with np.errstate(invalid="ignore"):
            return nonfinite(x, ok) | (tilt > self.tilt_deg) | (dist > self.distance_m)

    def first_exit(self, x: Any, ok: Any = None, origin: Any = None) -> Exit | None:
        """The first sample at which one run leaves the envelope, and why; None if never.

        Parameters as :meth:`outside`, with ``x`` of shape (n, n_x) (one run).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 2:
            raise ValueError(f"x has shape {x.shape}: first_exit takes one run (n, n_x); "
                             "use first_exits for a batch")
        return self.first_exits(x[None], None if ok is None else np.asarray(ok)[None],
                                None if origin is None else np.asarray(origin, float)[None]
                                )[0]

    def first_exits(self, x: Any, ok: Any = None, origin: Any = None) -> list[Exit | None]:
        """:meth:`first_exit` of every run of a batch, in C order of the leading axes.

        Parameters as :meth:`outside`, with ``x`` of shape (..., n, n_x).
        """
        x, tilt, dist = self._quantities(x, origin)
        bad_nf = nonfinite(x, ok)
        with np.errstate(invalid="ignore"):
            bad_tilt = tilt > self.tilt_deg
            bad_dist = dist > self.distance_m
        n = x.shape[-2]
        shape = np.broadcast_shapes(bad_nf.shape, bad_dist.shape)
        cols = (np.broadcast_to(a, shape).reshape(-1, n)
                for a in (bad_nf, bad_tilt, bad_dist, tilt, dist))
        out: list[Exit | None] = []
        for nf, bt, bd, tl, ds in zip(*cols, strict=True):
            bad = nf | bt | bd
            if not bad.any():
                out.append(None)
                continue
            k = int(np.argmax(bad))
            if nf[k]:
                out.append(Exit(k, "non-finite", math.nan, math.nan, "state non-finite"))
            elif bt[k]:
                out.append(Exit(k, "tilt", float(tl[k]), self.tilt_deg,
                                f"tilt {tl[k]:.1f} deg > {self.tilt_deg:g} deg"))
            else:
                out.append(Exit(k, "distance", float(ds[k]), self.distance_m,
                                f"distance {ds[k]:.1f} m > {self.distance_m:g} m"))
        return out


#: The flown scenarios' envelope: beyond it a run has lost control (metrics
#: ``lost_control``, the figures' and the report's "diverged"). 90°: with |φ| or |θ| past 90°
#: the ducts' thrust (along −z_b) has no upward component (cos φ cos θ ≤ 0), so the vehicle
#: cannot hold its altitude, let alone recover, and θ = ±90° is the singularity of the ZYX
#: Euler angles the controllers act on. 100 m from the earth origin (where every scenario
#: starts, at the hover trim): the references stay within a few metres of it (scenario 1
#: steps by 1 m, the arm moves the gripper by decimetres), so a vehicle 100 m away has
#: certainly lost its reference.
LOST_CONTROL = Envelope(tilt_deg=90.0, distance_m=100.0)

#: The identification flight tests' envelope, measured from the hover trim point: beyond it a
#: flight has departed from hover (:class:`tandemarm.ident.flight.FlightDeparted`). The
#: flights identify the hover linearization (eqs. 16–17) and are sized to stay within about
#: 5° of roll/pitch and 0.5 m/s (docs/identification.md, "Excitation"). 45° is nine times
#: that tilt, where the small-angle model is plainly wrong (sin 45° = 0.71 against 0.79 rad,
#: the thrust's vertical part down to cos 45° = 0.71), so the record says nothing about
#: hover. 20 m is a choice, not a physical limit: far beyond what a flight whose PID holds
#: the position (with integral action) drifts, and near enough to stop a runaway flight
#: (a climbing throttle, a wrong-sign loop) long before its state overflows.
HOVER_DEPARTURE = Envelope(tilt_deg=45.0, distance_m=20.0)


def trajectory_exit(tr: Mapping[str, Any], envelope: Envelope = LOST_CONTROL,
                    origin: Any = None) -> Exit | None:
    """:meth:`Envelope.first_exit` of one closed-loop trajectory dict, or None.

    ``tr`` holds ``t`` (n,) [s], ``x`` (n + 1 or n, n_x) and ``ok`` (n,) as the scenarios
    return them (:func:`tandemarm.sim.scenarios.run_scenarios`); the run is judged on the
    state at each of its ``n`` samples, ``x[:n]``. A missing ``ok`` counts as all finite, a
    shorter one as finite beyond its end; without ``x`` (or with fewer than 5 state
    columns) only the non-finite test applies.

    Raises
    ------
    ValueError
        If ``x`` has fewer than ``n`` rows.
    """
    n = int(np.shape(tr.get("t", np.zeros(0)))[0])
    if n == 0:
        return None
    ok = np.ones(n, dtype=bool)
    if tr.get("ok") is not None:
        o = np.asarray(tr["ok"]).reshape(-1)[:n].astype(bool)
        ok[:o.shape[0]] = o
    x = np.zeros((n, 0)) if tr.get("x") is None else np.asarray(tr["x"], dtype=float)[:n]
    if x.ndim != 2 or x.shape[0] != n:
        raise ValueError(f"x has shape {np.shape(tr['x'])}: expected (n or n + 1, n_x) for "
                         f"n = {n} samples")
    if x.shape[1] < 5:  # no position or attitude to judge
        k = first_nonfinite(ok, x)
        return None if k is None else Exit(k, "non-finite", math.nan, math.nan,
                                           "state non-finite")
    return envelope.first_exit(x, ok, origin)
