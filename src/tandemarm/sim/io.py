"""Scenario results on disk: one Parquet table and one JSON file of metrics per scenario.

:func:`save_results` writes, for each scenario ``name`` of a ``run_scenarios`` result,

``scenario_<name>.parquet``
    the trajectories in long format: one row per (run, controller, sample), with the columns
    ``run``, ``controller``, ``sample`` (0 … N), ``t`` [s] and one column per scalar
    component of every recorded signal, named ``<signal>_<component>_<unit>``: the plant
    state without prefix (``x_m``, ``psi_rad``, ``u_m_s``, ``q1dot_rad_s``), the measurement
    with ``meas_`` (``meas_x_m``), the state derivative with ``xdot_`` (``xdot_u_m_s2``), and
    the others with their signal name (``p_ref_psi_rad``, ``omega_fu_rad_s``,
    ``delta_front_rad``, ``tau_j2_N_m``, ``f_hat_u_m_s2``, ``sat_omega_fu``, ``ok``).
    Rotors: ``fu``, ``fl``, ``ru``, ``rl`` = front upper, front lower, rear upper, rear lower
    (the mixer's order); vanes ``front``, ``rear``; joints ``j1``–``j3``; earth-frame vectors
    (``wind``, ``ee``, ``ee_ref``) in NED ``x``, ``y``, ``z``; dimensionless columns have no
    unit suffix. Each field's Arrow metadata repeats its ``unit`` (``"m/s²"``), ``signal``
    and ``index``. The plant state has one sample more than the signals (the state at t_N):
    the last row of each (run, controller) carries only that final state, its signal
    columns are null, and its ``t`` is t_{N−1} + Δt. The file's schema metadata (key
    ``tandemarm``, JSON) holds the scenario's name, title, duration, info, controllers,
    gains, the per-signal column layout, per-trajectory sample counts and the metrics;
    :func:`load_trajectories` uses it to rebuild the arrays exactly (dtype and shape).
``metrics_<name>.json``
    the scenario's metrics (strict JSON: NaN is written as ``null``, ±∞ as the strings
    ``"inf"``/``"-inf"``).

Every file is written to a temporary name in the target folder and renamed into place, so a
reader never sees a half-written file.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm.files import atomic_write, jsonable

__all__ = [
    "FORMAT",
    "column_layout",
    "load_metadata",
    "load_result",
    "load_trajectories",
    "save_results",
]

#: Version tag of the Parquet layout, stored in the file metadata.
FORMAT = "tandemarm.scenario/1"
_META_KEY = b"tandemarm"

_STATE = (("x", "m"), ("y", "m"), ("z", "m"), ("phi", "rad"), ("theta", "rad"),
          ("psi", "rad"), ("u", "m/s"), ("v", "m/s"), ("w", "m/s"), ("p", "rad/s"),
          ("q", "rad/s"), ("r", "rad/s"), ("q1", "rad"), ("q2", "rad"), ("q3", "rad"),
          ("q1dot", "rad/s"), ("q2dot", "rad/s"), ("q3dot", "rad/s"))
_PER_S = {"m": "m/s", "rad": "rad/s", "m/s": "m/s²", "rad/s": "rad/s²"}
_L1 = (("u", "m/s²"), ("v", "m/s²"), ("w", "m/s²"), ("p", "rad/s²"), ("q", "rad/s²"),
       ("r", "rad/s²"), ("phi", "rad/s"), ("theta", "rad/s"))
_XYZ = lambda unit: tuple((a, unit) for a in "xyz")  # noqa: E731
_ROTORS = ("fu", "fl", "ru", "rl")
_JOINTS = ("j1", "j2", "j3")
_RB = (("u", "m/s"), ("v", "m/s"), ("w", "m/s"), ("r", "rad/s"))

#: Known signals: key → (column prefix, ((component, unit), ...)); unit "1" = dimensionless.
_SIGNALS: dict[str, tuple[str, tuple[tuple[str, str], ...]]] = {
    "x": ("", _STATE),
    "y": ("meas_", _STATE),
    "xdot": ("xdot_", tuple((n, _PER_S[u]) for n, u in _STATE)),
    "p_ref": ("p_ref_", (("x", "m"), ("y", "m"), ("z", "m"), ("psi", "rad"))),
    "q_ref": ("q_ref_", tuple((f"q{i}", "rad") for i in (1, 2, 3))
              + tuple((f"q{i}dot", "rad/s") for i in (1, 2, 3))
              + tuple((f"q{i}ddot", "rad/s²") for i in (1, 2, 3))),
    "payload": ("payload", (("", "kg"),)),
    "payload_est": ("payload_est", (("", "kg"),)),
    "wind": ("wind_", _XYZ("m/s")),
    "r_b": ("r_b_", _RB),
    "u_ref": ("u_ref_", _RB),
    "f_hat": ("f_hat_", _L1),
    "f_arm": ("f_arm_", _L1),
    "f_lumped": ("f_lumped_", _L1),
    "u_b": ("u_b_", (("alt", "1"), ("rol", "1"), ("pit", "1"), ("yaw", "1"))),
    "tau_cmd": ("tau_cmd_", tuple((j, "N m") for j in _JOINTS)),
    "tau": ("tau_", tuple((j, "N m") for j in _JOINTS)),
    "omega": ("omega_", tuple((r, "rad/s") for r in _ROTORS)),
    "delta": ("delta_", (("front", "rad"), ("rear", "rad"))),
    "sat_omega": ("sat_omega_", tuple((r, "1") for r in _ROTORS)),
    "sat_delta": ("sat_delta_", (("front", "1"), ("rear", "1"))),
    "sat_tau": ("sat_tau_", tuple((j, "1") for j in _JOINTS)),
    "sat_speed": ("sat_speed_", tuple((j, "1") for j in _JOINTS)),
    "ok": ("ok", (("", "1"),)),
    "ee": ("ee_", _XYZ("m")),
    "ee_ref": ("ee_ref_", _XYZ("m")),
}
_UNIT_TOKEN = {"1": "", "m": "m", "rad": "rad", "m/s": "m_s", "rad/s": "rad_s", "m/s²": "m_s2",
               "rad/s²": "rad_s2", "N m": "N_m", "kg": "kg", "s": "s"}
_FIXED = ("run", "controller", "sample", "t")


def _join(prefix: str, comp: str, unit: str) -> str:
    tok = _UNIT_TOKEN.get(unit, unit.replace(" ", "_").replace("/", "_"))
    name = prefix + comp if comp else prefix.rstrip("_")
    return f"{name}_{tok}" if tok else name


def column_layout(key: str, trailing: tuple[int, ...]) -> tuple[list[str], list[str]]:
    """Column names and units of the scalar components of signal ``key``.

    Parameters
    ----------
    key : str
        Signal name in a trajectory dict (``"x"``, ``"omega"``, …).
    trailing : tuple of int
        Shape of one sample of it (``()`` for a scalar signal, ``(18,)`` for the state).

    Returns
    -------
    names, units : list of str
        One entry per component, in C order. Signals this module does not know, or whose
        shape differs from the known one, get ``<key>_<i>[_<j>…]`` and an empty unit.
    """
    size = int(np.prod(trailing, dtype=int))
    known = _SIGNALS.get(key)
    if known is not None and len(known[1]) == size and len(trailing) <= 1:
        prefix, comps = known
        return [_join(prefix, c, u) for c, u in comps], [u for _, u in comps]
    if not trailing:
        return [key], [""]
    names = [key + "_" + "_".join(str(i) for i in idx) for idx in np.ndindex(*trailing)]
    return names, [""] * size


def _blob(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape),
            "data": base64.b64encode(a.tobytes()).decode("ascii")}


def _unblob(d: Mapping[str, Any]) -> np.ndarray:
    raw = base64.b64decode(d["data"])
    return np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()


def _scenario_table(result) -> tuple[Any, dict[str, Any]]:
    """The Arrow table and the metadata dict of one ScenarioResult."""
    import pyarrow as pa  # lazy (heavy): pyarrow, kept off the CLI's start

    sc = result.scenario
    trajs = list(result.traj.items())
    # layout of every signal present in any trajectory (first seen order, t excluded)
    layout: dict[str, dict[str, Any]] = {}
    per_traj: list[dict[str, Any]] = []
    for (label, ctrl), tr in trajs:
        if "t" not in tr:
            raise ValueError(f"trajectory ({label!r}, {ctrl!r}) has no 't'")
        n = int(np.shape(tr["t"])[0])
        entry: dict[str, Any] = {"run": str(label), "controller": str(ctrl), "n_samples": n,
                                 "keys": [], "extra_rows": {}, "blobs": {}}
        for key, val in tr.items():
            if key == "t":
                continue
            a = np.asarray(val)
            if a.ndim == 0 or a.shape[0] not in (n, n + 1) or a.dtype.kind not in "biuf":
                entry["blobs"][key] = _blob(a)  # kept whole in the metadata, exactly
                continue
            trailing = tuple(int(s) for s in a.shape[1:])
            lay = layout.get(key)
            if lay is None:
                names, units = column_layout(key, trailing)
                layout[key] = {"trailing": list(trailing), "dtype": a.dtype.str,
                               "columns": names, "units": units}
            elif tuple(lay["trailing"]) != trailing:
                raise ValueError(f"signal {key!r}: shape {trailing} in ({label!r}, {ctrl!r}) "
                                 f"differs from {tuple(lay['trailing'])} in another run")
            elif lay["dtype"] != a.dtype.str:
                lay["dtype"] = np.result_type(np.dtype(lay["dtype"]), a.dtype).str
            entry["keys"].append(key)
            entry["extra_rows"][key] = int(a.shape[0] - n)
        per_traj.append(entry)
    cols = [c for lay in layout.values() for c in lay["columns"]]
    clash = sorted({c for c in cols if cols.count(c) > 1} | (set(cols) & set(_FIXED)))
    if clash:
        raise ValueError(f"column name(s) {clash} would be produced twice; rename the signals")

    rows = [e["n_samples"] + 1 for e in per_traj]
    total = int(sum(rows))
    data: dict[str, np.ndarray] = {}
    masks: dict[str, np.ndarray] = {}
    for lay in layout.values():
        dt = np.dtype(lay["dtype"])
        for c in lay["columns"]:
            data[c] = np.zeros(total, dtype=dt)
            masks[c] = np.ones(total, dtype=bool)  # True = null
    run_col, ctrl_col = [], []
    sample = np.zeros(total, dtype=np.int64)
    t_col = np.zeros(total)
    t_mask = np.zeros(total, dtype=bool)
    off = 0
    for ((_, _), tr), e, nr in zip(trajs, per_traj, rows, strict=True):
        n = e["n_samples"]
        run_col += [e["run"]] * nr
        ctrl_col += [e["controller"]] * nr
        sample[off:off + nr] = np.arange(nr)
        t = np.asarray(tr["t"], dtype=float)
        t_col[off:off + n] = t
        if n >= 2:
            t_col[off + n] = t[-1] + (t[-1] - t[-2])
        else:
            t_mask[off + n] = True
        for key in e["keys"]:
            a = np.asarray(tr[key])
            m = a.shape[0]
            flat = a.reshape(m, -1)
            for j, c in enumerate(layout[key]["columns"]):
                data[c][off:off + m] = flat[:, j]
                masks[c][off:off + m] = False
        off += nr

    fields, arrays = [], []
    for name, arr in (("run", run_col), ("controller", ctrl_col)):
        fields.append(pa.field(name, pa.dictionary(pa.int32(), pa.string())))
        arrays.append(pa.array(arr, type=pa.string()).dictionary_encode())
    fields.append(pa.field("sample", pa.int64(), metadata={"unit": "1"}))
    arrays.append(pa.array(sample))
    fields.append(pa.field("t", pa.float64(), metadata={"unit": "s", "signal": "t"}))
    arrays.append(pa.array(t_col, mask=t_mask))
    for key, lay in layout.items():
        for j, (c, u) in enumerate(zip(lay["columns"], lay["units"], strict=True)):
            arr = pa.array(data[c], mask=masks[c])
            fields.append(pa.field(c, arr.type, metadata={"unit": u, "signal": key,
                                                          "index": str(j)}))
            arrays.append(arr)
    meta = {
        "format": FORMAT,
        "scenario": sc.name,
        "title": sc.title,
        "duration_s": float(sc.duration),
        "info": jsonable(sc.info),
        "run_labels": [r.label for r in sc.runs],
        "controllers": list(result.controllers),
        "gains": result.gains,
        "signals": layout,
        "trajectories": per_traj,
        "metrics": jsonable(result.metrics),
    }
    schema = pa.schema(fields, metadata={_META_KEY: json.dumps(meta, allow_nan=False)})
    return pa.Table.from_arrays(arrays, schema=schema), meta


def save_results(results: Mapping[str, Any], out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write each scenario's trajectories (Parquet) and metrics (JSON) (module docstring).

    Parameters
    ----------
    results : mapping name → ScenarioResult
        As returned by :func:`tandemarm.sim.scenarios.run_scenarios`.
    out_dir : path
        Folder for the files (created if needed).

    Returns
    -------
    list of Path
        ``scenario_<name>.parquet`` and ``metrics_<name>.json`` per scenario, in order.

    Raises
    ------
    ValueError
        A trajectory without ``t``, a signal whose per-sample shape differs between runs, or
        two signals mapping to the same column name.
    """
    import pyarrow.parquet as pq  # lazy (heavy): pyarrow, kept off the CLI's start

    out = Path(out_dir)
    written: list[Path] = []
    for name, res in results.items():
        table, meta = _scenario_table(res)
        p = atomic_write(out / f"scenario_{name}.parquet",
                          lambda tmp, table=table: pq.write_table(table, tmp,
                                                                  compression="zstd"))
        text = json.dumps(meta["metrics"], indent=2, allow_nan=False) + "\n"
        j = atomic_write(out / f"metrics_{name}.json",
                          lambda tmp, text=text: tmp.write_text(text, encoding="utf-8"))
        written += [p, j]
    return written


