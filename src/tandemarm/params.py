"""Typed, validated parameter set of the tandem ducted-fan aerial manipulator.

The values live in one place, ``src/tandemarm/data/paper.toml`` (also reachable as
``configs/paper.toml``), each with its unit and source written beside it. This module
defines the structure: frozen dataclasses registered as JAX pytrees (numeric fields are
leaves that can be traced, vmapped and differentiated; the few discrete choices are static
metadata), the allowed range of every field, and the loader that checks them.

Angles are radians inside; the TOML file gives them in degrees under names ending in
``_deg`` and the loader converts.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = [
    "ArmParams",
    "DuctParams",
    "EnvParams",
    "FuselageParams",
    "JointParams",
    "MixerParams",
    "ParameterError",
    "Params",
    "RotorParams",
    "SensorParams",
    "VaneParams",
    "VehicleParams",
    "default_params",
    "load_params",
]


class ParameterError(ValueError):
    """A parameter set that is malformed or physically impossible."""


def _f(unit: str, lo: float, hi: float, *, lo_open: bool = False, deg: bool = False,
       shape: tuple[int, ...] = (), static: bool = False) -> Any:
    """Field with its unit, allowed closed range [lo, hi] (or (lo, hi] with lo_open)."""
    return field(metadata=dict(unit=unit, lo=lo, hi=hi, lo_open=lo_open, deg=deg, shape=shape,
                               static=static))


def _pytree(cls: type) -> type:
    """Freeze ``cls`` as a dataclass and register it as a pytree (static fields as meta)."""
    cls = dataclass(frozen=True, eq=False)(cls)
    data = [f.name for f in fields(cls) if not f.metadata.get("static", False)]
    meta = [f.name for f in fields(cls) if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


@_pytree
class VehicleParams:
    """Rigid vehicle body without the arm (paper Table 1)."""

    mass: float = _f("kg", 0.0, 100.0, lo_open=True)  # m_b
    inertia: np.ndarray = _f("kg m^2", -10.0, 10.0, shape=(3, 3))  # I_b about the vehicle CG


@_pytree
class FuselageParams:
    """Quadratic fuselage drag on the effective (drag) areas of Table 1."""

    drag_area: np.ndarray = _f("m^2", 0.0, 10.0, shape=(3,))  # (S_x, S_y, S_z) = C_D S


@_pytree
class RotorParams:
    """Blade geometry and airfoil of each of the four rotors (eq. 10)."""

    n_blades: int = _f("-", 1, 12, static=True)
    chord: float = _f("m", 0.0, 0.5, lo_open=True)
    theta0: float = _f("rad", -math.pi / 2, math.pi / 2, deg=True)  # root pitch θ0
    theta_rw: float = _f("rad", -math.pi / 2, math.pi / 2, deg=True)  # linear twist θ_rw
    lift_slope: float = _f("1/rad", 0.0, 2 * math.pi * 1.2, lo_open=True)  # C_a
    drag_coefficient: float = _f("-", 0.0, 0.5)  # C_d (profile)
    inertia: float = _f("kg m^2", 0.0, 0.1)  # J_r, spin-axis inertia of rotor + motor bell


@_pytree
class DuctParams:
    """Duct geometry, placement and the momentum-theory factors (eqs 4–8)."""

    diameter: float = _f("m", 0.0, 5.0, lo_open=True)  # D
    tip_clearance: float = _f("m", 0.0, 0.1)  # σ; rotor radius R = D/2 − σ
    x: np.ndarray = _f("m", -5.0, 5.0, shape=(2,))  # duct centres on x_b (front, rear)
    z: float = _f("m", -2.0, 2.0)  # duct centre height on z_b (down positive)
    z_lip: float = _f("m", -1.0, 1.0)  # ram-drag point (inlet lip) relative to the duct centre
    k_t: float = _f("-", 0.0, 1.0)  # flow-deflection factor, eq. (7)
    k_duct: float = _f("-", 0.0, 3.0)  # duct thrust augmentation, eq. (8)
    k_ram: float = _f("-", 0.0, 1.0)  # fraction of edgewise momentum removed (ram drag)
    hub_moment_axes: str = _f("-", 0, 0, static=True)  # "rigid" or "paper" (eq. 10 L, M)
    momentum_model: str = _f("-", 0, 0, static=True)  # "consistent" or "paper" (eq. 8)

    @property
    def radius(self) -> float:
        """Rotor radius R = D/2 − tip clearance [m]."""
        return self.diameter / 2 - self.tip_clearance

    @property
    def disc_area(self) -> float:
        """Rotor disc area S_D = π R² [m²]."""
        return math.pi * self.radius**2


@_pytree
class VaneParams:
    """Control vanes (rudders) in each duct's outflow (eqs 13–15)."""

    count: int = _f("-", 1, 8, static=True)  # n_v per duct
    span: float = _f("m", 0.0, 2.0, lo_open=True)
    chord: float = _f("m", 0.0, 1.0, lo_open=True)
    lift_slope_2d: float = _f("1/rad", 0.0, 2 * math.pi * 1.2, lo_open=True)
    oswald: float = _f("-", 0.1, 1.0)
    drag_coefficient_0: float = _f("-", 0.0, 0.5)
    drag_max: float = _f("-", 0.5, 2.5)  # flat-plate normal-force drag at 90°
    stall: float = _f("rad", 0.0, math.pi / 4, lo_open=True, deg=True)
    stall_width: float = _f("rad", 0.0, math.pi / 8, lo_open=True, deg=True)
    z: float = _f("m", -2.0, 2.0)  # aerodynamic centre on z_b (down positive); x as ducts

    @property
    def area(self) -> float:
        """Planform area S_v of one vane [m²]."""
        return self.span * self.chord

    @property
    def aspect_ratio(self) -> float:
        """Aspect ratio span/chord [-]."""
        return self.span / self.chord


