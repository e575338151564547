"""``tandemarm audit``: every figure of the printed-model checks, computed.

Three parts, each a pure function returning plain data (the CLI renders them):

* :func:`printed_controller_checks` — eq. (19) and (28) as printed and in the two candidate
  corrections of K_f: open-loop eigenvalues, the eigenvalues and spectral abscissa of the
  inner closed loop A_ad = A − B(K_b + K_f C) under the control law (24), DC tracking of r_b,
  and loop-at-a-time / disk margins at the plant input;
* :func:`calibrate.compare_with_published` — our hover Jacobian next to eq. (19);
* :func:`calibrate.calibrate` — the grey-box fit of the open parameters;
* :func:`roll_authority` — the vanes' roll moment against deflection and side wind, and the
  arm's static roll moment over Table 2's joint ranges (docs/paper-audit.md C6);
* :func:`steady_wind_limits` — the largest steady side and head wind the vehicle can hover
  in with its vanes unstalled (docs/wbc.md, scenario 3.3);
* :func:`push_limits` — the largest steady force on the gripper it can hold in scenario 4's
  posture, for the nominal vehicle and the model errors that change the vanes' window.

docs/paper-audit.md is kept by hand; every number it quotes under "tandemarm audit" is
recomputed here.
"""

from __future__ import annotations

import itertools
import math

import control
import jax
import jax.numpy as jnp
import numpy as np

from tandemarm import published
from tandemarm.control import allocation as al
from tandemarm.control.analysis import hinf_norm, loop_margins, spectral_abscissa
from tandemarm.control.arm import inverse_kinematics
from tandemarm.control.governor import static_moment, trim_roll_moment
from tandemarm.control.wbc import WbcGains
from tandemarm.env.wind import dryden_scales
from tandemarm.model import multibody as mb
from tandemarm.model.plant import Env, aero_wrench, mixer
from tandemarm.sim.scenarios import (
    EE_POINTS,
    GUST_ALTITUDE,
    JOINT_MARGIN_DEG,
    PUSH_FORCE,
    PUSHES,
    ee_path,
)
from tandemarm.sim.targets import CORNERS, corner_params
from tandemarm.trim import TrimError, hover_trim

__all__ = ["VARIANTS", "printed_controller_checks", "push_limits", "render_markdown",
           "roll_authority", "steady_wind_limits"]

VARIANTS = ("printed", "swap_columns_13", "swap_rows_13")


def _sorted(ev: np.ndarray) -> np.ndarray:
    return ev[np.lexsort((ev.imag, ev.real))]


def _variant_checks(variant: str) -> dict:
    A, B, C, Kb = published.A, published.B, published.C, published.KB
    Kf = published.kf_variant(variant)
    Kx = Kb + Kf @ C
    Acl = A - B @ Kx
    ev = _sorted(np.linalg.eigvals(Acl))
    sa = spectral_abscissa(Acl)
    out = {"variant": variant, "eigenvalues": ev, "spectral_abscissa": sa,
           "stable": bool(sa < 0)}
    if sa < 0:
        # DC gain r_b → y_b of the inner loop: C (−A_cl)⁻¹ B K_f (identity = exact tracking)
        out["dc_tracking"] = C @ np.linalg.solve(-Acl, B @ Kf)
        # and at 0.1 rad/s, above the near-integrator of the ψ feedback (see the report)
        out["tracking_0p1"] = np.abs(C @ np.linalg.solve(0.1j * np.eye(9) - Acl, B @ Kf))
        # the slowest mode sets the settling of the loop and the P of eq. (34)
        out["slowest_mode"] = ev[np.argmax(ev.real)]
        inner = published.inner_closed_loop(Kb, Kf)
        out["hinf_r_to_y"] = hinf_norm(inner[:4, :])[0]
    # loop broken at the plant input: L = (K_b + K_f C)(sI − A)⁻¹ B
    L = control.ss(A, B, Kx, np.zeros((4, 4)), inputs=list(published.INPUT_NAMES),
                   outputs=list(published.INPUT_NAMES))
    if sa < 0:
        m = loop_margins(L, names=list(published.INPUT_NAMES))
        out["margins"] = [{"channel": ch.name, "gm_upper_db": ch.gm_upper_db,
                           "gm_lower_db": ch.gm_lower_db, "pm_deg": ch.pm_deg,
                           "disk_alpha": ch.disk_alpha, "disk_gm_db": ch.disk_gm_db,
                           "disk_pm_deg": ch.disk_pm_deg,
                           "gain_crossovers_rad_s": ch.gain_crossover_freqs.tolist(),
                           "phase_crossovers_rad_s": ch.phase_crossover_freqs.tolist()}
                          for ch in m.channels]
    return out


