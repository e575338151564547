"""Flying one batch of a campaign's runs (issue 17): one compiled program, one vehicle per run.

A batch is ``batch_size`` runs of one controller. Each run ``i`` has its own draw
(:meth:`tandemarm.campaign.spec.Campaign.draw`): its vehicle (the nominal parameters with the
drawn errors), its sensor noise, gusts, random joint motion and payload. The controller keeps
its nominal design, as a real one would: the plant is what is uncertain.

* The mission's signals (references, joint paths, gripper targets) are built on the nominal
  vehicle: the task is defined by the model the controller knows. The sensor noise is drawn
  with the run's own sensor sigmas; the plant flies the run's vehicle, from its own hover
  trim (:func:`tandemarm.trim.hover_trim`; the nominal trim when no vehicle parameter is
  uncertain).
* The specials (:data:`tandemarm.campaign.spec.SPECIAL`): the payload is grasped at the
  gripper at t = 1 s (scenario 3.2's grasp time; in 3.2 it replaces the 100 g; in a user
  mission, :mod:`tandemarm.sim.missions`, it is the mass each of the mission's grasps picks
  up), the arm's controller told its mass at the grasp, the platform's not; the gust
  severity gives the run a Dryden wind at 2 m (scenario 3.3's; in 3.3 it replaces
  ``campaign.gust``, in a user mission its ``gust``), seeded by the run's gust seed.
* Every run of the batch is one lane of :meth:`tandemarm.sim.closed_loop.Loop.run` with
  ``batch_params=True``: the parameters are traced, so one compilation serves every vehicle.
  Where XLA:CPU runs a trajectory as one function (tandemarm's default) the batch flies in
  lanes: each run by the single run's program, one per core at once and one more
  (:data:`EXTRA_LANES`), so a run's row does not depend on its batch, the batch size or the
  process (in this one or on a Dask worker).
  Else the batch is one vmapped program, and a batch shorter than ``batch_size`` (the
  campaign's last) is padded with copies of its last run, so every batch has the one shape.
* A run whose vehicle has no hover trim, or cannot be built, is a row with ``error`` set and
  is not flown; a run whose state becomes non-finite is a row marked ``diverged`` (the scan
  holds its last finite state): neither loses the batch.

The rows' columns are :mod:`tandemarm.campaign.schema`'s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from tandemarm import xla
from tandemarm.campaign.schema import draw_column
from tandemarm.campaign.spec import Campaign, RunDraw
from tandemarm.params import ParameterError, Params
from tandemarm.sim import metrics as met
from tandemarm.sim.closed_loop import stack_params
from tandemarm.sim.controllers import controller as registered
from tandemarm.sim.envelope import first_nonfinite
from tandemarm.sim.scenarios import (
    GRASP_T,
    GUST_ALTITUDE,
    Scenario,
    build_scenario,
    scenario_signals,
)
from tandemarm.trim import TrimError, hover_trim

__all__ = ["BatchOut", "fly_batch", "mission_for", "row_values"]

#: Signals of a kept trajectory (besides ``t``), per run of the mission.
TRAJ_KEYS = ("x", "ee", "ee_ref", "p_ref", "q_ref", "omega", "delta", "tau", "wind", "payload")


@dataclass
class BatchOut:
    """What a batch gives back: its rows (one per run, :mod:`tandemarm.campaign.schema`),
    the trajectories of the runs asked to be kept (index → arrays, see :func:`fly_batch`),
    the wall time [s] and the simulated time [s] (runs × mission duration)."""

    controller: str
    rows: list[dict[str, Any]]
    trajectories: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    seconds: float = 0.0
    simulated_s: float = 0.0


def mission_for(campaign: Campaign, draw: RunDraw, ts: float) -> Scenario:
    """The mission of run ``draw``: :func:`tandemarm.sim.scenarios.build_scenario` with the
    run's joint-motion seed (scenario 2) or gust seed (3.3), its gust severity and payload
    (module docstring)."""
    from tandemarm.env.wind import V_REF, dryden_series, wind_ned  # lazy: SciPy's signal

    name = campaign.mission
    seed = draw.joint_seed if name == "2" else draw.gust_seed
    if name == "user":
        from tandemarm.sim.missions import build_mission

        sc = build_mission(campaign.mission_table, campaign.nominal, ts=ts)
        default = sc.info["gust"]
    else:
        default = campaign.gust if name == "3.3" else "none"
    sev = draw.values.get("gust", default)
    if name != "user":
        sc = build_scenario(name, campaign.nominal, ts=ts, seed=seed,
                            gust=sev if sev != "none" else "light")
    n = sc.runs[0].p_ref.shape[0]
    wind = None
    if sev == "none":
        wind = np.zeros((n, 3))
    elif name != "3.3":
        g = dryden_series(n, ts, draw.gust_seed, sev, GUST_ALTITUDE, V_REF)
        wind = np.asarray(wind_ned(np.zeros(3), g))
    change: dict[str, Any] = {}
    if wind is not None:
        change["wind"] = wind
    runs = sc.runs
    if "payload" in draw.values:
        m = float(draw.values["payload"])
        if name == "user":  # the drawn mass is what each of the mission's grasps picks up
            runs = tuple(dataclasses.replace(r, payload=np.where(r.payload > 0, m, 0.0),
                                             payload_est=np.where(r.payload > 0, m, 0.0))
                         for r in runs)
        else:
            pl = np.where(np.arange(n) * ts >= GRASP_T, m, 0.0)
            change.update(payload=pl, payload_est=pl)
    runs = tuple(dataclasses.replace(r, **change) for r in runs) if change else runs
    info = {**sc.info, "gust": sev, "payload_kg": float(draw.values.get("payload", 0.0)),
            "seed": seed}
    return dataclasses.replace(sc, runs=runs, info=info)


def _nan() -> float:
    return math.nan


def row_values(metrics: dict[str, Any], c: str, sc: Scenario, ok: Sequence[np.ndarray],
               ts: float) -> dict[str, Any]:
    """The metric and outcome columns of one run (:mod:`tandemarm.campaign.schema`) from its
    :func:`~tandemarm.sim.metrics.scenario_metrics` (``metrics``) and each of its runs'
    finite flags ``ok``: errors and saturation times the largest over the mission's runs,
    ``lost`` any of them, the times the earliest."""
    rs = [per[c] for per in metrics["runs"].values()]

    def largest(vals):
        vals = [float(v) for v in vals if v is not None]
        return max(vals) if vals else _nan()

    out: dict[str, Any] = {
        "rmse_x_m": largest(r["rmse"]["x"] for r in rs),
        "rmse_y_m": largest(r["rmse"]["y"] for r in rs),
        "rmse_z_m": largest(r["rmse"]["z"] for r in rs),
        "rmse_psi_deg": largest(r["rmse"]["psi_deg"] for r in rs),
        "ee_max_m": largest(r["ee_error"]["max_norm_m"] for r in rs if "ee_error" in r),
        "ee_rms_m": largest(r["ee_error"]["rms_norm_m"] for r in rs if "ee_error" in r),
    }
    steps = {r["step"]["axis"]: r["step"] for r in rs if "step" in r}
    for ax in ("x", "y", "z", "psi"):
        out[f"t5_{ax}_s"] = float(steps[ax]["response_time_5pct_s"]) if ax in steps else _nan()
    out["overshoot_pct"] = largest(s["overshoot_pct"] for s in steps.values())
    out["steady_error_m"] = largest(abs(float(s["steady_state_error"])) / (100.0 if ax == "psi"
                                    else 1.0) for ax, s in steps.items())
    out["push_max_m"] = largest(r["push"]["max_displacement_m"] for r in rs if "push" in r)
    out["push_recovery_s"] = largest(r["push"]["recovery_s"] for r in rs if "push" in r)
    lim = [r["limits"] for r in rs]
    for col, key in (("sat_rotor_s", "omega"), ("sat_vane_s", "delta"), ("sat_joint_s", "tau")):
        out[col] = largest(m.get(f"{key}_saturated_fraction", 0.0) * sc.duration for m in lim)
    out["attitude_max_deg"] = largest(m["attitude_max_deg"] for m in lim)
    out["gust_side_max_m_s"] = largest([r["wind"]["max_side_m_s"] for r in rs if "wind" in r]
                                       or [0.0])
    out["gust_side_rms_m_s"] = largest([r["wind"]["rms_side_m_s"] for r in rs if "wind" in r]
                                       or [0.0])
    out["governor_share"] = largest(m.get("governor_reshaped_fraction", 0.0) for m in lim)
    lost = [m["lost_control_at_s"] for m in lim if m["lost_control"]]
    out["lost"] = bool(lost)
    out["lost_at_s"] = float(min(lost)) if lost else _nan()
    bad = [k for k in (first_nonfinite(o) for o in ok) if k is not None]
    out["diverged"] = bool(bad)
    out["diverged_at_s"] = float(min(bad) * ts) if bad else _nan()
    out["error"] = ""
    out["traj_file"] = ""
    return out


def _error_row(error: str) -> dict[str, Any]:
    from tandemarm.campaign.schema import METRICS

    row: dict[str, Any] = {m.name: _nan() for m in METRICS}
    row.update(lost=False, lost_at_s=_nan(), diverged=False, diverged_at_s=_nan(),
               error=error, traj_file="")
    return row


def _head(campaign: Campaign, c: str, draw: RunDraw) -> dict[str, Any]:
    row: dict[str, Any] = {"controller": c, "index": draw.index}
    for u in campaign.uncertain:
        v = draw.values[u.name]
        row[draw_column(u.name)] = v if isinstance(v, str) else float(v)
    row.update(noise_seed=draw.noise_seed, gust_seed=draw.gust_seed,
               joint_seed=draw.joint_seed)
    return row


@dataclass
class _Lane:
    draw: RunDraw
    params: Params | None = None
    x0: np.ndarray | None = None
    scenario: Scenario | None = None
    exo: list[dict[str, np.ndarray]] | None = None
    error: str = ""


def _prepare(campaign: Campaign, design, draw: RunDraw, ts: float) -> _Lane:
    lane = _Lane(draw)
    try:
        p = campaign.params_for(draw)
        varied = any(u.name not in ("payload", "gust") for u in campaign.uncertain)
        x0 = np.asarray(hover_trim(p).x if varied else design.x_trim, float)
        sc = mission_for(campaign, draw, ts)
    except (ParameterError, TrimError, ValueError) as err:
        lane.error = f"{type(err).__name__}: {err}"
        return lane
    n = sc.runs[0].p_ref.shape[0]
    origin = np.asarray(design.x_trim, float)[0:3]
    lane.params, lane.x0, lane.scenario = p, x0, sc
    lane.exo = [scenario_signals(sc.name, r_i, run, campaign.nominal, origin, n,
                                 draw.noise_seed, campaign.noise, noise_params=p)
                for r_i, run in enumerate(sc.runs)]
    return lane


#: Prepared runs kept in this process (:func:`_prepared`), the most recent first to stay: the
#: runner flies a chunk of runs with every controller before the next chunk, so each
#: controller after the first finds the chunk's missions built. At least a batch is kept
#: (:func:`fly_batch`); a scenario-2 run's signals and references are ≈ 3.4 MB, so memory stays
#: bounded by the batch, not the campaign.
LANES_KEPT = 16

_LANES: OrderedDict[tuple, _Lane] = OrderedDict()
_LANES_LOCK = threading.Lock()  # the lanes of a batch prepare their runs in threads


def _prepared(campaign: Campaign, digest: str, design, index: int, ts: float,
              kept: int = LANES_KEPT) -> _Lane:
    """:func:`_prepare` of run ``index``, from :data:`_LANES` where the same campaign
    (``digest``, :attr:`Campaign.digest`), run, sample time and design trim (all that a
    prepared run depends on) was prepared before in this process; at most ``kept`` runs stay."""
    trim = np.asarray(design.x_trim, float)
    key = (digest, index, ts, trim.tobytes())
    with _LANES_LOCK:
        lane = _LANES.get(key)
        if lane is not None:
            _LANES.move_to_end(key)
            return lane
    lane = _prepare(campaign, design, campaign.draw(index), ts)  # lanes prepare at once
    with _LANES_LOCK:
        _LANES[key] = lane
        while len(_LANES) > kept:
            _LANES.popitem(last=False)
    return lane


def _stack_tree(tree: Any, n: int) -> Any:
    return jax.tree.map(lambda a: np.repeat(np.asarray(a)[None], n, axis=0), tree)


def _result(campaign: Campaign, controller: str, design, ln: _Lane,
            flown: Sequence[dict[str, np.ndarray]], ts: float, keep: bool
            ) -> tuple[dict[str, Any], dict[str, np.ndarray] | None, float]:
    """Run ``ln``'s row, its kept trajectory (or None) and its simulated seconds, from each
    of its mission's runs flown (``t``, ``x``, ``ok``, ``ee`` and the loop's signals)."""
    row = _head(campaign, controller, ln.draw)
    if ln.error:
        return row | _error_row(ln.error), None, 0.0
    sc = ln.scenario
    skip = ("noise", "imu_noise", "ee_ref", "ee_mode")
    traj, oks = {}, []
    for run, fl in zip(sc.runs, flown, strict=True):
        tr = {k: v for k, v in fl.items() if k not in skip}
        if run.ee_ref is not None:
            tr["ee_ref"] = run.gripper_target(design.x_trim)
        traj[(run.label, controller)] = tr
        oks.append(tr["ok"])
    m = met.scenario_metrics(ln.params, sc, traj, (controller,))
    row = row | row_values(m, controller, sc, oks, ts)
    rec: dict[str, np.ndarray] | None = None
    if keep:
        rec = {"t": flown[0]["t"], "labels": np.array([r.label for r in sc.runs])}
        for r_i, run in enumerate(sc.runs):
            tr = traj[(run.label, controller)]
            for k in TRAJ_KEYS:
                if k in tr:
                    rec[f"{r_i}.{k}"] = np.asarray(tr[k])
    return row, rec, sc.duration


def _flown(res, params: Params) -> dict[str, np.ndarray]:
    """A single run's :class:`~tandemarm.sim.closed_loop.LoopResult` as a flown record, with
    its gripper path in the earth frame."""
    ee = np.asarray(met.gripper_world(params, res.x[:res.t.shape[0]]))
    return {"t": res.t, "x": res.x, "ok": res.ok, "ee": ee, **res.signals}


#: Lanes of a batch beyond the cores it is given (:func:`fly_batch`'s ``threads``): a lane's
#: Python (the mission, the trim, the metrics: ≈ 9 of a run's ≈ 50 ms) does not keep a core
#: busy all of its time, and one more lane flies meanwhile. Measured with
#: ``benchmarks/bench_campaign.py`` (scenario 2, 2 cores): in this process 3 lanes against 2
#: +8 % (median of 3 batches of 32), two single-core Dask workers with 2 lanes each against 1
#: +10 % (3 campaigns of 96 runs each way, alternated).
EXTRA_LANES = 1


def _fly_in_lanes(campaign, controller, design, indices, ts, kept, loop, bp, keep, threads):
    """Each run prepared, flown (the single run's program, each of its mission's runs) and
    made a row in one lane, ``threads`` + :data:`EXTRA_LANES` lanes at once
    (:func:`tandemarm.xla.map_lanes`): one lane's Python (mission, trim, metrics) runs while
    the others fly; nothing is padded."""
    digest = campaign.digest

    def one(i: int):
        ln = _prepared(campaign, digest, design, i, ts, kept)
        flown = [] if ln.error else [
            _flown(loop.run(ln.params, bp, ln.x0, e, check=False), ln.params)
            for e in ln.exo]
        return _result(campaign, controller, design, ln, flown, ts, i in keep)

    return xla.map_lanes(one, indices, (xla.threads() if threads is None else threads)
                         + EXTRA_LANES)


def _fly_vmapped(campaign, controller, design, indices, batch_size, ts, kept, loop, bp, keep):
    """The runs as one vmapped program, padded to ``batch_size`` with copies of the last run
    that can fly (the runs that cannot are flown as that copy and not used)."""
    digest = campaign.digest
    lanes = [_prepared(campaign, digest, design, i, ts, kept) for i in indices]
    good = [ln for ln in lanes if not ln.error]
    if not good:
        return [_result(campaign, controller, design, ln, [], ts, False) for ln in lanes]
    fill = good[-1]
    flown = [ln if not ln.error else fill for ln in lanes]
    flown += [fill] * (batch_size - len(flown))
    n_runs = len(fill.exo)
    params = stack_params([ln.params for ln in flown for _ in range(n_runs)])
    x0 = np.stack([ln.x0 for ln in flown for _ in range(n_runs)])
    exo = {k: np.stack([e[k] for ln in flown for e in ln.exo]) for k in fill.exo[0]}
    res = loop.run(params, _stack_tree(bp, len(x0)), x0, exo, batched=True, batch_params=True,
                   check=False)
    n = res.t.shape[0]
    ee = np.asarray(met.gripper_world_batch(params, np.asarray(res.x)[:, :n]))
    out = []
    for j, ln in enumerate(lanes):
        runs = []
        for r_i in range(0 if ln.error else n_runs):
            lane = j * n_runs + r_i
            tr = {"t": res.t, "x": res.x[lane], "ok": res.ok[lane], "ee": ee[lane]}
            tr.update({k: v[lane] for k, v in res.signals.items()})
            runs.append(tr)
        out.append(_result(campaign, controller, design, ln, runs, ts,
                           ln.draw.index in keep))
    return out


_BLAS_LOCK = threading.Lock()
_BLAS_HOLD: dict[str, Any] = {"count": 0, "limiter": None}


@contextlib.contextmanager
def _one_blas_thread():
    """BLAS on one thread while a batch flies (``threadpoolctl``; restored after). A run's
    Python calls BLAS on 3×3 to 9×9 matrices (the trim's Newton steps, the mission, the
    metrics), and OpenBLAS's second thread then spins on the core another lane flies on:
    ``tandemarm campaign run`` of 1,000 scenario-2 runs in this process took 43.4 s with
    OpenBLAS's default 2 threads and 32.5 s with 1 (2 cores; 1,450 against 2,076 simulated s
    per s once compiled).

    The limit is the process's: batches flying at once in one process (a scheduler's worker
    with several threads runs several tasks) share it, the first applies it and the last to
    end restores the setting."""
    from threadpoolctl import threadpool_limits

    with _BLAS_LOCK:
        if _BLAS_HOLD["count"] == 0:
            _BLAS_HOLD["limiter"] = threadpool_limits(limits=1, user_api="blas")
        _BLAS_HOLD["count"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_HOLD["count"] -= 1
            if _BLAS_HOLD["count"] == 0:
                _BLAS_HOLD.pop("limiter").restore_original_limits()
                _BLAS_HOLD["limiter"] = None


def fly_batch(campaign: Campaign, controller: str, design, indices: Sequence[int],
              batch_size: int, *, keep: Collection[int] = (),
              threads: int | None = None) -> BatchOut:
    """Fly runs ``indices`` (at most ``batch_size``) of ``campaign`` with ``controller``'s
    nominal ``design`` (module docstring: in lanes, or as one vmapped program).

    Parameters
    ----------
    campaign : Campaign
    controller : str
        A registered controller (:mod:`tandemarm.sim.controllers`).
    design
        Its design on the nominal vehicle.
    indices : sequence of int
        Run indices, 1 … ``batch_size`` of them.
    batch_size : int
        Runs per batch (a vmapped batch is padded to it).
    keep : collection of int
        Indices whose trajectories are returned (``BatchOut.trajectories[i]``: ``t`` (N,)
        [s], ``labels`` (R,), and per run r of the mission ``f"{r}.{key}"`` for
        :data:`TRAJ_KEYS`).
    threads : int, optional
        Cores the batch may keep busy where it flies in lanes (default
        :func:`tandemarm.xla.threads`); it flies ``threads`` + :data:`EXTRA_LANES` runs at
        once.

    Returns
    -------
    BatchOut
    """
    from tandemarm.xla import enable_compilation_cache

    enable_compilation_cache()  # a Dask worker process shares the on-disk programs
    t0 = time.perf_counter()
    indices = [int(i) for i in indices]
    if not 1 <= len(indices) <= batch_size:
        raise ValueError(f"fly_batch: {len(indices)} runs for a batch of {batch_size}: "
                         f"allowed 1 … {batch_size}")
    ctrl = registered(controller)
    ts = float(design.ts)
    kept = max(LANES_KEPT, batch_size)  # a whole batch, or the next controller finds none
    loop = ctrl.loop(ts, 0, None)
    bp = ctrl.block_params(design)
    if campaign.plain_l1 and "l1" in bp:  # the L1 predictor as printed (eqs 29-56)
        bp["l1"] = {**bp["l1"], "sat_aware": np.asarray(0.0)}
    keep = set(keep)
    with _one_blas_thread():
        if loop.one_function():
            results = _fly_in_lanes(campaign, controller, design, indices, ts, kept, loop, bp,
                                    keep, threads)
        else:
            results = _fly_vmapped(campaign, controller, design, indices, batch_size, ts,
                                   kept, loop, bp, keep)
    out = BatchOut(controller, [])
    for i, (row, rec, sim_s) in zip(indices, results, strict=True):
        out.rows.append(row)
        out.simulated_s += sim_s
        if rec is not None:
            out.trajectories[i] = rec
    out.seconds = time.perf_counter() - t0
    return out