def load_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``tandemarm`` metadata of a ``scenario_<name>.parquet`` file (module docstring).

    Raises
    ------
    ValueError
        The file was not written by :func:`save_results`.
    """
    import pyarrow.parquet as pq  # lazy (heavy): pyarrow, kept off the CLI's start

    md = pq.read_schema(path).metadata or {}
    if _META_KEY not in md:
        raise ValueError(f"{path}: no 'tandemarm' metadata; not written by save_results")
    meta = json.loads(md[_META_KEY])
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def load_trajectories(path: str | os.PathLike[str]
                      ) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """Read back the trajectories of a ``scenario_<name>.parquet`` file.

    Parameters
    ----------
    path : path
        A file written by :func:`save_results`.

    Returns
    -------
    dict (run label, controller) → dict of arrays
        The same keys, shapes, dtypes and values as the ``traj`` that was saved: ``t`` (N,)
        [s], ``x`` (N + 1, 18), the signals (N, …).
    """
    import pyarrow.parquet as pq  # lazy (heavy): pyarrow, kept off the CLI's start

    meta = load_metadata(path)
    table = pq.read_table(path)
    run = np.asarray(table.column("run").to_pylist(), dtype=object)
    ctrl = np.asarray(table.column("controller").to_pylist(), dtype=object)
    cache: dict[str, np.ndarray] = {}

    def col(name: str) -> np.ndarray:
        if name not in cache:
            cache[name] = table.column(name).to_numpy(zero_copy_only=False)
        return cache[name]

    out: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for e in meta["trajectories"]:
        idx = np.nonzero((run == e["run"]) & (ctrl == e["controller"]))[0]
        idx = idx[np.argsort(col("sample")[idx], kind="stable")]
        n = int(e["n_samples"])
        if idx.size != n + 1:
            raise ValueError(f"{path}: ({e['run']!r}, {e['controller']!r}) has {idx.size} "
                             f"rows, expected {n + 1}")
        tr: dict[str, np.ndarray] = {"t": np.asarray(col("t")[idx[:n]], dtype=float)}
        for key in e["keys"]:
            lay = meta["signals"][key]
            m = n + int(e["extra_rows"][key])
            rows = idx[:m]
            parts = [np.asarray(col(c)[rows]) for c in lay["columns"]]
            a = np.stack(parts, axis=1) if parts else np.zeros((m, 0))
            tr[key] = a.astype(np.dtype(lay["dtype"]), copy=False).reshape(
                (m, *lay["trailing"]))
        for key, b in e["blobs"].items():
            tr[key] = _unblob(b)
        out[(e["run"], e["controller"])] = tr
    return out


def load_result(path: str | os.PathLike[str]) -> Any:
    """Read a ``scenario_<name>.parquet`` file back as a
    :class:`~tandemarm.sim.scenarios.ScenarioResult` (what the Markdown report and the
    HTML report take).

    The trajectories, controllers, gains and metrics are the saved ones exactly. The
    scenario's runs are rebuilt from the saved trajectories: each :class:`~tandemarm.sim.
    scenarios.RunSpec` takes its references, payloads and wind from the run's first
    trajectory; its ``ee_ref`` (a path in Σb) and ``f_ee`` are not in the file and are
    None: the gripper's earth-frame target is each trajectory's ``ee_ref`` [m].

    Raises
    ------
    ValueError
        The file was not written by :func:`save_results`.
    """
    from tandemarm.sim.scenarios import RunSpec, Scenario, ScenarioResult  # lazy: JAX

    meta = load_metadata(path)
    traj = load_trajectories(path)
    runs = []
    for label in meta["run_labels"]:
        tr = next((v for (lb, _), v in traj.items() if lb == label), None)
        if tr is None:
            continue
        n = int(np.shape(tr["t"])[0])

        def get(key: str, shape: tuple[int, ...], tr=tr, n=n) -> np.ndarray:
            return np.asarray(tr[key], dtype=float) if key in tr else np.zeros((n, *shape))

        runs.append(RunSpec(label, get("p_ref", (4,)), get("q_ref", (9,)), get("payload", ()),
                            get("payload_est", ()), get("wind", (3,))))
    sc = Scenario(meta["scenario"], meta["title"], float(meta["duration_s"]), tuple(runs),
                  dict(meta.get("info") or {}))
    return ScenarioResult(sc, tuple(meta["controllers"]), meta["gains"], traj,
                          dict(meta.get("metrics") or {}))