def printed_controller_checks() -> dict:
    """Checks of the printed A, B (eq. 19) and K_b, K_f (eq. 28), for each K_f reading."""
    A = published.A
    return {
        "open_loop_eigenvalues": _sorted(np.linalg.eigvals(A)),
        "open_loop_spectral_abscissa": spectral_abscissa(A),
        "variants": [_variant_checks(v) for v in VARIANTS],
    }


def _c(z: complex) -> str:
    z = complex(z)
    return f"{z.real:+.4f}" if abs(z.imag) < 5e-5 else f"{z.real:+.4f}{z.imag:+.4f}j"


def roll_authority(params, *, grid: int = 41, samples: int = 20000, seed: int = 0) -> dict:
    """Roll authority against the arm's roll moment (docs/paper-audit.md C6), computed.

    * the vanes' roll moment (both ducts, the plant's vane model at the hover trim's exit
      flow) over the ±25° travel: its peak and where, at 14° and at the stop; the same with a
      lateral wind of 1.5 and 3 m/s (the most and the least over the travel and inside the
      unstalled window of the whole-body controller's allocation);
    * the arm's static roll moment about the vehicle CG (level, no payload and 0.1 kg) over a
      ``grid``³ grid of Table 2's joint ranges: its largest value and where;
    * the share of the joint range of scenario 2 (Table 2's ranges less 5°, sampled
      uniformly, ``samples`` points) whose static roll moment exceeds the vanes' peak and the
      whole-body controller's governor limit.
    """
    d = np.linspace(-25.0, 25.0, 2001)
    We, kappa = al._trim_exit_flow(params)
    curve = al.vane_moment_curve(params, d, We=We)
    k = int(np.argmax(curve))
    out = {"exit_flow_m_s": We, "peak_Nm": float(curve[k]), "peak_deg": float(-d[k]),
           "at_14_deg_Nm": float(al.vane_moment_curve(params, np.array([-14.0]), We=We)[0]),
           "at_stop_Nm": float(al.vane_moment_curve(params, np.array([-25.0]), We=We)[0]),
           "stall_deg": math.degrees(al.stall_angle(params)), "wind": []}
    # with a lateral wind: the roll moment of the whole aerodynamics (the ducts' momentum
    # drag at the inlet lip and the vanes in the deflected exit flow) over the travel
    tr = hover_trim(params)
    x = jnp.asarray(tr.x)
    ub0 = np.asarray(tr.ub, float)

    @jax.jit
    def mx_wind(delta_deg, vw):
        ub = jnp.asarray(ub0).at[1].set(-jnp.radians(delta_deg) / params.mixer.delta_rol)
        om, de = mixer(params, ub)
        return aero_wrench(params, x, om, de, Env(jnp.array([0.0, vw, 0.0]),
                                                  jnp.asarray(0.0))).wrench[3]

    a_lim = al.stall_angle(params) - math.radians(1.0)
    for vw in (0.0, 1.5, 3.0):
        c = np.asarray(jax.vmap(lambda dd, vw=vw: mx_wind(dd, vw))(jnp.asarray(d)))
        alpha_e = math.degrees(math.atan2(kappa * vw, We))
        inside = np.abs(d + alpha_e) <= math.degrees(a_lim)
        out["wind"].append({"wind_m_s": vw, "max_Nm": float(c.max()), "min_Nm": float(c.min()),
                            "at_zero_deflection_Nm": float(np.interp(0.0, d, c)),
                            "max_unstalled_Nm": float(c[inside].max()),
                            "min_unstalled_Nm": float(c[inside].min())})
    arm = params.arm
    lo, hi = np.asarray(arm.q_min, float), np.asarray(arm.q_max, float)
    axes = [np.linspace(lo[i], hi[i], grid) for i in range(3)]
    Q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    mom = jax.jit(jax.vmap(lambda q, m: static_moment(params, q, m)[0], in_axes=(0, None)))
    for pl in (0.0, 0.1):
        mx = np.abs(np.asarray(mom(jnp.asarray(Q), pl)))
        j = int(np.argmax(mx))
        out[f"arm_max_Nm_payload_{pl:g}"] = float(mx[j])
        out[f"arm_max_posture_deg_payload_{pl:g}"] = np.degrees(Q[j]).round(1).tolist()
    rng = np.random.default_rng(seed)
    m5 = math.radians(JOINT_MARGIN_DEG)
    S = rng.uniform(lo + m5, hi - m5, size=(samples, 3))
    ms = np.abs(np.asarray(mom(jnp.asarray(S), 0.0)))
    gov_lim = WbcGains().governor_margin * float(abs(al.vane_moment_curve(
        params, np.array([-math.degrees(a_lim)]), We=We)[0]))
    out["scenario2_range_beyond_peak"] = float(np.mean(ms > out["peak_Nm"]))
    out["scenario2_range_beyond_governor"] = float(np.mean(ms > gov_lim))
    # what the vanes must give at the posture's hover trim (the arm's weight at the roll
    # that balances the vanes' side force; the governor bounds this one)
    mt = np.abs(np.asarray(jax.jit(jax.vmap(
        lambda q: trim_roll_moment(params, q, 0.0)[0]))(jnp.asarray(S))))
    out["scenario2_range_trim_beyond_peak"] = float(np.mean(mt > out["peak_Nm"]))
    out["scenario2_range_trim_beyond_governor"] = float(np.mean(mt > gov_lim))
    out["trim_over_level_median"] = float(np.median(mt[ms > 0.1] / ms[ms > 0.1]))
    out["governor_limit_Nm"] = gov_lim
    out["steady_wind"] = steady_wind_limits(params)
    out["push"] = push_limits(params)
    return out