@_pytree
class MixerParams:
    """Normalisation u_b = [u_alt u_rol u_pit u_yaw] → rotor speeds and vane angles.

    Ω_{front/rear, upper/lower} = Ω_alt u_alt ± Ω_pit u_pit ± Ω_yaw u_yaw, δ = δ_rol u_rol.
    """

    omega_alt: float = _f("rad/s", 0.0, 5000.0, lo_open=True)
    omega_pit: float = _f("rad/s", 0.0, 5000.0, lo_open=True)
    omega_yaw: float = _f("rad/s", 0.0, 5000.0, lo_open=True)
    delta_rol: float = _f("rad", 0.0, math.pi / 2, lo_open=True, deg=True)
    omega_min: float = _f("rad/s", 0.0, 5000.0)  # actuator limits (applied by the sim)
    omega_max: float = _f("rad/s", 0.0, 5000.0, lo_open=True)
    delta_max: float = _f("rad", 0.0, math.pi / 2, lo_open=True, deg=True)


@_pytree
class ArmParams:
    """3-DOF arm, standard D-H (Table 2), link inertias, payload point."""

    a: np.ndarray = _f("m", -2.0, 2.0, shape=(3,))
    alpha: np.ndarray = _f("rad", -math.pi, math.pi, deg=True, shape=(3,))
    d: np.ndarray = _f("m", -2.0, 2.0, shape=(3,))
    q_min: np.ndarray = _f("rad", -2 * math.pi, 2 * math.pi, deg=True, shape=(3,))
    q_max: np.ndarray = _f("rad", -2 * math.pi, 2 * math.pi, deg=True, shape=(3,))
    q0: np.ndarray = _f("rad", -2 * math.pi, 2 * math.pi, deg=True, shape=(3,))
    base_yaw: float = _f("rad", -math.pi, math.pi, deg=True)  # Σ0 = Σb rotated about z_b
    base_offset: np.ndarray = _f("m", -2.0, 2.0, shape=(3,))  # Σ0 origin in Σb
    link_mass: np.ndarray = _f("kg", 0.0, 20.0, lo_open=True, shape=(3,))
    link_com: np.ndarray = _f("m", -2.0, 2.0, shape=(3, 3))  # row i: COM of link i in Σi
    link_inertia: np.ndarray = _f("kg m^2", -1.0, 1.0, shape=(3, 3, 3))  # about COM, in Σi
    payload_max: float = _f("kg", 0.0, 5.0)  # max grasped mass (Table 1)


