"""BFGS with a weak-Wolfe line search for nonsmooth objectives (Lewis & Overton 2013); it
knows nothing of H∞."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


# ----------------------------------------------------------------------------- optimizer
def _weak_wolfe(fg: Callable, x, f0, g0, d, c1=1e-4, c2=0.9, max_evals=40):
    """Weak-Wolfe bisection/expansion line search (Lewis & Overton 2013, sec. 4).

    Returns (t, x, f, g, ok). An infinite or NaN value counts as an Armijo failure.
    """
    gd = float(g0 @ d)
    lo, hi, t = 0.0, np.inf, 1.0
    best = (0.0, x, f0, g0)
    for _ in range(max_evals):
        xt = x + t * d
        ft, gt = fg(xt)
        if np.isfinite(ft) and ft < best[2]:
            best = (t, xt, ft, gt)
        if not np.isfinite(ft) or ft > f0 + c1 * t * gd:
            hi = t
        elif float(gt @ d) < c2 * gd:
            lo = t
        else:
            return t, xt, ft, gt, True
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
    return (*best, False)


def bfgs(fg: Callable, x0, *, max_iter=300, ftol=1e-7, patience=20):
    """BFGS (inverse-Hessian form) with the weak-Wolfe search, for nonsmooth objectives."""
    x = np.array(x0, dtype=float)
    f, g = fg(x)
    if not np.isfinite(f):
        return x, f, 0
    nx = x.size
    gn = np.linalg.norm(g)
    H = np.eye(nx) * (0.1 * max(np.linalg.norm(x), 1.0) / max(gn, 1e-12))
    hist = [f]
    it = 0
    for it in range(1, max_iter + 1):
        d = -H @ g
        if not float(g @ d) < 0:
            H = np.eye(nx) * (0.1 * max(np.linalg.norm(x), 1.0) / max(np.linalg.norm(g), 1e-12))
            d = -H @ g
        t, x1, f1, g1, ok = _weak_wolfe(fg, x, f, g, d)
        if t == 0.0:
            break
        s, y = x1 - x, g1 - g
        sy = float(s @ y)
        if sy > 1e-16 * np.linalg.norm(s) * np.linalg.norm(y):
            if it == 1:
                H = np.eye(nx) * (sy / float(y @ y))
            rho = 1.0 / sy
            Hy = H @ y
            H = H - rho * (np.outer(s, Hy) + np.outer(Hy, s)) + (
                rho * rho * float(y @ Hy) + rho) * np.outer(s, s)
        x, f, g = x1, f1, g1
        hist.append(f)
        if len(hist) > patience and hist[-patience - 1] - f <= ftol * max(abs(f), 1e-12):
            break
        if np.linalg.norm(g) < 1e-10:
            break
        if not ok and len(hist) > 2 and hist[-2] - f <= ftol * max(abs(f), 1e-12):
            break
    return x, f, it
