"""Campaign specifications: the mission, the controllers and the uncertainties, as data.

A campaign (issue 17) flies one mission many times, each run with its own draw of the
uncertain quantities, and compares controllers on the statistics. This module reads and
checks the specification and draws the runs; flying them is the runner's job.

The specification is a TOML file::

    [campaign]
    mission = "2"                   # a scenario of tandemarm.sim.scenarios.SCENARIOS, or
                                    # "user" with a [mission] table (tandemarm.sim.missions)
    controllers = ["bc", "ac", "wbc"]
    runs = 200                      # runs per controller
    seed = 0                        # master seed
    config = "my_vehicle.toml"      # optional: the nominal vehicle (default: the paper's)
    noise = true                    # sensor noise (params.sensor), default on
    gust = "light"                  # Dryden severity of scenario 3.3's wind (default light)
    seeds = "drawn"                 # per-run seeds drawn (default) or "index": run i, seed i
    first_seed = 0                  # seeds = "index": run i flies seed first_seed + i;
                                    # seeds = "fixed": every run flies seed first_seed
    design = "random"               # or "grid": every combination of the choices, once
    plain_l1 = false                # the AC's L1 predictor as printed (tandemarm scenario
                                    # --plain-l1; default: actuator-aware)

    [uncertain."vehicle.mass"]      # any parameter by its dotted name
    dist = "uniform"
    relative = true                 # a fraction of the nominal value: ±10 %
    low = -0.1
    high = 0.1

    [uncertain."duct.k_duct"]
    dist = "normal"                 # truncated to [low, high]
    relative = true
    sigma = 0.1
    low = -0.2
    high = 0.2

    [uncertain.payload]             # kg in the gripper (absolute)
    dist = "choice"
    values = [0.0, 0.1, 0.5]

    [uncertain.gust]                # Dryden severity of the run (scenario 3.3's wind)
    dist = "choice"
    values = ["light", "moderate"]

Rules (each refused with the field named and what is allowed):

* unknown tables or keys; a mission or controller that does not exist; ``runs`` outside
  1 … :data:`MAX_RUNS`; a negative seed;
* a parameter that is not a numeric field of :class:`tandemarm.params.Params` (static fields
  such as the momentum model cannot be sampled); an array field (an inertia matrix, the
  link masses) only ``relative`` (the whole array scaled by one factor);
* ``uniform``: ``low < high``; ``normal``: ``sigma > 0`` and ``low ≤ 0 ≤ high`` (a normal
  centred on the nominal value, truncated to the bounds, drawn by rejection); ``choice``: a
  non-empty list of values;
* what a draw means (:class:`Uncertain`): with ``relative = true`` a fraction of the
  nominal value; without, an offset from it in the parameter's SI unit (degrees for an
  angle) for ``uniform`` and ``normal``, the value itself for ``choice``;
* the bounds must keep the vehicle valid: the parameter set at both ends of the range must
  pass :func:`tandemarm.params.validate` (a mass of −10 % is allowed, −150 % is not).
  ``payload`` is in kg, in [0, ``arm.payload_max``] of the nominal vehicle (Table 1:
  0.5 kg); ``gust`` takes the severities of :data:`tandemarm.env.wind.SEVERITIES` (and
  ``"none"``).

What the specials mean in a run (:mod:`tandemarm.campaign.batch`): the payload is grasped at
t = 1 s at the gripper (as scenario 3.2's 100 g, which it replaces there), the arm's
controller told its mass at the grasp, the platform's not; the gust severity is the Dryden
wind of the run at 2 m (scenario 3.3's, whose default ``campaign.gust`` it replaces), added
to any mission.

Reproducibility: run ``i`` is a function of the specification and ``i`` alone. Each
uncertain quantity draws from its own NumPy PCG64 stream, seeded by (master seed, run index,
a hash of the quantity's name), so adding a quantity or changing ``runs`` changes no other
draw; the run's noise, gust and joint-motion seeds are drawn the same way. With
``campaign.seeds = "index"`` they are the run's index instead: run ``i`` then flies the
noise, joint motion and gusts of ``tandemarm scenario MISSION --seed i`` (the seeds of
``tandemarm targets --seeds 0:N``), so a campaign can regenerate a table over seeds 0 … N−1.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm.env.wind import GUST_SETTINGS
from tandemarm.params import ParameterError, Params, load_params, validate
from tandemarm.sim.controllers import names as controller_names
from tandemarm.sim.scenarios import SCENARIOS

__all__ = [
    "DISTRIBUTIONS",
    "MAX_RUNS",
    "SPECIAL",
    "Campaign",
    "RunDraw",
    "SpecError",
    "Uncertain",
    "load_campaign",
    "parse_campaign",
]

#: Distributions an uncertain quantity may follow.
DISTRIBUTIONS = ("uniform", "normal", "choice")
#: Most runs per controller in one campaign (a guard against a typo of a few zeros).
MAX_RUNS = 1_000_000
#: Uncertain quantities that are not vehicle parameters: the payload [kg] and the gust
#: severity.
SPECIAL = ("payload", "gust")

_TOP = ("campaign", "uncertain", "mission")
_CAMPAIGN_KEYS = ("mission", "controllers", "runs", "seed", "config", "name", "noise", "gust",
                  "seeds", "plain_l1", "first_seed", "design")
#: How the runs' draws are made: independent random draws, or every combination of the
#: choices once (a full factorial, e.g. the corners of a box of model errors).
DESIGNS = ("random", "grid")
#: How the runs' noise, gust and joint-motion seeds are chosen (module docstring).
SEED_MODES = ("drawn", "index", "fixed")
_DIST_KEYS = {"uniform": ("low", "high"), "normal": ("sigma", "low", "high"),
              "choice": ("values",)}
_SEEDS = ("noise_seed", "gust_seed", "joint_seed")


class SpecError(ValueError):
    """A campaign specification that cannot be flown (the message names the field)."""


@dataclass(frozen=True)
class Uncertain:
    """One uncertain quantity: its name (dotted parameter or :data:`SPECIAL`), distribution
    and bounds. For a parameter, ``relative = true``: the draw x is a fraction, the value
    nominal × (1 + x); ``relative = false``: a uniform or normal draw is an offset added to
    the nominal value, in the parameter's SI unit (degrees for an angle), and a choice is the
    value itself. ``payload`` [kg] and ``gust`` are the values themselves."""

    name: str
    dist: str
    relative: bool = False
    low: float = math.nan
    high: float = math.nan
    sigma: float = math.nan
    values: tuple = ()

    def draw(self, rng: np.random.Generator) -> Any:
        """One value from ``rng`` (the offset or fraction for a parameter, the value itself
        for a choice)."""
        if self.dist == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        while True:  # normal truncated to [low, high]: rejection (the bounds hold the mean)
            x = float(rng.normal(0.0, self.sigma))
            if self.low <= x <= self.high:
                return x


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` of a campaign flies with: ``values`` the drawn quantity per name
    (as drawn: a fraction for a relative parameter), and its noise, gust and joint-motion
    seeds."""

    index: int
    values: dict[str, Any]
    noise_seed: int
    gust_seed: int
    joint_seed: int


