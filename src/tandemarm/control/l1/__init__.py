"""L1 adaptive auxiliary loop of section 3.2, eqs. (29)–(56): design, analysis and a sampled
JAX implementation.

Design and analysis (`inner_loop`, `design`, `l1_conditions`, `performance_bounds`,
`stability_limit`) are NumPy/SciPy/python-control, off the loop. The sampled controller
(`discretize` → `L1Params`, `init`, `step`) is pure JAX, usable inside ``jax.lax.scan`` and
``jax.vmap``, as a pair ``init(params) -> state``, ``step(params, state, measurement,
reference) -> (state, command)``, which the closed loop's ``l1`` block wraps
(`tandemarm.sim.composite_loop.l1_block`; docs/architecture.md, "The loop").

Modules
-------
* `inner`: the inner closed loop (29) that the L1 loop sees (`InnerLoop`, `inner_loop`,
  `paper_inner_loop`);
* `lowpass`: the filter C(s) (`lowpass_filter`) and the check of (39a) on a given one;
* `inverse`: the normal-form inverse of ``H_1`` and the realization of
  ``C(s)·(polynomial + strictly proper)`` products (below, "Properness");
* `continuous`: the continuous-time design (`L1Design`, `design`) and the direct check of its
  ``C(s) F_1(s)`` (`cf1_direct`, `cf1_realization_error`);
* `bounds`: L1 norms, conditions (39) and the bounds (`l1_norm`, `l1_conditions`,
  `performance_bounds`), and the arm's disturbance bound (`DisturbanceBound`,
  `arm_disturbance_bound`, `wrench_to_f`);
* `sampled`: analysis of the sampled laws (`continuous_law`, `error_map`, `spectral_radius`,
  `stability_limit`);
* `runtime`: the in-loop JAX controller (`projection`, `discretize` → `L1Params`, `L1State`,
  `init`, `step`). It imports no python-control; this package loads each name's module on
  first use, so a closed-loop run imports `runtime` alone.

Architecture (Figure 15)
------------------------
The adaptive loop sits between the outer PD and the inner H∞ loop: its input is the PD output
``r_b = [u_ref v_ref w_ref r_ref]``, its output ``u_ad`` is the reference of the inner closed
loop (29)

    ẋ = A_ad x + B_ad u_ad + f,  y = C x,
    A_ad = A − B (K_b + K_f C),  B_ad = B K_f                                        (eq. 29)

with ``f`` the arm's wrench as accelerations on the state derivatives. It consists of the state
predictor (31), the gradient adaptive law with projection (36) and the filtered control law

    u_ad(s) = C(s) (K_g r_b(s) − F_1(s) f̂(s)),   K_g = −(C A_ad⁻¹ B_ad)⁻¹,
    F_1 = H_1⁻¹ C H_0,  H_0 = (sI − A_ad)⁻¹,  H = H_0 B_ad,  H_1 = C H               (eq. 38)

so that the output effect of ``f`` is cancelled through C(s) (C(0) = I: exactly at DC).

ψ and the slow mode
-------------------
ψ enters no equation of the hover model (the ψ column of A in eq. 19 is zero) and is not
measured by ``C``; the inner loop leaves it to the outer loop's ψ PD. `inner_loop` therefore
takes ``drop_states``: the columns of ``K_b`` of dropped states are set to zero (the inner loop
does not feed them back; `composite.design_inner` already returns a zero ψ column) and their
rows and columns are removed, which is exact because no kept state depends on them. Kept, ψ
would make ``A_ad`` singular (H∞ design) or give it the ≈ −7e-5 mode of the printed gains
(``K_b[:, ψ] ~ 1e-4``), where ``λ_max(P)`` of eq. (34) ≈ 7e3 and the gradient law is stiff;
it would also put an invariant zero of ``(A_ad, B_ad, C)`` at s = 0 (ψ's column of the Rosenbrock
matrix vanishes at s = 0, and state feedback keeps invariant zeros), so ``H_1⁻¹`` and ``F_1``
would have a pole at 0 and no stable realization exists: `design` refuses it with a ValueError.
(With ψ kept and the printed gains, the semi-implicit law below would need ``T_s < 0.76`` ms
at Γ = 1000.) With ψ dropped, the printed gains (K_f columns 1↔3 swapped) give eigenvalues
−0.9998 … −18.3 and ``λ(P) ∈ [0.027, 6.28]``; the removed ψ feedback has norm 1e-3 and moves
the other eigenvalues by < 1e-4.

Paper audit notes: (i) the text after eq. (56) says "C is an identity matrix", which would make
``H_1 = H`` 9×4 and not invertible; eq. (38) only makes sense with the 4×9 output matrix of
eq. (21), used here. (ii) Condition (39b) cannot hold for the printed C(s) (see below). (iii)
The 1/√Γ law of eq. (51) is an upper bound; the actual peak error follows it only once
``√(Γ λ_min(P)) ≫ ‖A_ad‖`` (Γ ≳ 1e5 here): at Γ = 1e2…1e4 it falls like Γ^-0.2…Γ^-0.4.
(iv) With realistic arm bounds (`arm_disturbance_bound`) the bound (51) at Γ = 1000 is
~350 (m/s, rad/s): true but vacuous. (v) For large Γ each error mode is damped by about
``½ vᵀ A_ad v`` (v an eigenvector of P), so the weak drag damping of u, v (−0.0876 s⁻¹) leaves
the gradient law with a slowest error mode near −0.08 s⁻¹ at Γ = 1000, which a larger Γ does not
speed up; the piecewise-constant law has none (deadbeat).

Properness of C(s) F_1(s) (relative degrees)
--------------------------------------------
``H_1`` is square (4×4). Its rows have relative degrees r = (3, 3, 1, 1): u and v are reached
through the attitude (``u̇ = −g θ``, ``θ̇ = q``, ``q̇ ∝ u``), w and r directly, structurally,
whatever the gains (``B`` has zero u, v, φ, θ rows). The decoupling matrix
``D* = [C_i A^{r_i−1} B_ad]`` is invertible and ``Σ r_i = 8 = n``: ``(A_ad, B_ad, C)`` has
**no finite transmission zeros**, ``H_1⁻¹(s)`` is a polynomial matrix of degree 3 and
``F_1(s)`` one of degree 2 (the input that cancels f's output effect is a combination of f, ḟ,
f̈). Hence, with the paper's C(s) (relative degree 2):

* ``C(s) F_1(s)`` is proper but not strictly proper (biproper, ``D = ω_n² F_1,2``): realized
  exactly with the filter's 2 states per channel (8 states), minimal;
* ``C(s) H_1⁻¹(s)`` is **improper** (it grows like s): ``‖C(s) H_1⁻¹(s)‖_L1 = ∞`` and
  condition (39b) fails, as does the input bound (55); the state bound (54) uses
  ``H C(s) H_1⁻¹ C``, which is proper. A filter of relative degree ≥ 3 (`lowpass_filter`
  with ``extra_order ≥ 1``) makes ``C(s) H_1⁻¹`` proper and (39b) finite.

In general (`design`), ``H_1⁻¹`` and ``F_1`` are built from the normal form of
``(A_ad, B_ad, C)`` (Isidori): with ``T`` the stacked rows ``C_i A^k`` (k < r_i) and ``W`` a
basis of the zero dynamics with ``W B_ad = 0``, the input that makes ``y`` follow ``y_d``
under the disturbance ``f`` is ``u = D*⁻¹(y_d^{(r)} − E x − Σ_j C_i A^{r_i−1−j} f^{(j)})``
(``E_i = C_i A^{r_i}``) with ``T x`` fixed by ``y_d``, ``f`` and their derivatives and the zero
dynamics ``η̇ = W A x + W f``; this gives ``H_1⁻¹`` (input ``y_d``) and ``−F_1`` (input ``f``)
as a polynomial matrix plus a strictly proper part whose poles are the transmission zeros
(``eig(W A S_W)``). ``C(s)·(polynomial + strictly proper)`` is realized without a descriptor
system: for ``G = C_g (sI − A_g)⁻¹ B_g``,
``G(s) s^k P_k = C_g (sI − A_g)⁻¹ A_g^k B_g P_k + Σ_{j<k} s^j C_g A_g^{k−1−j} B_g P_k``; the
product is proper iff the coefficients of ``s^j``, j ≥ 1, vanish (checked), and the s⁰
coefficient is the feedthrough. Transmission zeros in the closed right half-plane make
``H_1⁻¹`` unstable: `design` raises a ValueError that lists them.

Discretization at the controller sample time ``T_s`` (default 0.01 s)
--------------------------------------------------------------------
The predictor is discretized exactly for a zero-order-held ``u_ad`` and ``f̂``:
``x̂_{k+1} = E x̂_k + Φ (B_ad u_k + f̂)``, ``E = e^{A_ad T_s}``,
``Φ = A_ad⁻¹(E − I) = ∫_0^{T_s} e^{A_ad τ} dτ``. With the plant sampled the same way, the
prediction error ``x̃ = x̂ − x`` obeys ``x̃_{k+1} = E x̃_k + Φ f̃`` for a constant ``f``
whatever ``u`` is, so the closed loop is stable iff ``A_ad``, the filter and the error map are.
Adaptive laws (``law``/``integrator`` of `discretize`):

* ``"gradient"``, ``integrator="implicit"`` (default): backward Euler of eq. (36) on the error
  dynamics, ``f̂_{k+1} = f̂_k − M x̃⁻``, ``M = (I + T_s Γ P Φ)⁻¹ T_s Γ P``, x̃⁻ the a-priori
  error, then the predictor is corrected a posteriori with ``f̂_{k+1}``. Error map
  ``f̃⁺ = (I + KPΦ)⁻¹ (f̃ − KPE x̃)``, ``x̃⁺ = E x̃ + Φ f̃⁺`` (``K = T_s Γ``); on each
  eigen-direction p of P with ``E ≈ I``, ``Φ ≈ T_s``, its eigenvalues have
  ``|λ|² = det = 1/(1 + Γ T_s² p) < 1``: stable for every ``T_s`` (verified on the full
  matrices by `spectral_radius`). As ``Γ T_s → ∞`` it tends to the deadbeat estimate
  ``f̂ = Φ⁻¹(x_{k+1} − E x̂_k − Φ B_ad u_k)``, which is unbiased for constant ``f``.
* ``"gradient"``, ``integrator="semi_implicit"``: symplectic Euler, the latest a-priori error
  drives the update: ``x̃⁺ = E x̃ + Φ f̃``, ``f̃⁺ = f̃ − K P x̃⁺``. Per direction,
  ``trace = 2 − Γ T_s² p``, ``det = 1`` (plus the small damping of E): bounded iff
  ``T_s < 2/√(Γ λ_max(P))`` (≈ 0.025 s at Γ = 1000, λ_max(P) = 6.28; `stability_limit`
  gives the exact value from the full matrices). The explicit (forward) Euler update with the
  previous error is also analysed (``integrator="explicit"`` in `error_map`): ``det ≈ 1 +
  Γ T_s² p > 1``, so it needs a ``T_s`` small enough for ``A_ad``'s damping to win.
* ``"piecewise_constant"``: ``f̂_k = −Φ⁻¹ E x̃_k`` (the literature's flight-code law). Its error
  map is deadbeat (``x̃_{k+1} = −Φ f``, spectral radius 0) for every ``T_s``; for a constant
  ``f`` it converges to ``f̂ = E f = e^{A_ad T_s} f`` (a bias ``(E − I) f = O(T_s ‖A_ad f‖)``).

The projection (Pomet & Praly 1992; Hovakimyan & Cao 2010, App. B) is applied to each
increment: ``f̂_{k+1} = f̂_k + Proj(f̂_k, Δ)`` (Proj is positively homogeneous in its second
argument), followed by a radial clip to ``‖f̂‖ ≤ θ_max`` that the continuous-time operator
guarantees but one discrete step can overshoot. The control law (38) is one state-space system
with inputs ``[r_b; f̂]`` discretized by exact ZOH (default; exact for the held f̂ and r_b) or
Tustin; both keep a stable filter stable for every ``T_s``.
"""