def _holds(params, q, window_deg: float, **trim_kw) -> tuple[bool, float, float]:
    """Whether the hover trim of posture ``q`` with ``trim_kw`` (``wind``, ``f_ee``) exists
    with every actuator within its limits and every vane inside ±``window_deg``; its roll and
    pitch [deg] (NaN when there is none)."""
    try:
        tr = hover_trim(params, q, **trim_kw)
    except TrimError:
        return False, math.nan, math.nan
    ok = (not tr.limits) and float(np.degrees(np.abs(tr.delta)).max()) <= window_deg
    return ok, math.degrees(tr.x[3]), math.degrees(tr.x[4])


def _bisect(holds, v_max: float, resolution: float) -> float:
    """The largest v in [0, v_max] with ``holds(v)`` (to ``resolution``; monotone)."""
    lo, hi = 0.0, v_max
    if holds(hi):
        return hi
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo


def push_limits(params, *, f_max: float = 6.0, resolution: float = 0.02,
                margin_deg: float = 1.0) -> dict:
    """The largest steady force [N] on the gripper the vehicle holds, in place, in scenario
    4's posture (the gripper at its first point, the joints held), for each of scenario 4's
    push directions: the hover trim with that force on the gripper
    (:func:`tandemarm.trim.hover_trim`, ``f_ee``) exists with every vane inside the unstalled
    window (``margin_deg`` below the lift peak) and every actuator within its limits;
    bisection to ``resolution`` over [0, ``f_max``].

    For the nominal vehicle and the four corners of mass ±10 % and k_duct ±20 % of the
    robustness check (:data:`tandemarm.sim.targets.CORNERS`): those two set the exit flow and
    so the vanes' moment; inertia and k_t do not enter a hover trim. With each, the vanes'
    roll moment at the window's edge (hover, arm at rest) [N m].
    """
    window = math.degrees(al.stall_angle(params)) - margin_deg
    q = inverse_kinematics(params.arm, np.asarray(EE_POINTS[0], float),
                           np.asarray(params.arm.q0, float))
    cases = [("nominal", {})] + [
        (f"mass {100 * sm * CORNERS['vehicle.mass']:+.0f} %, k_duct "
         f"{100 * sk * CORNERS['duct.k_duct']:+.0f} %",
         {"vehicle.mass": sm, "duct.k_duct": sk})
        for sm, sk in itertools.product((-1, 1), repeat=2)]
    rows = []
    for label, signs in cases:
        p = corner_params(params, signs)
        wm = al.wrench_model(p, hover_trim(p), stall_margin_deg=margin_deg)
        edge = al.window_edge_moment(p, wm)
        row = {"case": label, "signs": signs, "window_edge_Nm": edge, "limit_N": {}}
        for name, d in PUSHES:
            row["limit_N"][name] = _bisect(
                lambda f, d=d, p=p: _holds(p, q, window, f_ee=f * np.asarray(d, float))[0],
                f_max, resolution)
        rows.append(row)
    return {"window_deg": window, "posture_deg": np.degrees(q).round(1).tolist(),
            "gripper_b_m": list(EE_POINTS[0]), "force_N": PUSH_FORCE, "cases": rows}