@dataclass(frozen=True)
class Campaign:
    """A checked campaign specification (module docstring)."""

    mission: str
    controllers: tuple[str, ...]
    runs: int
    seed: int
    uncertain: tuple[Uncertain, ...]
    nominal: Params = field(repr=False)
    name: str = ""
    config: str | None = None
    noise: bool = True
    gust: str = "light"
    mission_table: dict | None = field(default=None, repr=False)
    seeds: str = "drawn"
    plain_l1: bool = False
    first_seed: int = 0
    design: str = "random"
    source: dict = field(default_factory=dict, repr=False)

    @property
    def digest(self) -> str:
        """SHA-256 of the specification as read and of the nominal vehicle's parameters
        (canonical JSON): two directories of one campaign hold the same digest; a changed
        specification has another, and so has the same specification over an edited
        ``campaign.config`` file (or changed default parameters)."""
        from tandemarm.params import to_dict

        text = json.dumps({"spec": self.source, "nominal": to_dict(self.nominal)},
                          sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def draw(self, index: int) -> RunDraw:
        """The draw of run ``index`` (0 ≤ index < runs): a function of the specification and
        ``index`` alone (module docstring)."""
        if not (isinstance(index, int | np.integer) and 0 <= index < self.runs):
            raise IndexError(f"run index {index!r}: allowed 0 … {self.runs - 1}")
        if self.design == "grid":  # combination `index` of the choices, the last fastest
            vals, rest = {}, int(index)
            for u in reversed(self.uncertain):
                rest, k = divmod(rest, len(u.values))
                vals[u.name] = u.values[k]
            vals = {u.name: vals[u.name] for u in self.uncertain}
        else:
            vals = {u.name: u.draw(_stream(self.seed, int(index), u.name))
                    for u in self.uncertain}
        if self.seeds in ("index", "fixed"):
            seeds = [self.first_seed + (int(index) if self.seeds == "index" else 0)] * len(_SEEDS)
        else:
            seeds = [int(_stream(self.seed, int(index), s).integers(2**31)) for s in _SEEDS]
        return RunDraw(int(index), vals, *seeds)

    def params_for(self, run: RunDraw) -> Params:
        """The vehicle of a run: the nominal parameters with the drawn offsets applied
        (validated; the specials are not parameters and are left to the runner)."""
        over = {}
        for u in self.uncertain:
            if u.name in SPECIAL:
                continue
            over.update(_override(self.nominal, u, run.values[u.name]))
        return self.nominal.replace(**over) if over else self.nominal


def _stream(seed: int, index: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, index, zlib.crc32(name.encode())])


