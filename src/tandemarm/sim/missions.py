"""User missions as data (issue 17): a task of the user's, flown like the paper's scenarios.

A mission is a TOML table (in a campaign specification, ``[mission]`` with
``campaign.mission = "user"``)::

    [mission]
    title = "pick a part from a shelf"
    duration = 20.0                 # s
    start = 1.0                     # s, when the gripper starts its first move (default 1)
    gust = "light"                  # Dryden severity at 2 m, as scenario 3.3 (default "none")

    [[mission.gripper]]             # gripper waypoints, in order
    at = [0.0, 0.15, 0.30]          # m
    frame = "body"                  # Σb of the hover pose (default) or "earth" (NED, m)
    move = 1.5                      # s, the move there (default 1.5)
    dwell = 3.0                     # s, held there (default 3)

    [[mission.vehicle]]             # vehicle waypoints (optional)
    at = [0.5, 0.0, -0.2]           # m, earth frame (NED: z down)
    t = 2.0                         # s, start of the move
    move = 3.0                      # s, its duration

    [[mission.grasp]]               # payload changes at the gripper (optional)
    t = 9.0                         # s
    mass = 0.2                      # kg held from then on (0: released)

What it means, stated once (:func:`build_mission`):

* The gripper moves from the initial posture through the waypoints as scenario 3 does:
  joint-space quintic moves between the closed-form inverse-kinematics solutions of the
  waypoints (:func:`tandemarm.control.arm.inverse_kinematics`, each from the previous
  posture), so its path and the joint reference are consistent and their derivatives exact.
  A waypoint in the earth frame is taken relative to where the vehicle's reference is when
  the gripper arrives there (heading 0, level).
* The vehicle's reference position moves along quintic moves between its waypoints (from
  the origin); the heading stays 0. The gripper's target in the earth frame is the vehicle's
  reference pose plus the forward kinematics of the joint reference, with the exact time
  derivatives of both (what the whole-body controller tracks; the paper's controllers fly
  the joint reference and the position reference).
* A grasp sets the mass at the gripper from its time on; the arm's controller is told the
  mass at the grasp, the platform's controllers are not (as scenario 3.2).
* Every time must fit in ``duration`` (0, :data:`MAX_DURATION`] s; every waypoint must be
  reachable within the joint limits; a grasp's mass must be in [0, ``arm.payload_max``].
  Each violation is refused (:class:`MissionError`) with the field named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tandemarm.params import Params
from tandemarm.sim.scenarios import (
    EE_DWELL_S,
    EE_MOVE_S,
    STEP_T,
    RunSpec,
    Scenario,
    gripper_path,
    smoothstep,
)

__all__ = ["MAX_DURATION", "MissionError", "build_mission", "check_mission"]

#: Longest user mission [s] (a guard against a typo of a zero: 10 min of 10 ms samples).
MAX_DURATION = 600.0
_TOP = ("title", "duration", "start", "gust", "gripper", "vehicle", "grasp")
_KEYS = {"gripper": ("at", "frame", "move", "dwell"), "vehicle": ("at", "t", "move"),
         "grasp": ("t", "mass")}
# scenario 3's timing: the move, the dwell and the start of the first move
_DEFAULT_MOVE, _DEFAULT_DWELL, _DEFAULT_START = EE_MOVE_S, EE_DWELL_S, STEP_T


class MissionError(ValueError):
    """A user mission that cannot be flown (the message names the field)."""


def _num(where: str, v: Any, lo: float = -math.inf, hi: float = math.inf,
         lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise MissionError(f"{where} = {v!r}: must be a finite number")
    v = float(v)
    if v < lo or v > hi or (lo_open and v == lo):
        raise MissionError(f"{where} = {v:g}: allowed {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return v


def _point(where: str, v: Any) -> np.ndarray:
    if not isinstance(v, list) or len(v) != 3:
        raise MissionError(f"{where} = {v!r}: three numbers [x, y, z] in m")
    return np.array([_num(f"{where}[{i}]", x) for i, x in enumerate(v)])


def _items(raw: Mapping[str, Any], key: str) -> list[Mapping[str, Any]]:
    items = raw.get(key, [])
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise MissionError(f"mission.{key}: a list of tables ([[mission.{key}]])")
    for k, it in enumerate(items):
        extra = sorted(set(it) - set(_KEYS[key]))
        if extra:
            raise MissionError(f"mission.{key}[{k}]: unknown key(s) {extra}; allowed "
                               f"{list(_KEYS[key])}")
    return items


def _vehicle_path(raw: Mapping[str, Any], t: np.ndarray, duration: float) -> np.ndarray:
    """Vehicle reference (N, 9): position, velocity, acceleration [m, m/s, m/s²], NED."""
    out = np.zeros((t.size, 9))
    prev, t_end = np.zeros(3), -math.inf
    for k, wp in enumerate(_items(raw, "vehicle")):
        where = f"mission.vehicle[{k}]"
        if "at" not in wp or "t" not in wp:
            raise MissionError(f"{where}: needs at = [x, y, z] (m) and t (s)")
        at = _point(f"{where}.at", wp["at"])
        t0 = _num(f"{where}.t", wp["t"], 0.0, duration)
        T = _num(f"{where}.move", wp.get("move", _DEFAULT_MOVE), 0.0, duration, lo_open=True)
        if t0 < t_end - 1e-9:
            raise MissionError(f"{where}.t = {t0:g} s: starts before the previous move ends "
                               f"({t_end:g} s)")
        if t0 + T > duration + 1e-9:
            raise MissionError(f"{where}: the move ends at {t0 + T:g} s, after the mission's "
                               f"duration {duration:g} s")
        v, d, dd = smoothstep(t, t0, T)
        seg = t >= t0
        out[seg, 0:3] = prev + v[seg, None] * (at - prev)
        out[seg, 3:6] = d[seg, None] * (at - prev)
        out[seg, 6:9] = dd[seg, None] * (at - prev)
        prev, t_end = at, t0 + T
    return out


def check_mission(raw: Any, params: Params, ts: float = 0.01) -> None:
    """Refuse a mission that cannot be flown (:class:`MissionError` naming the field): builds
    it once (module docstring)."""
    build_mission(raw, params, ts=ts)


def build_mission(raw: Any, params: Params, *, ts: float = 0.01):
    """The :class:`tandemarm.sim.scenarios.Scenario` (name ``"user"``, one run) of mission
    ``raw`` (module docstring) on ``params``' arm, sampled every ``ts`` [s].

    Raises
    ------
    MissionError
        Naming the field and what is allowed.
    """
    from tandemarm.control.arm import UnreachableError, inverse_kinematics

    if not isinstance(raw, Mapping):
        raise MissionError("mission: a table ([mission]: duration, gripper, vehicle, grasp)")
    extra = sorted(set(raw) - set(_TOP))
    if extra:
        raise MissionError(f"mission: unknown key(s) {extra}; allowed {list(_TOP)}")
    if "duration" not in raw:
        raise MissionError("mission.duration: missing (s, the length of the mission)")
    duration = _num("mission.duration", raw["duration"], 0.0, MAX_DURATION, lo_open=True)
    start = _num("mission.start", raw.get("start", _DEFAULT_START), 0.0, duration)
    title = raw.get("title", "user mission")
    if not isinstance(title, str):
        raise MissionError(f"mission.title = {title!r}: a string")
    from tandemarm.env.wind import GUST_SETTINGS

    gust = raw.get("gust", "none")
    if gust not in GUST_SETTINGS:
        raise MissionError(f"mission.gust = {gust!r}: allowed {list(GUST_SETTINGS)}")
    n = round(duration / ts)
    t = np.arange(n) * ts
    base = _vehicle_path(raw, t, duration)
    q0 = np.asarray(params.arm.q0, dtype=float)
    q = np.zeros((n, 9))
    q[:, :3] = q0
    prev, t0 = q0, start
    points = []
    for k, wp in enumerate(_items(raw, "gripper")):
        where = f"mission.gripper[{k}]"
        if "at" not in wp:
            raise MissionError(f"{where}: needs at = [x, y, z] (m)")
        at = _point(f"{where}.at", wp["at"])
        frame = wp.get("frame", "body")
        if frame not in ("body", "earth"):
            raise MissionError(f"{where}.frame = {frame!r}: allowed 'body', 'earth'")
        T = _num(f"{where}.move", wp.get("move", _DEFAULT_MOVE), 0.0, duration, lo_open=True)
        dwell = _num(f"{where}.dwell", wp.get("dwell", _DEFAULT_DWELL), 0.0, duration)
        if t0 + T > duration + 1e-9:
            raise MissionError(f"{where}: the move ends at {t0 + T:g} s, after the mission's "
                               f"duration {duration:g} s")
        if frame == "earth":  # relative to the vehicle's reference when the gripper arrives
            at = at - base[min(n - 1, round((t0 + T) / ts)), 0:3]
        try:
            qk = inverse_kinematics(params.arm, at, prev)
        except UnreachableError as err:
            raise MissionError(f"{where}.at: {err}") from None
        v, d, dd = smoothstep(t, t0, T)
        seg = t >= t0
        q[seg, 0:3] = prev + v[seg, None] * (qk - prev)
        q[seg, 3:6] = d[seg, None] * (qk - prev)
        q[seg, 6:9] = dd[seg, None] * (qk - prev)
        points.append(at.tolist())
        prev, t0 = qk, t0 + T + dwell
    payload = np.zeros(n)
    grasps = sorted(_items(raw, "grasp"), key=lambda g: g.get("t", 0.0))
    for k, g in enumerate(grasps):
        where = f"mission.grasp[{k}]"
        if "t" not in g or "mass" not in g:
            raise MissionError(f"{where}: needs t (s) and mass (kg)")
        tg = _num(f"{where}.t", g["t"], 0.0, duration)
        mg = _num(f"{where}.mass", g["mass"], 0.0, float(params.arm.payload_max))
        payload[t >= tg] = mg
    path = np.asarray(gripper_path(params.arm, q[:, :3]))
    p_ref = np.zeros((n, 4))
    p_ref[:, 0:3] = base[:, 0:3]
    run = RunSpec("user", p_ref, q, payload, payload.copy(), np.zeros((n, 3)),
                  ee_ref=path, base_ref=base)
    info = {"title": title, "duration_s": duration, "gust": gust, "gripper_points_b_m": points,
            "vehicle": [list(map(float, w["at"])) for w in _items(raw, "vehicle")],
            "grasps": [(float(g["t"]), float(g["mass"])) for g in grasps]}
    return Scenario("user", title, duration, (run,), info)