def steady_wind_limits(params, *, v_max: float = 10.0, resolution: float = 0.05,
                       margin_deg: float = 1.0) -> dict:
    """The largest steady wind the vehicle can hover in, holding its place, at heading 0.

    For a wind towards +y, −y (side) and +x (head), the largest speed [m/s] at which the hover
    trim in that wind (:func:`tandemarm.trim.hover_trim` with ``wind``: tilt, rotors and vanes
    balancing the wind's force and moments) exists with every vane inside the unstalled
    window (``margin_deg`` below the polar's lift peak, as the whole-body controller's
    allocation) and every actuator within its limits; found by bisection to ``resolution``
    over [0, ``v_max``] (the sweep was monotone). Two postures: the rest posture (arm below)
    and the one of scenario 3.x's gripper path that holds the gripper farthest out to the
    side. With them, the light and moderate Dryden gusts of scenario 3.3: σ_v at the
    scenario's height and the share of time a Gaussian side gust (zero mean, σ_v) is beyond
    the posture's limit on either side.
    """
    window = math.degrees(al.stall_angle(params)) - margin_deg
    path, q_path = ee_path(params, 2500, 0.01)
    k = int(np.argmax(np.abs(path[:, 1])))
    postures = {"rest": np.asarray(params.arm.q0, float), "3.x gripper out": q_path[k, 0:3]}

    def holds(q, w) -> tuple[bool, float, float]:
        return _holds(params, q, window, wind=w)

    rows = []
    for name, q in postures.items():
        row = {"posture": name, "q_deg": np.degrees(q).round(1).tolist(),
               "gripper_y_m": float(mb.end_effector(params.arm, q)[1])}
        for label, axis, sign in (("side_pos", 1, 1.0), ("side_neg", 1, -1.0),
                                  ("head", 0, 1.0)):
            def wind(v, axis=axis, sign=sign):
                w = np.zeros(3)
                w[axis] = sign * v
                return w
            lo = _bisect(lambda v, q=q, wind=wind: holds(q, wind(v))[0], v_max, resolution)
            _, phi, theta = holds(q, wind(lo))
            row[label] = {"wind_m_s": lo, "roll_deg": phi, "pitch_deg": theta,
                          "at_search_bound": lo >= v_max}
        rows.append(row)
    gusts = {}
    for sev in ("light", "moderate"):
        sigma, _ = dryden_scales(sev, GUST_ALTITUDE)
        sv = float(sigma[1])
        gusts[sev] = {"sigma_v_m_s": sv, "share_beyond": {
            r["posture"]: sum(0.5 * math.erfc(r[side]["wind_m_s"] / (sv * math.sqrt(2.0)))
                              for side in ("side_pos", "side_neg")) for r in rows}}
    return {"window_deg": window, "postures": rows, "gusts": gusts,
            "gust_altitude_m": GUST_ALTITUDE}