@_pytree
class JointParams:
    """Joint actuators (Dynamixel XH430), applied as limits by the closed-loop sim."""

    torque_max: float = _f("N m", 0.0, 100.0, lo_open=True)
    speed_max: float = _f("rad/s", 0.0, 100.0, lo_open=True)


@_pytree
class SensorParams:
    """Flight computer and sensors: sample time, measurement noise (standard deviations per
    sample unless a density), latency. Used by the closed-loop simulation and the simulated
    flight tests; noise and delay are switched on per run."""

    sample_time: float = _f("s", 1e-4, 0.1, lo_open=False)
    gyro_noise_density: float = _f("rad/s/sqrt(Hz)", 0.0, 0.1, deg=True)
    accel_noise_density: float = _f("m/s^2/sqrt(Hz)", 0.0, 1.0)
    bandwidth: float = _f("Hz", 0.0, 1000.0, lo_open=True)
    attitude_noise: float = _f("rad", 0.0, 0.2, deg=True)
    position_noise: float = _f("m", 0.0, 1.0)
    velocity_noise: float = _f("m/s", 0.0, 1.0)
    joint_angle_noise: float = _f("rad", 0.0, 0.1, deg=True)
    joint_rate_noise: float = _f("rad/s", 0.0, 1.0)
    delay: float = _f("s", 0.0, 0.2)


@_pytree
class EnvParams:
    """Air and gravity."""

    rho: float = _f("kg/m^3", 0.1, 2.0)
    g: float = _f("m/s^2", 0.0, 30.0, lo_open=True)  # > 0: the hover trim balances weight


_GROUPS: dict[str, type] = {
    "vehicle": VehicleParams,
    "fuselage": FuselageParams,
    "rotor": RotorParams,
    "duct": DuctParams,
    "vane": VaneParams,
    "mixer": MixerParams,
    "arm": ArmParams,
    "joint": JointParams,
    "sensor": SensorParams,
    "env": EnvParams,
}


@_pytree
class Params:
    """The whole parameter set. Build it with :func:`load_params` or :func:`default_params`."""

    vehicle: VehicleParams
    fuselage: FuselageParams
    rotor: RotorParams
    duct: DuctParams
    vane: VaneParams
    mixer: MixerParams
    arm: ArmParams
    joint: JointParams
    sensor: SensorParams
    env: EnvParams

    def replace(self, **overrides: Any) -> Params:
        """Return a validated copy with dotted overrides, e.g. ``replace(**{"duct.k_t": 0.4})``.

        Angles given under ``*_deg`` names are converted to radians.
        """
        raw = to_dict(self)
        for key, value in overrides.items():
            group, _, name = key.partition(".")
            if group not in raw or not name:
                raise ParameterError(f"unknown parameter '{key}': expected 'group.field' with "
                                     f"group in {sorted(raw)}")
            raw[group][name] = value
        return from_dict(raw)


# ----------------------------------------------------------------------------------------
# loading and validation


def _convert(group: str, cls: type, table: Mapping[str, Any]) -> dict[str, Any]:
    specs = {f.name: f for f in fields(cls)}
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = key[:-4] if key.endswith("_deg") else key
        spec = specs.get(name)
        if spec is None:
            hint = difflib.get_close_matches(name, list(specs), n=3)
            raise ParameterError(
                f"unknown parameter '{group}.{key}'" + (f" (did you mean {hint}?)" if hint else "")
                + f"; allowed: {sorted(_allowed_keys(cls))}")
        is_deg = spec.metadata.get("deg", False)
        if is_deg != key.endswith("_deg"):
            want = f"{name}_deg" if is_deg else name
            unit = "deg" if is_deg else spec.metadata["unit"]
            raise ParameterError(f"'{group}.{key}': wrong unit, give it as '{group}.{want}' in "
                                 f"{unit}")
        if name in out:
            raise ParameterError(f"'{group}.{name}' given twice")
        if spec.metadata.get("static"):
            if spec.type in ("int", int) and (isinstance(value, bool) or not isinstance(value,
                                                                                      int)):
                raise ParameterError(f"'{group}.{key}' = {value!r} must be an integer")
            out[name] = value
            continue
        if isinstance(value, str | bool) or (isinstance(value, list) and any(
                isinstance(v, str | bool) for v in np.ravel(np.asarray(value, dtype=object)))):
            raise ParameterError(f"'{group}.{key}' = {value!r} is not numeric")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"'{group}.{key}' = {value!r} is not numeric") from exc
        if is_deg:
            arr = np.deg2rad(arr)
        out[name] = float(arr) if arr.ndim == 0 else arr
    missing = set(specs) - set(out)
    if missing:
        raise ParameterError(f"missing parameters in [{group}]: {sorted(missing)}")
    return out


