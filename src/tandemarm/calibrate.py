"""Our hover Jacobian against the published one (eq. 19), and a grey-box calibration.

:func:`compare_with_published` puts the Jacobian of the nonlinear model next to eq. (19),
entry by entry. :func:`calibrate` fits the physical parameters the paper leaves open so that
the model's hover Jacobian matches the dominant entries of eq. (19), by bounded nonlinear
least squares on relative residuals (each evaluation re-trims and re-linearises the
nonlinear model, so the fit stays physical: every fitted model hovers).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from tandemarm import published
from tandemarm.linearize import INPUT_NAMES, STATE_NAMES, linearize_hover
from tandemarm.params import Params

__all__ = [
    "DEFAULT_FIT",
    "DEFAULT_TARGETS",
    "CalibrationResult",
    "calibrate",
    "compare_with_published",
]

# (name, matrix, row, column): the entries of eq. (19) the fit matches. The physically
# meaningful hover derivatives (damping, static stability, control power); the printed
# cross-couplings that a symmetric vehicle cannot produce are left out (paper-audit M-items).
DEFAULT_TARGETS: tuple[tuple[str, str, int, int], ...] = (
    ("X_u", "A", 0, 0), ("Y_v", "A", 1, 1), ("Z_w", "A", 2, 2), ("L_v", "A", 3, 1),
    ("M_u", "A", 4, 0), ("M_q", "A", 4, 4), ("Z_alt", "B", 2, 0), ("L_rol", "B", 3, 1),
    ("M_pit", "B", 4, 2), ("N_yaw", "B", 5, 3),
)

# (dotted parameter, lower bound, upper bound): what the paper does not give, within the
# plausible ranges of shared/notes/literature.md (duct factors) or of the geometry.
DEFAULT_FIT: tuple[tuple[str, float, float], ...] = (
    ("duct.k_t", 0.2, 0.9),
    ("duct.k_duct", 0.3, 1.0),
    ("duct.k_ram", 0.05, 1.0),
    ("duct.z_lip", -0.2, 0.0),
    ("vane.z", 0.05, 0.3),
    ("mixer.omega_alt", 200.0, 1000.0),
    ("mixer.omega_pit", 5.0, 200.0),
    ("mixer.omega_yaw", 5.0, 500.0),
    ("mixer.delta_rol", np.radians(2.0), np.radians(40.0)),
)


def compare_with_published(params: Params, q: np.ndarray | None = None,
                           payload: float = 0.0) -> dict:
    """Our A, B at hover next to eq. (19): both matrices, differences and eigenvalues."""
    m = linearize_hover(params, q, payload)
    return {
        "states": STATE_NAMES, "inputs": INPUT_NAMES,
        "A_model": m.A, "B_model": m.B, "A_paper": published.A, "B_paper": published.B,
        "eig_model": m.eigenvalues, "eig_paper": np.linalg.eigvals(published.A),
    }


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate`."""

    names: tuple[str, ...]
    initial: np.ndarray
    fitted: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray]
    targets: tuple[str, ...]
    paper: np.ndarray  # eq. (19) values of the targets
    model_initial: np.ndarray
    model_fitted: np.ndarray
    cost_initial: float  # ½ Σ relative residual²
    cost_fitted: float
    params: Params
    evaluations: int
    seconds: float
    at_bound: tuple[str, ...] = field(default_factory=tuple)


def _get(params: Params, dotted: str) -> float:
    group, name = dotted.split(".")
    return float(getattr(getattr(params, group), name))


def _set(params: Params, names: Sequence[str], values: np.ndarray) -> Params:
    over = {}
    for n, v in zip(names, values, strict=True):
        key = n
        if n in ("mixer.delta_rol",):  # radians field: give it under its degree name
            key, v = n + "_deg", np.degrees(v)
        over[key] = float(v)
    return params.replace(**over)


def _entries(model, targets) -> np.ndarray:
    return np.array([(model.A if mat == "A" else model.B)[i, j] for _, mat, i, j in targets])


def calibrate(params: Params, *, fit: Sequence[tuple[str, float, float]] = DEFAULT_FIT,
              targets: Sequence[tuple[str, str, int, int]] = DEFAULT_TARGETS,
              max_evaluations: int = 400, progress=None) -> CalibrationResult:
    """Fit the open parameters so that the hover Jacobian matches eq. (19)'s ``targets``.

    Residuals are relative, (ours − paper)/|paper|, so that large control derivatives and
    small damping terms count alike. ``progress`` (optional) is called with
    (evaluation, cost) after each model evaluation.
    """
    t0 = time.perf_counter()
    names = tuple(n for n, _, _ in fit)
    lo = np.array([b for _, b, _ in fit])
    hi = np.array([b for _, _, b in fit])
    x0 = np.clip(np.array([_get(params, n) for n in names]), lo, hi)
    paper = np.array([(published.A if mat == "A" else published.B)[i, j]
                      for _, mat, i, j in targets])
    scale = np.abs(paper)
    count = [0]

    def model_entries(x: np.ndarray) -> np.ndarray:
        return _entries(linearize_hover(_set(params, names, x)), targets)

    def residual(x: np.ndarray) -> np.ndarray:
        count[0] += 1
        r = (model_entries(x) - paper) / scale
        if progress is not None:
            progress(count[0], 0.5 * float(r @ r))
        return r

    # scale the unknowns to their ranges so that one finite-difference step fits all
    span = hi - lo
    sol = least_squares(lambda z: residual(lo + span * z), (x0 - lo) / span, bounds=(0.0, 1.0),
                        x_scale=1.0, diff_step=1e-4, max_nfev=max_evaluations)
    xf = lo + span * sol.x
    m0, mf = model_entries(x0), model_entries(xf)
    r0 = (m0 - paper) / scale
    rf = (mf - paper) / scale
    at_bound = tuple(n for n, z in zip(names, sol.x, strict=True) if z < 1e-6 or z > 1 - 1e-6)
    return CalibrationResult(
        names=names, initial=x0, fitted=xf, bounds=(lo, hi),
        targets=tuple(t[0] for t in targets), paper=paper, model_initial=m0,
        model_fitted=mf, cost_initial=0.5 * float(r0 @ r0), cost_fitted=0.5 * float(rf @ rf),
        params=_set(params, names, xf), evaluations=count[0],
        seconds=time.perf_counter() - t0, at_bound=at_bound)
