"""The inner closed loop (29) that the L1 loop sees: `InnerLoop`, `inner_loop`,
`paper_inner_loop` (package docstring: ψ and the slow mode)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tandemarm import published as pub

# ----------------------------------------------------------------------------------------
# inner closed loop, eq. (29)


@dataclass(frozen=True)
class InnerLoop:
    """The inner closed loop (29) ``ẋ = A x + B u_ad + f``, ``y = C x`` on the kept states.

    Attributes
    ----------
    A, B, C : numpy.ndarray
        ``A_ad`` (n×n), ``B_ad`` (n×m), ``C`` (p×n) restricted to the kept states.
    keep : tuple of int
        Indices of the kept states in the full state vector (the measurement of `step`).
    n_full : int
        Size of the full state vector.
    state_names : tuple of str
        Names of the kept states.
    dropped : tuple of str
        Names of the dropped states.
    dropped_gain : float
        Frobenius norm of the ``K_b`` columns set to zero by dropping (0 if none was nonzero).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    keep: tuple[int, ...]
    n_full: int
    state_names: tuple[str, ...]
    dropped: tuple[str, ...] = ()
    dropped_gain: float = 0.0


def inner_loop(A, B, C, Kb, Kf, *, drop_states: Sequence[str | int] = (),
               state_names: Sequence[str] | None = None) -> InnerLoop:
    """Close the basic controller ``u_b = K_f (r_b − C x) − K_b x`` (eq. 24) into eq. (29).

    ``A_ad = A − B (K_b + K_f C)``, ``B_ad = B K_f``, output ``C``.

    Parameters
    ----------
    A, B, C : array_like
        Plant (n×n, n×m, p×n), e.g. `tandemarm.published` ``A, B, C`` of eqs. (19), (21).
    Kb, Kf : array_like
        Static gains (m×n, m×p) of eq. (24), e.g. from
        ``tandemarm.control.composite.design_inner()``.
    drop_states : sequence of str or int
        States the inner loop leaves to the outer loop (e.g. ``("psi",)``). Their ``K_b``
        columns are set to zero and their rows and columns removed. Allowed only if no kept
        state depends on them (``A[keep, drop] = 0``) and ``C`` does not measure them, so
        that the reduction is exact. ``dropped_gain`` reports the gain removed.
    state_names : sequence of str, optional
        Names of the n states (default `tandemarm.published.STATE_NAMES` for n = 9, else
        ``x0, x1, …``), used to resolve names in ``drop_states``.

    Returns
    -------
    InnerLoop
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    Kb = np.array(Kb, dtype=float)
    Kf = np.asarray(Kf, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n:
        raise ValueError(f"inconsistent plant shapes A{A.shape} B{B.shape} C{C.shape}")
    m, p = B.shape[1], C.shape[0]
    if Kb.shape != (m, n) or Kf.shape != (m, p):
        raise ValueError(f"Kb must be {m}×{n} and Kf {m}×{p}, got {Kb.shape} and {Kf.shape}")
    if state_names is None:
        if n == 9:
            state_names = pub.STATE_NAMES
        else:
            state_names = tuple(f"x{i}" for i in range(n))
    names = tuple(str(s) for s in state_names)
    if len(names) != n:
        raise ValueError(f"state_names must have {n} entries, got {len(names)}")
    drop = []
    for d in drop_states:
        if isinstance(d, int | np.integer):
            if not 0 <= int(d) < n:
                raise ValueError(f"drop_states index {d} out of range 0..{n - 1}")
            drop.append(int(d))
        elif d in names:
            drop.append(names.index(d))
        else:
            raise ValueError(f"unknown state {d!r} in drop_states; states are {names}")
    drop = sorted(set(drop))
    keep = [i for i in range(n) if i not in drop]
    scale = max(1.0, float(np.abs(A).max()))
    if drop:
        if np.abs(A[np.ix_(keep, drop)]).max() > 1e-12 * scale:
            raise ValueError(
                f"cannot drop {[names[i] for i in drop]}: kept states depend on them "
                "(A[keep, drop] ≠ 0), the reduction would not be exact")
        if np.abs(C[:, drop]).max() > 0.0:
            raise ValueError(f"cannot drop {[names[i] for i in drop]}: C measures them")
    dropped_gain = float(np.linalg.norm(Kb[:, drop])) if drop else 0.0
    Kb[:, drop] = 0.0
    Acl = A - B @ (Kb + Kf @ C)
    Bcl = B @ Kf
    ix = np.ix_(keep, keep)
    return InnerLoop(A=Acl[ix].copy(), B=Bcl[keep].copy(), C=C[:, keep].copy(),
                     keep=tuple(keep), n_full=n, state_names=tuple(names[i] for i in keep),
                     dropped=tuple(names[i] for i in drop), dropped_gain=dropped_gain)


def paper_inner_loop(kf_variant: str = "swap_columns_13",
                     drop_states: Sequence[str] = ("psi",)) -> InnerLoop:
    """`inner_loop` with the printed plant (eq. 19) and gains (eq. 28).

    Parameters
    ----------
    kf_variant : str
        Reading of ``K_f`` (`tandemarm.published.kf_variant`); the default column swap is the
        one that stabilizes the printed loop (audit M2).
    drop_states : sequence of str
        Default ``("psi",)`` (package docstring).

    Returns
    -------
    InnerLoop
    """
    return inner_loop(pub.A, pub.B, pub.C, pub.KB, pub.kf_variant(kf_variant),
                      drop_states=drop_states, state_names=pub.STATE_NAMES)