def _allowed_keys(cls: type) -> list[str]:
    return [f.name + ("_deg" if f.metadata.get("deg") else "") for f in fields(cls)]


def _check_field(group: str, spec: dataclasses.Field, value: Any) -> None:
    md = spec.metadata
    name = f"{group}.{spec.name}"
    if md.get("static"):
        return
    arr = np.asarray(value, dtype=float)
    if arr.shape != tuple(md["shape"]):
        raise ParameterError(f"'{name}' has shape {arr.shape}, expected {tuple(md['shape'])}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"'{name}' is not finite: {value!r}")
    lo, hi, lo_open = md["lo"], md["hi"], md["lo_open"]
    bad = (arr <= lo) | (arr > hi) if lo_open else (arr < lo) | (arr > hi)
    if np.any(bad):
        scale, unit = (180 / math.pi, "deg") if md["deg"] else (1.0, md["unit"])
        where = "" if arr.ndim == 0 else f"{list(map(int, np.argwhere(bad)[0]))}"
        got = float(arr[tuple(np.argwhere(bad)[0])]) if arr.ndim else float(arr)
        br = "(" if lo_open else "["
        raise ParameterError(f"'{name}{where}' = {got * scale:g} {unit} is out of range: allowed "
                             f"{br}{lo * scale:g}, {hi * scale:g}] {unit}")


def _check_inertia(name: str, inertia: np.ndarray) -> None:
    J = np.asarray(inertia, dtype=float)
    if not np.allclose(J, J.T, atol=1e-12):
        raise ParameterError(f"'{name}' is not symmetric")
    ev = np.linalg.eigvalsh(J)
    if ev[0] <= 0:
        raise ParameterError(f"'{name}' is not positive definite (eigenvalues {ev} kg m^2)")
    a, b, c = ev
    if a + b < c * (1 - 1e-9):
        raise ParameterError(f"'{name}' violates the triangle inequality of principal moments: "
                             f"{a:g} + {b:g} < {c:g} kg m^2 (no rigid body has this inertia)")


def validate(p: Params) -> Params:
    """Check every field's range and the cross-field physical constraints; return ``p``."""
    for gname, cls in _GROUPS.items():
        group = getattr(p, gname)
        for spec in fields(cls):
            _check_field(gname, spec, getattr(group, spec.name))
    _check_inertia("vehicle.inertia", p.vehicle.inertia)
    for i in range(3):
        _check_inertia(f"arm.link_inertia[{i}]", p.arm.link_inertia[i])
    for i in range(3):
        if p.arm.q_min[i] >= p.arm.q_max[i]:
            raise ParameterError(
                f"arm joint {i + 1} limits reversed: q_min = {math.degrees(p.arm.q_min[i]):g} deg "
                f">= q_max = {math.degrees(p.arm.q_max[i]):g} deg")
        if not p.arm.q_min[i] <= p.arm.q0[i] <= p.arm.q_max[i]:
            raise ParameterError(
                f"arm.q0[{i}] = {math.degrees(p.arm.q0[i]):g} deg outside its limits "
                f"[{math.degrees(p.arm.q_min[i]):g}, {math.degrees(p.arm.q_max[i]):g}] deg")
    if p.duct.radius <= 0:
        raise ParameterError("duct.tip_clearance must be smaller than duct.diameter/2")
    if p.duct.hub_moment_axes not in ("rigid", "paper"):
        raise ParameterError(f"duct.hub_moment_axes = {p.duct.hub_moment_axes!r}: allowed "
                             "'rigid' or 'paper'")
    if p.duct.momentum_model not in ("consistent", "paper"):
        raise ParameterError(f"duct.momentum_model = {p.duct.momentum_model!r}: allowed "
                             "'consistent' or 'paper'")
    if not isinstance(p.rotor.n_blades, int) or not isinstance(p.vane.count, int):
        raise ParameterError("rotor.n_blades and vane.count must be integers")
    if not 1 <= p.rotor.n_blades <= 12:
        raise ParameterError(f"rotor.n_blades = {p.rotor.n_blades}: allowed 1..12")
    if not 1 <= p.vane.count <= 8:
        raise ParameterError(f"vane.count = {p.vane.count}: allowed 1..8")
    if p.mixer.omega_min >= p.mixer.omega_max:
        raise ParameterError("mixer.omega_min must be below mixer.omega_max")
    return p


def from_dict(raw: Mapping[str, Mapping[str, Any]]) -> Params:
    """Build and validate a :class:`Params` from nested tables (TOML layout)."""
    unknown = set(raw) - set(_GROUPS)
    if unknown:
        raise ParameterError(f"unknown parameter group(s) {sorted(unknown)}; allowed: "
                             f"{sorted(_GROUPS)}")
    missing = set(_GROUPS) - set(raw)
    if missing:
        raise ParameterError(f"missing parameter group(s) {sorted(missing)}")
    for g in _GROUPS:
        if not isinstance(raw[g], Mapping):
            raise ParameterError(f"[{g}] must be a table of parameters (e.g. [{g}] with "
                                 f"'name = value' lines); got {type(raw[g]).__name__} "
                                 f"{raw[g]!r:.60}")
    groups = {g: cls(**_convert(g, cls, raw[g])) for g, cls in _GROUPS.items()}
    return validate(Params(**groups))


def to_dict(p: Params) -> dict[str, dict[str, Any]]:
    """Nested dict of the parameter set, angles in degrees under ``*_deg`` keys."""
    out: dict[str, dict[str, Any]] = {}
    for gname, cls in _GROUPS.items():
        group = getattr(p, gname)
        tab: dict[str, Any] = {}
        for spec in fields(cls):
            v = getattr(group, spec.name)
            if spec.metadata.get("deg"):
                tab[spec.name + "_deg"] = np.rad2deg(np.asarray(v, dtype=float)).tolist()
            elif spec.metadata.get("static"):
                tab[spec.name] = v
            else:
                tab[spec.name] = np.asarray(v, dtype=float).tolist()
        out[gname] = tab
    return out


def _deep_merge(base: dict[str, Any], upd: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for k, v in upd.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            # a degree/radian key replaces its twin
            for kk, vv in v.items():
                twin = kk[:-4] if kk.endswith("_deg") else kk + "_deg"
                out[k].pop(twin, None)
                out[k][kk] = vv
        else:
            out[k] = v
    return out


def _read_toml(path: str | Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ParameterError(f"parameter file not found: {path}") from exc
    except IsADirectoryError as exc:
        raise ParameterError(f"parameter file {path} is a directory; give a TOML file") from exc
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not a text file (TOML must be UTF-8): {exc.reason} at "
                             f"byte {exc.start}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ParameterError(f"parameter file {path}: cannot be read: "
                             f"{exc.strerror or exc}") from exc


def _default_raw() -> dict[str, Any]:
    text = resources.files("tandemarm").joinpath("data/paper.toml").read_bytes()
    return tomllib.loads(text.decode())


def load_params(path: str | Path | None = None, **overrides: Any) -> Params:
    """Load a parameter set.

    Parameters
    ----------
    path
        TOML file. Its tables are merged over the defaults (``data/paper.toml``), so a file
        may give only the fields it changes. ``None`` loads the defaults.
    **overrides
        Dotted field overrides applied last, e.g. ``load_params(**{"duct.k_t": 0.4})``.

    Raises
    ------
    ParameterError
        Unknown key, wrong unit suffix, a value out of range, or an impossible combination.
    """
    raw = _default_raw()
    if path is not None:
        raw = _deep_merge(raw, _read_toml(path))
    p = from_dict(raw)
    return p.replace(**overrides) if overrides else p


def default_params() -> Params:
    """The paper's vehicle with the documented choices for what the paper leaves open."""
    return load_params()