import importlib

# The names below are loaded on first use (PEP 562): the design and analysis modules import
# python-control and SciPy's signal (0.5-1.5 s), which a closed-loop run, needing only
# ``runtime``, does not; ``from tandemarm.control.l1 import step`` imports ``runtime`` alone.
_WHERE = {
    "bounds": ("DisturbanceBound", "arm_disturbance_bound", "l1_conditions", "l1_norm",
               "performance_bounds", "wrench_to_f"),
    "continuous": ("L1Design", "cf1_direct", "cf1_realization_error", "design"),
    "inner": ("InnerLoop", "inner_loop", "paper_inner_loop"),
    "lowpass": ("lowpass_filter",),
    "runtime": ("L1Params", "L1State", "discretize", "init", "projection", "step"),
    "sampled": ("continuous_law", "error_map", "spectral_radius", "stability_limit"),
}
_MODULE_OF = {name: mod for mod, names in _WHERE.items() for name in names}


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "DisturbanceBound",
    "InnerLoop",
    "L1Design",
    "L1Params",
    "L1State",
    "arm_disturbance_bound",
    "cf1_direct",
    "cf1_realization_error",
    "continuous_law",
    "design",
    "discretize",
    "error_map",
    "init",
    "inner_loop",
    "l1_conditions",
    "l1_norm",
    "lowpass_filter",
    "paper_inner_loop",
    "performance_bounds",
    "projection",
    "spectral_radius",
    "stability_limit",
    "step",
    "wrench_to_f",
]