def _render_authority(a: dict) -> list[str]:
    L = ["## Roll authority against the arm (docs/paper-audit.md C6)", "",
         f"Vanes, both ducts, hover exit flow {a['exit_flow_m_s']:.2f} m/s: roll moment peak "
         f"{a['peak_Nm']:.3f} N m at {a['peak_deg']:.2f}° of deflection (the polar's lift peak "
         f"is at {a['stall_deg']:.2f}° angle of attack), {a['at_14_deg_Nm']:.3f} N m at 14°, "
         f"{a['at_stop_Nm']:.3f} N m at the 25° stop.", "",
         "With a lateral wind (towards +y, the vehicle holding its place): the roll moment of "
         "the whole aerodynamics (the ducts' momentum drag at the inlet lip and the vanes in "
         "the exit flow the wind deflects) over the vanes' travel and inside the whole-body "
         "controller's unstalled window:", "",
         "| lateral wind (m/s) | at zero deflection (N m) | most / least over the travel (N m) "
         "| most / least unstalled (N m) |", "|---|---|---|---|"]
    for w in a["wind"]:
        L.append(f"| {w['wind_m_s']:g} | {w['at_zero_deflection_Nm']:+.3f} | "
                 f"{w['max_Nm']:+.3f} / {w['min_Nm']:+.3f} | "
                 f"{w['max_unstalled_Nm']:+.3f} / {w['min_unstalled_Nm']:+.3f} |")
    L += ["", f"Arm, static roll moment about the vehicle CG over Table 2's ranges: at most "
          f"{a['arm_max_Nm_payload_0']:.3f} N m (posture {a['arm_max_posture_deg_payload_0']} "
          f"deg), {a['arm_max_Nm_payload_0.1']:.3f} N m with 0.1 kg in the gripper.", "",
          f"Scenario 2's range (Table 2 less 5°, uniform): "
          f"{100 * a['scenario2_range_beyond_peak']:.1f} % of it needs more static roll "
          f"moment than the vanes' peak; {100 * a['scenario2_range_beyond_governor']:.1f} % "
          f"more than the whole-body controller's governor limit "
          f"({a['governor_limit_Nm']:.3f} N m).", ""]
    if "scenario2_range_trim_beyond_peak" in a:
        L += [f"At the posture's hover trim the vanes must give more than the level moment "
              f"(their side force is balanced by rolling, and the arm's weight then adds; "
              f"median {a['trim_over_level_median']:.2f}× over that range): "
              f"{100 * a['scenario2_range_trim_beyond_peak']:.1f} % of scenario 2's range "
              f"needs more than the vanes' peak, "
              f"{100 * a['scenario2_range_trim_beyond_governor']:.1f} % more than the "
              "governor limit (the governor bounds this moment).", ""]
    if "steady_wind" in a:
        sw = a["steady_wind"]
        L += ["Largest steady wind the vehicle hovers in, holding its place at heading 0, "
              f"with every vane inside the unstalled window (±{sw['window_deg']:.2f}°) and "
              "every actuator within its limits (hover trim in the wind, bisection):", "",
              "| posture | gripper y (m) | side wind +y (m/s, roll) | side wind −y | "
              "head wind +x (m/s, pitch) |", "|---|---|---|---|---|"]
        for r in sw["postures"]:
            h = r["head"]
            head = (f"≥ {h['wind_m_s']:.2f}" if h["at_search_bound"]
                    else f"{h['wind_m_s']:.2f}")
            L.append(f"| {r['posture']} {r['q_deg']}° | {r['gripper_y_m']:.3f} | "
                     f"{r['side_pos']['wind_m_s']:.2f} ({r['side_pos']['roll_deg']:+.1f}°) | "
                     f"{r['side_neg']['wind_m_s']:.2f} ({r['side_neg']['roll_deg']:+.1f}°) | "
                     f"{head} ({h['pitch_deg']:+.1f}°) |")
        L.append("")
        for sev, g in sw["gusts"].items():
            share = ", ".join(f"{100 * v:.0f} % ({k})" for k, v in g["share_beyond"].items())
            L.append(f"Dryden {sev} at {sw['gust_altitude_m']:g} m: σ_v = "
                     f"{g['sigma_v_m_s']:.2f} m/s; a Gaussian side gust is beyond the limits "
                     f"{share} of the time.")
        L.append("")
    if "push" in a:
        pu = a["push"]
        names = list(pu["cases"][0]["limit_N"])
        L += [f"Largest steady force on the gripper the vehicle holds in place, in scenario "
              f"4's posture ({pu['posture_deg']}°, gripper at {pu['gripper_b_m']} m in Σb), "
              f"with every vane inside the unstalled window (±{pu['window_deg']:.2f}°) and "
              f"every actuator within its limits (hover trim with the force, bisection); "
              f"scenario 4 pushes with {pu['force_N']:g} N. The mass and k_duct errors of "
              "the robustness corners change the vanes' window (inertia and k_t do not enter "
              "a hover trim):", "",
              "| vehicle | vanes' roll moment at the window's edge (N m) | "
              + " | ".join(f"{n} (N)" for n in names) + " |",
              "|---|---|" + "---|" * len(names)]
        for r in pu["cases"]:
            L.append(f"| {r['case']} | {r['window_edge_Nm']:.3f} | "
                     + " | ".join(f"{r['limit_N'][n]:.2f}" for n in names) + " |")
        L.append("")
    return L