def _field(p: Params, name: str) -> tuple[Any, Any]:
    """(value, dataclass field) of the dotted parameter ``name``; SpecError if none."""
    group, _, fname = name.partition(".")
    grp = getattr(p, group, None) if group and fname else None
    specs = {f.name: f for f in fields(grp)} if grp is not None and hasattr(
        grp, "__dataclass_fields__") else {}
    if fname not in specs:
        known = [f"{g.name}.{f.name}" for g in fields(p)
                 for f in fields(getattr(p, g.name))
                 if not f.metadata.get("static")]
        raise SpecError(f"uncertain.{name!r}: not a parameter; allowed: the numeric fields of "
                        f"the parameter set ({', '.join(known[:6])}, … {len(known)} in all) "
                        f"or {', '.join(SPECIAL)}")
    spec = specs[fname]
    if spec.metadata.get("static"):
        raise SpecError(f"uncertain.{name!r}: a static setting (a choice of model, not a "
                        "number) cannot be sampled")
    return getattr(grp, fname), spec


def _override(p: Params, u: Uncertain, x: float) -> dict[str, Any]:
    """The dotted override of ``Params.replace`` for draw ``x`` of ``u``."""
    value, spec = _field(p, u.name)
    deg = bool(spec.metadata.get("deg"))  # then given, drawn and overridden in degrees
    v = np.rad2deg(np.asarray(value, dtype=float)) if deg else np.asarray(value, dtype=float)
    if u.relative:
        new = v * (1.0 + x)
    elif u.dist == "choice":
        new = np.full_like(v, float(x))
    else:
        new = v + x
    return {u.name + ("_deg" if deg else ""): new.tolist() if new.ndim else float(new)}


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SpecError(f"{where} = {value!r}: must be a finite number")
    return float(value)


def _uncertain(name: str, table: Any, nominal: Params) -> Uncertain:
    where = f"uncertain.{name!r}"
    if not isinstance(table, Mapping):
        raise SpecError(f"{where}: must be a table (dist = ..., ...)")
    dist = table.get("dist")
    if dist not in DISTRIBUTIONS:
        raise SpecError(f"{where}.dist = {dist!r}: allowed {', '.join(DISTRIBUTIONS)}")
    allowed = ("dist", "relative", *_DIST_KEYS[dist])
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise SpecError(f"{where}: unknown key(s) {extra} for dist = {dist!r}; allowed "
                        f"{list(allowed)}")
    missing = [k for k in _DIST_KEYS[dist] if k not in table]
    if missing:
        raise SpecError(f"{where}: dist = {dist!r} needs {missing}")
    relative = table.get("relative", False)
    if not isinstance(relative, bool):
        raise SpecError(f"{where}.relative = {relative!r}: must be true or false")
    kw: dict[str, Any] = {"name": name, "dist": dist, "relative": relative}
    if dist == "choice":
        vals = table["values"]
        if not isinstance(vals, list) or not vals:
            raise SpecError(f"{where}.values: must be a non-empty list")
        kw["values"] = tuple(vals)
    else:
        lo, hi = _number(f"{where}.low", table["low"]), _number(f"{where}.high", table["high"])
        if not lo < hi:
            raise SpecError(f"{where}: low = {lo:g} must be below high = {hi:g}")
        kw |= {"low": lo, "high": hi}
        if dist == "normal":
            sg = _number(f"{where}.sigma", table["sigma"])
            if sg <= 0:
                raise SpecError(f"{where}.sigma = {sg:g}: must be > 0")
            if not lo <= 0.0 <= hi:
                raise SpecError(f"{where}: the normal is centred on the nominal value, so "
                                f"[low, high] = [{lo:g}, {hi:g}] must hold 0")
            # the draw is by rejection: refuse bounds that would reject almost every draw
            kept = 0.5 * (math.erf(hi / (sg * math.sqrt(2))) - math.erf(lo / (sg * math.sqrt(2))))
            if kept < 1e-3:
                raise SpecError(f"{where}: [low, high] = [{lo:g}, {hi:g}] holds {kept:.2g} of "
                                f"the normal's mass (sigma = {sg:g}); allowed >= 0.001: narrow "
                                "sigma or use dist = \"uniform\"")
            kw["sigma"] = sg
    u = Uncertain(**kw)
    _check_range(u, nominal)
    return u


