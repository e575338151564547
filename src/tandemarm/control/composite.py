"""The composite controller of the vehicle (paper Fig. 11, 12, 15), designed as one object.

Pure NumPy/SciPy (a design-time tool): it gathers what the closed-loop simulation
(:mod:`tandemarm.sim.closed_loop`) needs,

* the hover trim of the nonlinear plant (operating point of every linear loop);
* the inner static H∞ loop ``Δu_b = K_f (r − C x_b) − K_b x_b`` (eq. 24);
* the outer PD on x, y, z, ψ (eq. 28, derivative on the measurement, filter ``tau_d``);
* the L1 adaptive auxiliary loop (eqs. 29–56) on the inner loop it wraps, sampled at the
  controller's sample time;

for one of two readings of the gains (``gains``):

``"ours"`` (default, the physically consistent one)
    ``K_b, K_f`` synthesized (:func:`tandemarm.control.hinf.synthesize`, weights of
    :func:`~tandemarm.control.hinf.default_weights`) on OUR hover Jacobian of the nonlinear
    plant at the initial posture, the PD tuned on that loop (:func:`~tandemarm.control.pd.
    tune_pd`) and the L1 loop designed on it. The controller matches the plant it flies.
``"paper"``
    The printed gains of eq. (28) (``K_f`` with columns 1 and 3 swapped, the reading that
    makes the printed inner loop stable, audit M2), the printed PD gains, and the L1 loop
    designed on the printed model of eq. (19). They were designed for a plant that ours does
    not reproduce (audit: Z_w, L_v), so this is "the paper's controller on our vehicle".

The L1 filter (``l1_extra_order``): eq. (56)'s C(s) = 25/(s² + 6 s + 25) has relative degree
2, so C(s)F1(s) is biproper (a direct feedthrough of f̂ and, through F1's polynomial part, of
its derivatives) and C(s)H1⁻¹ improper (audit, L1 findings). On the nonlinear plant that
loop loses control in scenario 2 (attitude beyond 90° within seconds, actuators saturated
85 % of the time), whatever Γ (100 or 1000). One extra pole at the filter's ω_n
(``l1_extra_order = 1``, relative degree 3) makes C(s)F1(s) strictly proper and the loop
stable; it is the default, and ``l1_extra_order = 0`` gives the paper's filter. The pole sits
at 4 ω_n = 20 rad/s (``l1_extra_pole``): at ω_n the extra lag in the reference path
C(s)K_g r_b, inside the outer PD loop that was tuned without it, gave 32–42 % overshoot in the
scenario-1 steps; at 20 rad/s 21–28 % (docs/simulation.md).

The design takes ~15 s (10 H∞ starts); :func:`design_composite` caches it on disk (a JSON
file keyed by a hash of the parameter set and the options) under
``$TANDEMARM_CACHE/../designs`` (default ``~/.cache/tandemarm/designs``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm import blas
from tandemarm import published as pub
from tandemarm.files import dumps, jsonable, write_text
from tandemarm.linearize import linearize_hover
from tandemarm.params import load_params, to_dict
from tandemarm.xla import cache_dir

__all__ = ["GAINS", "CompositeDesign", "design_cache_dir", "design_composite",
           "l1_reference_filter", "placeholder_design", "retune_for_l1", "store_design"]

GAINS = ("ours", "paper")
L1_GAMMA = 1000.0  # adaptive gain Γ, eq. (56)
L1_EXTRA_ORDER = 1  # extra pole of C(s) beyond eq. (56)'s second-order filter (module docstring)
L1_EXTRA_POLE = 20.0  # rad/s, where that pole sits: 4 ω_n, less lag than at ω_n (docstring)
_VERSION = 2  # bump when the design procedure changes (invalidates the cache)


@dataclass(frozen=True)
class CompositeDesign:
    """Everything the composite controller needs, as plain arrays (JSON round trip).

    Units: SI; ``u_b`` normalized (eq. 16); x_b = [u v w p q r φ θ ψ].
    """

    gains: str
    ts: float  # s, controller sample time
    A: np.ndarray  # (9, 9) linear model the gains were designed on
    B: np.ndarray  # (9, 4)
    C: np.ndarray  # (4, 9) y_b = [u v w r]
    Kb: np.ndarray  # (4, 9)
    Kf: np.ndarray  # (4, 4)
    kp: np.ndarray  # (4,) outer PD [1/s] (x, y, z, ψ)
    kd: np.ndarray  # (4,) [-]
    tau_d: float  # s, derivative filter
    x_trim: np.ndarray  # (18,) hover trim of the nonlinear plant
    ub_trim: np.ndarray  # (4,)
    l1: dict[str, Any]  # discretized L1 matrices (tandemarm.control.l1.L1Params fields)
    info: dict[str, Any] = field(default_factory=dict)  # γ, margins, PD step figures, ...

    def to_json(self) -> str:
        """Serialize (arrays as nested lists; :mod:`tandemarm.files`' conventions)."""
        d = asdict(self)
        return dumps(d, indent=1)

    @classmethod
    def from_json(cls, text: str) -> CompositeDesign:
        """Inverse of :meth:`to_json`."""
        d = json.loads(text)
        for k in ("A", "B", "C", "Kb", "Kf", "kp", "kd", "x_trim", "ub_trim"):
            d[k] = np.asarray(d[k], dtype=float)
        return cls(**d)

    def l1_params(self):
        """The sampled L1 loop as :class:`tandemarm.control.l1.L1Params` (NumPy arrays: JAX
        takes them as they are where they are traced; ``jnp.asarray`` would compile one small
        program per shape, eagerly)."""
        from tandemarm.control.l1 import L1Params  # lazy (heavy): python-control

        l1 = self.l1
        arrays = {k: np.asarray(l1[k], dtype=float)
                  for k in ("E", "Phi", "PhiB", "G", "theta_max", "eps", "Az", "Bz", "Cz",
                            "Dz", "Ts", "gamma")}
        return L1Params(**arrays, keep=tuple(int(i) for i in l1["keep"]), law=l1["law"],
                        posterior=bool(l1["posterior"]), project=bool(l1["project"]))


def design_cache_dir() -> Path:
    """Directory of cached designs (next to the JAX compilation cache)."""
    return cache_dir().parent / "designs"


def store_design(path: Path, text: str) -> None:
    """Write a design's JSON to the cache atomically (a temporary file of this process,
    renamed into place: two processes designing the same controller cannot tear it); a
    cache that cannot be written is skipped (the design is returned all the same)."""
    try:
        write_text(path, text)
    except OSError:
        pass


def _key(params, gains: str, ts: float, n_starts: int, seed: int, extra: dict) -> str:
    # the BLAS kernels too: the synthesis amplifies their rounding (tandemarm.blas)
    blob = json.dumps({"p": jsonable(to_dict(params)), "g": gains, "ts": ts, "n": n_starts,
                       "s": seed, "v": _VERSION, "x": extra, "blas": blas.kernel()},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def design_inner(A: np.ndarray | None = None, B: np.ndarray | None = None, weights=None, *,
                 n_starts: int = 10, seed: int = 0, **kwargs):
    """The paper's inner-loop recipe, its one owner: structured static H∞ (eqs 21–27,
    :func:`tandemarm.control.hinf.synthesize`) on the plant (A, B) with the printed C, ψ left
    to the outer PD loop (``outer_states=("psi",)``: the hinf module docstring, audit M4)
    and the paper's disturbance input ``B_f``. Default plant: eq. (19) as printed.

    Parameters
    ----------
    A, B : (9, 9), (9, 4) arrays, optional
        Hover model x_b = [u v w p q r φ θ ψ], u_b normalised (SI units); default eq. (19).
    weights : tandemarm.control.hinf.Weights, optional
        Default ``default_weights``.
    n_starts, seed : int
        Optimiser starts and their seed.
    **kwargs
        Passed to ``synthesize`` (e.g. ``max_iter``).

    Returns
    -------
    tandemarm.control.hinf.HinfResult
    """
    # lazy (heavy): python-control
    from tandemarm.control.hinf import paper_disturbance_matrix, synthesize

    A = pub.A if A is None else A
    B = pub.B if B is None else B
    kwargs.setdefault("outer_states", ("psi",))
    kwargs.setdefault("Bf", paper_disturbance_matrix())
    return synthesize(A, B, pub.C, weights, n_starts=n_starts, seed=seed,
                      state_names=pub.STATE_NAMES, **kwargs)


def design_composite(params=None, gains: str = "ours", *, ts: float | None = None,
                     n_starts: int = 10, seed: int = 0, l1_gamma: float = L1_GAMMA,
                     l1_extra_order: int = L1_EXTRA_ORDER,
                     l1_extra_pole: float = L1_EXTRA_POLE, cache: bool = True,
                     progress=None, hinf=None, outer=None) -> CompositeDesign:
    """Design (or load from the cache) the composite controller (module docstring).

    Parameters
    ----------
    params : tandemarm.Params, optional
        Default ``load_params()``.
    gains : {"ours", "paper"}
        Which reading of the gains (module docstring).
    ts : float, optional
        Controller sample time [s]; default ``params.sensor.sample_time``.
    n_starts, seed : int
        H∞ optimizer starts and seed (``gains="ours"``).
    l1_gamma : float
        Adaptive gain Γ (eq. 56: 1000).
    l1_extra_order : int
        Extra first-order poles of the L1 filter C(s) beyond the paper's second order
        (:func:`tandemarm.control.l1.lowpass_filter`); 0 is eq. (56)'s filter.
    l1_extra_pole : float
        Location [rad/s] of the extra poles.
    cache : bool
        Read and write the on-disk cache.
    progress : callable(str), optional
        Receives one line per design stage.
    hinf, outer : HinfResult, OuterLoop, optional
        An H∞ synthesis and PD tuning already run with these ``n_starts, seed`` on our
        Jacobian (``tandemarm design --model ours`` passes them; the result is cached).

    Returns
    -------
    CompositeDesign
    """
    if gains not in GAINS:
        raise ValueError(f"gains = {gains!r}: allowed {GAINS}")
    params = load_params() if params is None else params
    ts = float(params.sensor.sample_time if ts is None else ts)
    if not 0 < ts <= 0.1:
        raise ValueError(f"ts = {ts} s: allowed (0, 0.1]")
    say = progress or (lambda s: None)
    extra = {"l1_gamma": float(l1_gamma), "l1_extra_order": int(l1_extra_order),
             "l1_extra_pole": float(l1_extra_pole)}
    path = design_cache_dir() / f"{gains}-{_key(params, gains, ts, n_starts, seed, extra)}.json"
    if cache and path.exists():
        try:
            return CompositeDesign.from_json(path.read_text())
        except (ValueError, KeyError, TypeError):
            pass  # stale or corrupt: redesign
    # lazy, after the cache: python-control costs 1.5-3 s of a CLI start that loads its design
    from tandemarm.control.pd import TAU_D, tune_pd

    say("hover trim and linearization of the nonlinear plant")
    lin = linearize_hover(params)
    info: dict[str, Any] = {}
    if gains == "ours":
        A, B = lin.A, lin.B
        if hinf is None:
            say(f"structured H-inf synthesis on our hover Jacobian ({n_starts} starts)")
            hinf = design_inner(A, B, n_starts=n_starts, seed=seed)
        res = hinf
        Kb, Kf = res.Kb, res.Kf
        info.update(gamma=res.gamma, gamma_full_order=res.gamma_full,
                    constraints_met=res.constraints_met)
        if outer is None:
            say("outer PD tuning (ITAE, overshoot and effort bounds)")
            outer = tune_pd(A, B, pub.C, Kb, Kf)
        kp, kd, tau_d = outer.kp, outer.kd, outer.tau_d
        info["pd_step"] = {a: asdict(m) for a, m in outer.metrics.items()}
    else:
        A, B = np.asarray(pub.A), np.asarray(pub.B)
        Kb, Kf = np.asarray(pub.KB), pub.kf_variant("swap_columns_13")
        kp, kd, tau_d = np.asarray(pub.PD_KP), np.asarray(pub.PD_KD), TAU_D
    say("L1 adaptive loop (eqs 29-56) on the inner loop")
    info["trim_limits"] = list(lin.trim.limits)
    des = _assemble(params, gains, ts, A, B, Kb, Kf, kp, kd, tau_d, np.asarray(lin.trim.x, float),
                    np.asarray(lin.trim.ub, float), info, l1_gamma, l1_extra_order,
                    l1_extra_pole)
    if cache:
        store_design(path, des.to_json())
    return des


def _assemble(params, gains, ts, A, B, Kb, Kf, kp, kd, tau_d, x_trim, ub_trim, info,
              l1_gamma, l1_extra_order, l1_extra_pole) -> CompositeDesign:
    """The L1 loop on the inner loop ``A, B, K_b, K_f`` and the design object."""
    from tandemarm.control import l1  # lazy (heavy): python-control

    # The L1 loop's nominal model has eq. (19)'s structure in the u, v rows: u̇, v̇ depend on
    # u, v, w and the attitude only, not on the rates or on u_b directly. Our plant has such
    # terms (the vanes' side force B(v, u_rol) ≈ −1.37 m/s², B(u, u_pit) ≈ −0.29, rate
    # couplings A(u, q) ≈ 0.029, A(v, p) ≈ 0.032 from the ram drag at the inlet lip), which
    # lower the relative degree of u, v from 3 to 1–2 and give (A_ad, B_ad, C) transmission
    # zeros in the right half-plane (+7.7 and ±18.4j; +342 with the rate terms alone): H1⁻¹
    # would be unstable and C(s)F1(s) unrealizable (docs/paper-audit.md, "L1 on the nonlinear
    # plant"). The neglected terms are part of the lumped disturbance f that the law estimates.
    A_nom, B_nom = np.array(A, dtype=float), np.array(B, dtype=float)
    A_nom[0:2, 3:6] = 0.0
    B_nom[0:2] = 0.0
    info["l1_neglected"] = {"B_uv": B[0:2].tolist(), "A_uv_rates": A[0:2, 3:6].tolist()}
    loop = l1.inner_loop(A_nom, B_nom, pub.C, Kb, Kf, drop_states=("psi",),
                         state_names=pub.STATE_NAMES)
    d = l1.design(loop, gamma=l1_gamma,
                  lowpass=l1.lowpass_filter(4, extra_order=int(l1_extra_order),
                                            extra_pole=float(l1_extra_pole)))
    bound = l1.arm_disturbance_bound(params)
    lp = l1.discretize(d, ts, theta_max=bound.theta_max)
    l1d = {k: np.asarray(getattr(lp, k)) for k in ("E", "Phi", "PhiB", "G", "theta_max", "eps",
                                                     "Az", "Bz", "Cz", "Dz", "Ts", "gamma")}
    l1d.update(keep=list(lp.keep), law=lp.law, posterior=lp.posterior, project=lp.project,
               A_ad=d.A, B_ad=d.B)  # the nominal continuous-time loop (29), for analysis
    info.update(l1_theta_max=bound.theta_max, l1_gamma=l1_gamma, l1_extra_order=l1_extra_order,
                l1_extra_pole=l1_extra_pole,
                inner_poles=np.linalg.eigvals(loop.A))
    return CompositeDesign(gains=gains, ts=ts, A=np.asarray(A), B=np.asarray(B),
                           C=np.asarray(pub.C), Kb=np.asarray(Kb), Kf=np.asarray(Kf),
                           kp=np.asarray(kp, float), kd=np.asarray(kd, float),
                           tau_d=float(tau_d), x_trim=x_trim, ub_trim=ub_trim, l1=l1d,
                           info=jsonable(info))


def l1_reference_filter(design: CompositeDesign) -> tuple[np.ndarray, ...]:
    """The AC's reference path as a filter (A_f, B_f, C_f): u_ad = C(s) K_g r_b (eq. 38 with
    f̂ = 0), rebuilt from the design's inner loop exactly as :func:`design_composite` builds
    the L1 loop."""
    from tandemarm.control import l1  # lazy (heavy): python-control

    A_nom, B_nom = np.array(design.A, dtype=float), np.array(design.B, dtype=float)
    A_nom[0:2, 3:6] = 0.0
    B_nom[0:2] = 0.0
    loop = l1.inner_loop(A_nom, B_nom, pub.C, design.Kb, design.Kf, drop_states=("psi",),
                         state_names=pub.STATE_NAMES)
    info = design.info
    d = l1.design(loop, gamma=float(info.get("l1_gamma", L1_GAMMA)),
                  lowpass=l1.lowpass_filter(4, extra_order=int(info.get("l1_extra_order",
                                                                        L1_EXTRA_ORDER)),
                                            extra_pole=float(info.get("l1_extra_pole",
                                                                      L1_EXTRA_POLE))))
    Ag, Bg, Cg = d.filter_abc
    return Ag, Bg @ d.Kg, Cg


def retune_for_l1(design: CompositeDesign, *, cache: bool = True, progress=None
                  ) -> CompositeDesign:
    """The AC with its outer PD retuned for the L1 filter in its reference path (audit C3).

    The AC's inner loop receives u_ad = C(s) K_g r_b, not r_b: the PD of ``design`` was
    tuned (:func:`tandemarm.control.pd.tune_pd`) on the loop without that filter, and on the
    AC it overshoots 21–28 % (docs/simulation.md). Here the same tuning (ITAE, overshoot and
    effort penalties) runs on the loop with the filter (:func:`l1_reference_filter`), every
    other part of the design unchanged. Cached on disk, keyed by the source design.
    """
    from tandemarm.control.pd import AXES, tune_pd  # lazy (heavy): python-control

    say = progress or (lambda s: None)
    key = hashlib.sha256(design.to_json().encode()).hexdigest()[:20]
    path = design_cache_dir() / f"ac-rt-{key}.json"
    if cache and path.exists():
        try:
            return CompositeDesign.from_json(path.read_text())
        except (ValueError, KeyError, TypeError):
            pass
    say("outer PD retuned for the L1 filter in the AC's reference path (audit C3)")
    pre = l1_reference_filter(design)
    outer = tune_pd(design.A, design.B, design.C, design.Kb, design.Kf,
                    tau_d=design.tau_d, kp0=tuple(design.kp), kd0=tuple(design.kd),
                    prefilter=pre)
    info = dict(design.info)
    info["retuned_for_l1"] = {"kp_printed_loop": np.asarray(design.kp).tolist(),
                              "kd_printed_loop": np.asarray(design.kd).tolist(),
                              "pd_step": {a: asdict(outer.metrics[a]) for a in AXES}}
    des = CompositeDesign(**{**asdict(design), "kp": np.asarray(outer.kp, float),
                             "kd": np.asarray(outer.kd, float),
                             "info": jsonable(info)})
    if cache:
        store_design(path, des.to_json())
    return des


def placeholder_design(params=None, *, ts: float | None = None, l1_gamma: float = L1_GAMMA,
                       l1_extra_order: int = L1_EXTRA_ORDER,
                       l1_extra_pole: float = L1_EXTRA_POLE) -> CompositeDesign:
    """A design with the structure of every :func:`design_composite` result for these
    options (array shapes, the L1 loop's static fields), built in milliseconds from the
    printed matrices (eqs 19, 28) with a zero trim: no trim, no synthesis.

    Its values are not a controller of our plant. It exists to compile a closed loop ahead
    of the design it will fly (:func:`tandemarm.sim.scenarios.compile_scenarios`): a
    compiled program depends on shapes only.
    """
    from tandemarm.control.pd import TAU_D  # lazy (heavy): python-control

    params = load_params() if params is None else params
    ts = float(params.sensor.sample_time if ts is None else ts)
    return _assemble(params, "paper", ts, np.asarray(pub.A), np.asarray(pub.B),
                     np.asarray(pub.KB), pub.kf_variant("swap_columns_13"),
                     np.asarray(pub.PD_KP), np.asarray(pub.PD_KD), TAU_D, np.zeros(18),
                     np.zeros(4), {"placeholder": True}, l1_gamma, l1_extra_order,
                     l1_extra_pole)


