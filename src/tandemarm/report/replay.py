"""The 3-D replay's data: the vehicle's pose and the arm's link frames along each run.

For every trajectory the page can replay, :func:`replay_runs` samples the simulated state at
about :data:`REPLAY_HZ` and computes, with the model's own functions
(:func:`tandemarm.model.rotations.euler_to_rotation` for the body attitude, eq. 1, and
:func:`tandemarm.model.multibody.arm_kinematics` for the D-H arm, Table 2), the body's
position and attitude quaternion and the origins of the arm frames Σ0 … Σ3 (the base, the
two elbows and the gripper) in the earth frame (NED, m). The page only places shapes at
those points; it does no kinematics of its own. :func:`geometry` gives the sizes of the
shapes from the parameter set.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tandemarm.report.plots import ArrayStore

__all__ = ["REPLAY_HZ", "geometry", "replay_runs"]

#: Frames per simulated second of the replay (at most; a run sampled slower keeps its rate).
REPLAY_HZ = 20.0


def geometry(params: Any) -> dict[str, Any]:
    """Shapes of the replayed vehicle (m, body frame Σb, NED: x forward, z down).

    The ducts (centres ``duct.x``, height ``duct.z``, diameter ``duct.diameter``) are from
    the parameter set; their length is twice the inlet lip's height above the centre
    (``duct.z_lip``), as the model places the lip. The fuselage box is a drawing choice (the
    paper gives no dimensions): it spans the gap between the ducts, a quarter of a duct
    diameter wide and high.
    """
    d = params.duct
    xs = [float(v) for v in np.asarray(d.x)]
    diameter = float(d.diameter)
    length = 2.0 * abs(float(d.z_lip)) or 0.5 * diameter
    gap = max(abs(xs[0] - xs[-1]) - diameter, 0.25 * diameter) if len(xs) > 1 else diameter
    return {"ducts": [{"x": x, "z": float(d.z)} for x in xs], "duct_diameter": diameter,
            "duct_length": length, "rotor_radius": float(d.radius),
            "body": [gap + 0.1 * diameter, 0.25 * diameter, 0.25 * diameter],
            "link_radius": 0.012, "gripper_size": 0.03}


def _quaternions(R: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of rotation matrices (n, 3, 3)."""
    from scipy.spatial.transform import Rotation  # lazy: SciPy

    return Rotation.from_matrix(R).as_quat()


def _sample(tr: Mapping[str, Any], hz: float) -> tuple[np.ndarray, np.ndarray, int | None] | None:
    """Indices of the replayed samples, the states there, the divergence index."""
    from tandemarm.sim.figures import divergence_index

    if "x" not in tr or "t" not in tr:
        return None
    t = np.asarray(tr["t"], dtype=float)
    n = t.shape[0]
    if n < 2:
        return None
    x = np.asarray(tr["x"], dtype=float)[:n]
    dt = float(np.median(np.diff(t)))
    k = max(1, round(1.0 / (hz * dt))) if dt > 0 else 1
    div = divergence_index(tr)
    last = n - 1 if div is None else max(0, div - 1)  # the last sample still in control
    idx = np.arange(0, last + 1, k)
    if idx[-1] != last:
        idx = np.append(idx, last)
    ok = np.all(np.isfinite(x[idx]), axis=1)
    idx = idx[ok]
    return (idx, x[idx], div) if idx.size else None


def _frames(params: Any, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body → earth rotations (n, 3, 3) and arm frame origins in Σb (n, 4, 3) of states
    (n, 18), in one compiled call (padded to a multiple of 4096 rows: one compilation
    serves most pages)."""
    import jax
    import jax.numpy as jnp

    from tandemarm.model.multibody import arm_kinematics
    from tandemarm.model.rotations import euler_to_rotation

    n = xs.shape[0]
    size = max(4096, -(-n // 4096) * 4096)
    pad = np.zeros((size, 18))
    pad[:n] = xs

    @jax.jit
    def f(arm, x):
        R = jax.vmap(euler_to_rotation)(x[:, 3], x[:, 4], x[:, 5])
        o = jax.vmap(lambda q: arm_kinematics(arm, q).o)(x[:, 12:15])
        return R, o

    with jax.default_device(jax.devices("cpu")[0]):
        R, o = f(params.arm, jnp.asarray(pad))
    return np.asarray(R)[:n], np.asarray(o)[:n]


def replay_runs(params: Any, runs: Sequence[tuple[tuple[str, ...], Mapping[str, Any]]],
                store: ArrayStore, *, hz: float = REPLAY_HZ) -> dict[tuple[str, ...], Any]:
    """The replay frames of trajectories (module docstring).

    Parameters
    ----------
    params : Params
        For the arm's D-H parameters.
    runs : sequence of (key, trajectory)
        Each trajectory: ``t`` (N,) [s], ``x`` (N + 1, 18) (:data:`tandemarm.model.plant.
        STATE_NAMES`), optionally ``ee_ref`` (N, 3) [m, earth frame] and ``wind`` (N, 3)
        [m/s, earth frame]; the key names it in the store and in the result.
    store : ArrayStore
        Where the frames' arrays go.
    hz : float
        Frames per simulated second (at most).

    Returns
    -------
    dict key → dict
        Per trajectory with a state: ``t`` [s], ``pos`` (n × 3, m), ``quat`` (n × 4, body
        → earth, x y z w), ``links`` (n × 12: Σ0 … Σ3 origins, m), ``ee_ref`` (n × 3, m)
        or None, ``wind`` (n × 3, m/s) or None, each flattened row by row; ``frames``;
        ``diverged_at`` [s] or None (the replay stops at the last sample in control);
        ``wind_max_m_s``.
    """
    sampled = [(key, tr, s) for key, tr in runs if (s := _sample(tr, hz)) is not None]
    if not sampled:
        return {}
    R_all, o_all = _frames(params, np.concatenate([s[1] for _, _, s in sampled]))
    out: dict[tuple[str, ...], Any] = {}
    off = 0
    for key, tr, (idx, xs, div) in sampled:
        m = idx.size
        R, o_b = R_all[off:off + m], o_all[off:off + m]
        off += m
        links = xs[:, None, 0:3] + np.einsum("nij,nkj->nki", R, o_b)
        t = np.asarray(tr["t"], dtype=float)
        rec: dict[str, Any] = {
            "t": store.add(t[idx]), "pos": store.add(xs[:, 0:3]),
            "quat": store.add(_quaternions(R)), "links": store.add(links.reshape(-1)),
            "ee_ref": None, "wind": None, "frames": int(m), "wind_max_m_s": 0.0,
            "diverged_at": None if div is None else float(t[div]),
        }
        if "ee_ref" in tr:
            rec["ee_ref"] = store.add(np.asarray(tr["ee_ref"], dtype=float)[idx])
        if "wind" in tr:
            w = np.asarray(tr["wind"], dtype=float)
            sp = np.linalg.norm(w[np.all(np.isfinite(w), axis=1)], axis=1)
            if sp.size and sp.max() > 0:
                rec["wind"] = store.add(w[idx])
                rec["wind_max_m_s"] = float(sp.max())
        out[key] = rec
    return out