def render_markdown(checks: dict, comparison: dict | None = None,
                    calibration=None, authority: dict | None = None) -> str:
    """A readable report of the audit figures (Markdown)."""
    L = ["# tandemarm audit", "",
         "Computed by `tandemarm audit`; docs/paper-audit.md explains each finding.", "",
         "## Printed model and controller (eqs 19, 24, 28)", "",
         "Open-loop eigenvalues of A (eq. 19): "
         + ", ".join(_c(e) for e in checks["open_loop_eigenvalues"]), ""]
    for v in checks["variants"]:
        L.append(f"### K_f reading: `{v['variant']}`")
        L.append("")
        L.append("- eigenvalues of A_ad = A − B(K_b + K_f C): "
                 + ", ".join(_c(e) for e in v["eigenvalues"]))
        L.append(f"- spectral abscissa {v['spectral_abscissa']:+.6g} 1/s: "
                 + ("Hurwitz" if v["stable"] else "**not Hurwitz: the printed loop is "
                                                   "unstable**"))
        if v["stable"]:
            dc = np.asarray(v["dc_tracking"])
            L.append(f"- DC tracking r_b → y_b (identity is exact tracking): diagonal "
                     f"{np.round(np.diag(dc), 4).tolist()}, largest off-diagonal "
                     f"{np.abs(dc - np.diag(np.diag(dc))).max():.4f}")
            t01 = np.asarray(v["tracking_0p1"])
            L.append(f"- |r_b → y_b| at 0.1 rad/s: diagonal {np.round(np.diag(t01), 4).tolist()}, "
                     f"largest off-diagonal {np.abs(t01 - np.diag(np.diag(t01))).max():.4f} (the "
                     "yaw-rate loop has a near-integrator from the tiny ψ gains of K_b, so its "
                     "DC gain is 0 and the DC off-diagonals are large)")
            L.append(f"- slowest mode {_c(v['slowest_mode'])} 1/s; "
                     f"‖T_r→y‖∞ = {v['hinf_r_to_y']:.4f}")
            L.append("")
            L.append("| channel | GM up [dB] | GM down [dB] | PM [deg] | disk α | disk GM [dB] "
                     "| disk PM [deg] |")
            L.append("|---|---|---|---|---|---|---|")
            for m in v["margins"]:
                L.append(f"| {m['channel']} | {m['gm_upper_db']:.2f} | {m['gm_lower_db']:.2f} "
                         f"| {m['pm_deg']:.1f} | {m['disk_alpha']:.3f} | {m['disk_gm_db']:.2f} "
                         f"| {m['disk_pm_deg']:.1f} |")
        L.append("")
    if comparison is not None:
        L += ["## Our hover Jacobian against eq. (19)", "",
              "| entry | ours | eq. (19) |", "|---|---|---|"]
        names = comparison["states"]
        for i, r in enumerate(names):
            for j, c in enumerate(names):
                a, b = comparison["A_model"][i, j], comparison["A_paper"][i, j]
                if abs(a) > 1e-6 or abs(b) > 1e-6:
                    L.append(f"| A({r}, {c}) | {a:+.4f} | {b:+.4f} |")
        for i, r in enumerate(names):
            for j, c in enumerate(comparison["inputs"]):
                a, b = comparison["B_model"][i, j], comparison["B_paper"][i, j]
                if abs(a) > 1e-6 or abs(b) > 1e-6:
                    L.append(f"| B({r}, {c}) | {a:+.4f} | {b:+.4f} |")
        L += ["", "Eigenvalues, ours: " + ", ".join(_c(e) for e in _sorted(
            comparison["eig_model"])), "",
              "Eigenvalues, eq. (19): " + ", ".join(_c(e) for e in _sorted(
                  comparison["eig_paper"])), ""]
    if calibration is not None:
        cr = calibration
        L += ["## Grey-box calibration to eq. (19)", "",
              f"{cr.evaluations} model evaluations (trim + linearisation each), "
              f"{cr.seconds:.1f} s; cost ½Σ(relative residual)² {cr.cost_initial:.4g} → "
              f"{cr.cost_fitted:.4g}.", "",
              "| parameter | initial | fitted | bounds |", "|---|---|---|---|"]
        for n, a, b, lo, hi in zip(cr.names, cr.initial, cr.fitted, *cr.bounds, strict=True):
            flag = " (at bound)" if n in cr.at_bound else ""
            L.append(f"| {n} | {a:.4g} | {b:.4g}{flag} | [{lo:.4g}, {hi:.4g}] |")
        L += ["", "| target | eq. (19) | initial model | fitted model |", "|---|---|---|---|"]
        for n, p, a, b in zip(cr.targets, cr.paper, cr.model_initial, cr.model_fitted,
                              strict=True):
            L.append(f"| {n} | {p:+.4f} | {a:+.4f} | {b:+.4f} |")
        L.append("")
    if authority is not None:
        L += _render_authority(authority)
    return "\n".join(L)