def _check_range(u: Uncertain, nominal: Params) -> None:
    where = f"uncertain.{u.name!r}"
    ends = list(u.values) if u.dist == "choice" else [u.low, u.high]
    if u.name == "payload":
        if u.relative:
            raise SpecError(f"{where}: the payload is in kg (relative = false)")
        for v in ends:
            kg = _number(f"{where} value", v)
            top = float(nominal.arm.payload_max)
            if not 0.0 <= kg <= top:
                raise SpecError(f"{where}: {kg:g} kg is out of range: allowed [0, {top:g}] kg "
                                "(arm.payload_max)")
        return
    if u.name == "gust":
        if u.dist != "choice" or u.relative:
            raise SpecError(f"{where}: the gust severity is a choice (dist = \"choice\")")
        bad = [v for v in u.values if v not in GUST_SETTINGS]
        if bad:
            raise SpecError(f"{where}.values: {bad} not allowed; allowed {list(GUST_SETTINGS)}")
        return
    value, _ = _field(nominal, u.name)
    if np.ndim(value) and not u.relative:
        raise SpecError(f"{where}: an array parameter (shape {np.shape(value)}) can only be "
                        "varied relative = true (the whole array scaled by one factor)")
    for x in ends:
        x = _number(f"{where} value", x)
        try:
            validate(nominal.replace(**_override(nominal, u, x)))
        except ParameterError as err:
            raise SpecError(f"{where}: the value at {x:g}{' (relative)' if u.relative else ''}"
                            f" makes an invalid vehicle: {err}") from None


def _flag(camp: Mapping[str, Any], key: str, default: bool) -> bool:
    v = camp.get(key, default)
    if not isinstance(v, bool):
        raise SpecError(f"campaign.{key} = {v!r}: true or false")
    return v


def _one_of(camp: Mapping[str, Any], key: str, allowed: tuple[str, ...],
            default: str | None = None) -> str:
    """``campaign.key`` among ``allowed`` (absent: ``default``, else the first allowed)."""
    v = camp.get(key, allowed[0] if default is None else default)
    if v not in allowed:
        raise SpecError(f"campaign.{key} = {v!r}: allowed {list(allowed)}")
    return v


