"""The synthesis plant (eq. 21): its validation, the paper's disturbance matrix, the
removal of the states left to the outer loop and the stabilizability test."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# ----------------------------------------------------------------------------- plant data
@dataclass(frozen=True)
class Plant:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Bf: np.ndarray


def as2d(M, name):
    try:
        M = np.asarray(M, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric matrix") from None
    if M.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} has non-finite entries")
    return M


def check_plant(A, B, C, Bf) -> Plant:
    A, B, C = as2d(A, "A"), as2d(B, "B"), as2d(C, "C")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got {A.shape}")
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows (A is {n}×{n}), got {B.shape}")
    if C.shape[1] != n:
        raise ValueError(f"C must have {n} columns (A is {n}×{n}), got {C.shape}")
    if Bf is None:
        Bf = np.eye(n)
    Bf = as2d(Bf, "Bf")
    if Bf.shape[0] != n:
        raise ValueError(f"Bf must have {n} rows, got {Bf.shape}")
    return Plant(A, B, C, Bf)


def paper_disturbance_matrix() -> np.ndarray:
    """``B_f`` for the 9-state model: ``f`` enters the six dynamic rows ``u̇ v̇ ẇ ṗ q̇ ṙ``.

    Returns
    -------
    numpy.ndarray
        9×6 selector.
    """
    return np.eye(9)[:, :6]


def reduce(plant: Plant, outer_states, state_names):
    """Remove states that influence nothing (zero column in A and C)."""
    n = plant.A.shape[0]
    idx = []
    for s in outer_states:
        if isinstance(s, str):
            if state_names is None or s not in state_names:
                raise ValueError(f"outer state {s!r} is not a state name "
                                 f"(names: {state_names})")
            idx.append(list(state_names).index(s))
        else:
            if not 0 <= int(s) < n:
                raise ValueError(f"outer state index {s} out of range 0..{n - 1}")
            idx.append(int(s))
    for j in idx:
        if np.any(plant.A[:, j] != 0) or np.any(plant.C[:, j] != 0):
            raise ValueError(
                f"state {j} cannot be left to the outer loop: its column in A or C is "
                "nonzero, so it affects the inner-loop dynamics")
    keep = [i for i in range(n) if i not in idx]
    red = Plant(plant.A[np.ix_(keep, keep)], plant.B[keep], plant.C[:, keep],
                 plant.Bf[keep])
    return red, keep


def check_stabilizable(plant: Plant, min_decay: float):
    A, B = plant.A, plant.B
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -min_decay:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= 1e-9 * max(s[0], 1.0):
                raise ValueError(
                    f"the plant mode at λ = {lam:.6g} is not stabilizable by u (PBH rank test "
                    f"on [A − λI, B]); no static gain can place it below Re = −{min_decay}")