def parse_campaign(raw: Mapping[str, Any], *, base_dir: str | Path = ".") -> Campaign:
    """Check a specification already read from TOML (module docstring for the rules).

    Parameters
    ----------
    raw : mapping
        The TOML tables.
    base_dir : path
        Folder that a relative ``campaign.config`` path is read from.

    Returns
    -------
    Campaign

    Raises
    ------
    SpecError
        Naming the field and what is allowed.
    """
    extra = sorted(set(raw) - set(_TOP))
    if extra:
        raise SpecError(f"unknown table(s) {extra}; allowed {list(_TOP)}")
    camp = raw.get("campaign")
    if not isinstance(camp, Mapping):
        raise SpecError("the [campaign] table is missing (mission, controllers, runs, seed)")
    extra = sorted(set(camp) - set(_CAMPAIGN_KEYS))
    if extra:
        raise SpecError(f"campaign: unknown key(s) {extra}; allowed {list(_CAMPAIGN_KEYS)}")
    mission = camp.get("mission")
    if mission not in (*SCENARIOS, "user"):
        raise SpecError(f"campaign.mission = {mission!r}: allowed {list(SCENARIOS)} or "
                        "\"user\" (with a [mission] table)")
    if (mission == "user") != ("mission" in raw):
        raise SpecError("[mission] (a user mission) goes with campaign.mission = \"user\", "
                        f"and only with it (campaign.mission = {mission!r})")
    ctrl = camp.get("controllers")
    if isinstance(ctrl, str):
        ctrl = [ctrl]
    known = controller_names()
    if not isinstance(ctrl, list) or not ctrl or any(c not in known for c in ctrl):
        raise SpecError(f"campaign.controllers = {ctrl!r}: a non-empty list of {list(known)}")
    if len(set(ctrl)) != len(ctrl):
        raise SpecError(f"campaign.controllers = {ctrl!r}: each controller once")
    design = _one_of(camp, "design", DESIGNS)
    runs = camp.get("runs")
    if design == "grid":
        unc_raw = raw.get("uncertain", {})
        not_choice = sorted(k for k, v in (unc_raw.items() if isinstance(unc_raw, Mapping)
                                           else ()) if not (isinstance(v, Mapping)
                                                            and v.get("dist") == "choice"))
        if not_choice or not unc_raw:
            raise SpecError(f"campaign.design = \"grid\" flies every combination of choices: "
                            f"every uncertain quantity must be dist = \"choice\" (not: "
                            f"{not_choice or 'none given'})")
        n_grid = math.prod(len(v.get("values") or [None]) for v in unc_raw.values())
        if runs is None:
            runs = n_grid
        elif runs != n_grid:
            raise SpecError(f"campaign.runs = {runs!r}: a grid of these choices has {n_grid} "
                            "combinations (leave runs out, or give that number)")
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise SpecError(f"campaign.runs = {runs!r}: an integer in [1, {MAX_RUNS}]")
    seed = camp.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError(f"campaign.seed = {seed!r}: a non-negative integer")
    config = camp.get("config")
    if config is not None and not isinstance(config, str):
        raise SpecError(f"campaign.config = {config!r}: a path to a TOML parameter file")
    try:
        nominal = load_params(Path(base_dir) / config if config else None)
    except ParameterError as err:
        raise SpecError(f"campaign.config: {err}") from None
    unc = raw.get("uncertain", {})
    if not isinstance(unc, Mapping):
        raise SpecError("uncertain: must be tables, one per quantity ([uncertain.\"name\"])")
    items = tuple(_uncertain(str(k), v, nominal) for k, v in sorted(unc.items()))
    name = camp.get("name", "")
    if not isinstance(name, str):
        raise SpecError(f"campaign.name = {name!r}: a string")
    noise = _flag(camp, "noise", True)
    gust = _one_of(camp, "gust", GUST_SETTINGS, "light")
    plain = _flag(camp, "plain_l1", False)
    seeds = _one_of(camp, "seeds", SEED_MODES)
    first = camp.get("first_seed", 0)
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise SpecError(f"campaign.first_seed = {first!r}: a non-negative integer")
    if first and seeds == "drawn":
        raise SpecError("campaign.first_seed goes with seeds = \"index\" (run i flies seed "
                        "first_seed + i) or \"fixed\" (every run flies seed first_seed)")
    table = None
    if mission == "user":
        from tandemarm.sim.missions import MissionError, check_mission

        table = dict(raw["mission"]) if isinstance(raw["mission"], Mapping) else raw["mission"]
        try:
            check_mission(table, nominal)
        except MissionError as err:
            raise SpecError(str(err)) from None
    return Campaign(mission=mission, controllers=tuple(ctrl), runs=runs, seed=seed,
                    uncertain=items, nominal=nominal, name=name, config=config,
                    noise=noise, gust=gust, mission_table=table, seeds=seeds,
                    plain_l1=plain, first_seed=first, design=design,
                    source={k: raw[k] for k in raw})


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign specification file (TOML); SpecError names what is wrong."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SpecError(f"campaign file not found: {path}") from None
    except (UnicodeDecodeError, IsADirectoryError) as err:
        raise SpecError(f"{path}: not a TOML text file ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"{path}: not valid TOML: {err}") from None
    return parse_campaign(raw, base_dir=path.parent)
