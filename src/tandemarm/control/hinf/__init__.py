"""Structured static H∞ synthesis of the inner (velocity) loop, section 3.1, eqs. (21)–(27).

Pure NumPy/SciPy/python-control (no JAX): a design-time tool, off the simulation loop.

Modules
-------
* `weights`: the weights of eq. (27) (`tracking_weight`, `rolloff_weight`, `lowpass_weight`,
  `Weights`, `default_weights`);
* `plant`: the plant of eq. (21), its checks, `paper_disturbance_matrix` and the removal of
  the ``outer_states``;
* `channels`: the objective's channels and generalized plants (`CONSTRAINTS`,
  `closed_loop_channels`, `constraint_norms`, `generalized_plants`), the full-order bound
  (`full_order_gamma`) and `loop_transfer`;
* `optimize`: BFGS with a weak-Wolfe line search (no H∞ knowledge);
* `synthesis`: the structured synthesis, `synthesize` → `HinfResult`.

Architecture (eqs. 21–24)
-------------------------
Plant ``ẋ_b = A x_b + B u_b + B_f f``, ``y_b = C x_b`` (eq. 21; the paper writes ``+ f`` on all
nine states, which is ``B_f = I``, the default of `synthesize`;
`tandemarm.control.composite.design_inner` uses
`paper_disturbance_matrix`, the six dynamic rows ``[u̇ v̇ ẇ ṗ q̇ ṙ]``, because the kinematic
rows ``φ̇ θ̇ ψ̇`` carry no force or moment). With ``e_b = r_b − y_b`` (eq. 22) the
controller is static,

    u_b = K_f e_b − K_b x_b = [K_f  −K_b] [e_b; x_b]                                   (eq. 24)

(eq. 24 prints ``K_st = blkdiag(K_f, −K_b)``, which has 8 outputs for the 4 inputs: the sum,
i.e. the row block ``[K_f  −K_b]``, is what is meant). The closed loop is
``ẋ = (A − B K_b − B K_f C) x + B K_f r_b + B_f f``.

Constraints (eq. 27) and the objective
--------------------------------------
``‖W_e T_{r→e}‖∞ < 1``, ``‖W_b T_{r→y}‖∞ < 1``, ``‖W_f T_{f→y}‖∞ < 1``, ``‖W_u T_{r→u}‖∞ < 1``.

Two objectives are offered:

* ``objective="stacked"`` (default), eq. (26) with a single ``‖W_Δ T_Δ‖∞``: the three
  constraints driven by ``r_b`` are stacked vertically into one channel
  ``r_b → [W_e e_b; W_b y_b; W_u u_b]`` and the disturbance constraint is a second channel
  ``f → W_f y_b`` on a separate copy of the plant. ``J = max(‖r-channel‖∞, ‖f-channel‖∞)``.
  Each eq.-27 norm is a sub-block of one channel, so ``J < 1`` implies all four constraints.
  The copies are needed because a single plant driven by ``[r_b; f]`` would also contain the
  cross terms ``W_e T_{f→e} = −W_e T_{f→y}``, ``W_u T_{f→u}`` …, which eq. (27) does not ask
  for (and ``W_e``'s large DC gain would make them dominate).
* ``objective="max"``: ``J = max_i ‖W_i T_i‖∞`` over the four constraints separately (each its
  own channel), the multi-objective reading of eq. (27); ``J_max ≤ J_stacked ≤ √3 J_max``.

Full-order lower bound
----------------------
For either objective, ``J`` is the H∞ norm of the block-diagonal operator of its channels, i.e.
of a generalized plant ``P = diag(P_1, …, P_k)`` (one plant copy per channel; exogenous inputs
``[r_b]`` or ``[f]``, performance outputs the weighted signals, measurements ``[e_b; x_b]``)
closed by the structured controller ``diag(K, …, K)``. A full-order controller on ``P`` may use
a different dynamic controller per copy, so its optimum is ``γ_full = max_i γ_full,i`` with
``γ_full,i`` the full-order optimum of channel i, and ``γ_full ≤ J(K)`` for every static ``K``.

The measurements are noise-free: the controller knows ``x_b`` and ``r_b = e_b + C x_b``, and the
weights' states are driven by known signals only, so a dynamic controller can reconstruct them.
Each channel is therefore a *full-information* problem, whose optimum follows from one Riccati
equation (Zhou, Doyle & Glover 1996, ch. 17), computed by bisection (`full_order_gamma`,
``method="fi"``, the default). Channels without a control weight (``D12 = 0``, e.g. ``f → W_f
y_b``) get the output ``ε u_b`` (``ε = reg = 1e-4``) so that ``D12`` has full column rank; the
structured controller is evaluated on that same problem too (``gamma_reg``), so
``γ_full ≤ gamma_reg`` holds exactly and ``gamma_reg − J = O(ε)``. As an independent check,
``method="hinfsyn"`` runs ``control.hinfsyn`` (SLICOT SB10AD), which also needs ``D21`` of full
row rank, on each channel with ``1e-4`` process and measurement noise added, and verifies the
closed loop it returns; where SB10AD's own γ iteration misbehaves (it does on the cheap-control
channel ``f → W_f y_b``) its suboptimal mode is bisected instead (``gamma_hinfsyn``). On the
paper's problem both agree with the Riccati value to about 1e-6.

Weights chosen for this vehicle (`default_weights`)
---------------------------------------------------
Signals: ``y_b = [u v w r]`` in m/s and rad/s, ``u_b`` the normalized inputs of eq. (16). The
outer PD of eq. (28) (kp ≈ 0.9 s⁻¹, kd ≈ 1) gives position responses of 2.5–4 s (section 4);
the inner loop is chosen 2–3× faster than that outer loop, and the heave and yaw channels,
which the inputs drive directly (``B(w, u_alt) = −20.9``, ``B(r, u_yaw) = 3.40``), faster than
the translational ones, which act through the attitude (a third-order chain ``u_pit → q → θ →
u``).

* ``W_e = diag((s/M + ω_b)/(s + ω_b A))`` (tracking, on ``e_b``): sensitivity below ``A = 0.02``
  (2 % steady-state error) at low frequency, crossing 1 near ``ω_b``, peak ``|S| < M = 2``
  (6 dB). ``ω_b = (1.0, 1.0, 2.0, 2.0)``
  rad/s for ``u, v, w, r``. (``|S| < 2`` means a classical gain margin ≥ 6 dB and phase margin
  ≥ 29° per loop.) A static gain has no integrator, so a small ``A`` is met only by
  making ``A − B K_b`` nearly singular in the tracked directions (the pure-gain analogue of
  integral action; the printed ``K_b`` does this for heave, audit M3). ``A = 0.02`` keeps
  that cancellation from being pushed to the limit.
* ``W_b = diag((s + ω_T/M_T)/(ε_T s + ω_T))`` (roll-off of ``T_{r→y}``): ``|T| < M_T = 1.25``
  at low frequency (little overshoot), ``|T| ≲ ω_T/ω`` beyond ``ω_T = 4 ω_b`` and
  ``|T| < ε_T = 0.2`` at high frequency: a bound on the closed-loop bandwidth.
* ``W_f = diag(k_f ω_f/(s + ω_f))`` (disturbance rejection, on ``y_b`` from ``f``): ``f`` are
  accelerations (m/s², rad/s²) entering ``u̇ … ṙ``; ``|T_{f→y}| < 1/k_f = 1`` s (a 1 m/s²
  constant disturbance moves the velocity by less than 1 m/s) up to ``ω_f = 2`` rad/s, then
  relaxed at 20 dB/decade (the arm's motion and gusts are low-frequency; the static loop has no
  integrator, so the DC rejection is what the gains buy).
* ``W_u = diag(1/u_max)`` (control effort, on ``u_b`` from ``r_b``, constant): the largest
  input per unit reference step at any frequency, ``u_max = (0.25, 1.5, 1.5, 1.5)``. For the
  direct channels this caps the gain ``K_f``: ``|B_33| u_max = 5.2`` rad/s (heave),
  ``|B_66| u_max = 5.1`` rad/s (yaw).

With these weights the paper's plant gives ``J ≈ 0.994`` (every constraint met) against a
full-order bound of ``0.9943``: the binding trade-off (tracking against effort and roll-off) is
one a static gain can already reach.

Optimizer (Apkarian & Noll, IEEE TAC 51(1), 2006; Lewis & Overton, Math. Prog. 141, 2013)
----------------------------------------------------------------------------------------
The free entries of ``K_f`` and ``K_b`` are the variables. Each channel is an LFT of the static
``K = [K_f  −K_b]``: ``T(s) = C_cl (sI − A_cl)⁻¹ B_cl + D_cl`` with ``A_cl = A + B2 K C2``,
``B_cl = B1 + B2 K D21``, ``C_cl = C1 + D12 K C2``, ``D_cl = D11 + D12 K D21``. At the peak
frequency ω₀ (exact, `tandemarm.control.analysis`) with top singular vectors ``u₀, v₀`` of
``T(jω₀)`` and ``Φ = (jω₀I − A_cl)⁻¹``,

    ∂σ_max/∂K_ij = Re( conj(a_i) b_j ),   a = (D12 + C_cl Φ B2)ᴴ u₀,   b = (C2 Φ B_cl + D21) v₀

(``dT = (D12 + C_cl Φ B2) dK (C2 Φ B_cl + D21)``), a Clarke subgradient of ``‖T‖∞`` (the
gradient where the peak is simple). ``J`` is minimized by BFGS with a weak-Wolfe bisection /
expansion line search (Lewis–Overton), which unlike a strong-Wolfe search copes with the kinks
of the max; points whose closed loop has spectral abscissa ``≥ −min_decay`` count as ``+inf`` in
the line search (internal stability is never lost). To stop the gains from growing toward
infinite bandwidth, ``pole_penalty · max(0, ρ/max_pole − 1)`` is added, ρ the largest
closed-loop pole modulus (derivative from the left and right eigenvectors); the default
``max_pole = 20`` rad/s is just above the fastest pole of the printed gains (18.3 rad/s), as the
identified model is not to be trusted far above its (unstated) fit band. Starts: the LQR gain
on ``(A, B)`` with ``Q = I, R = I``, then alternately LQR gains with random diagonal weights
(``Q_ii ∈ [10⁻², 10²]``, ``R_ii ∈ [10⁻¹, 10]``, log-uniform) and ±30 % random perturbations of
the first; the LQR ones get ``K_f`` from DC tracking (``K_f = [C(−A + B K_x)⁻¹B]⁻¹``,
``K_b = K_x − K_f C``, so ``T_{r→y}(0) = I``); an unstable perturbed start is skipped (its
objective is reported as inf). The variables are scaled by the magnitudes of
the start's entries (a diagonal preconditioner: the gains on angles are ~10³ times those on
velocities), which speeds BFGS up several-fold. Finally every constraint is re-evaluated by
`tandemarm.control.analysis.hinf_norm` on ``control.StateSpace`` products ``W_i T_i``.

States the inner loop does not feed back (``outer_states``)
-----------------------------------------------------------
In eq. (19) the column of ψ in ``A`` is zero: ψ influences nothing, it only integrates r.
Internal stability of the nine-state loop would need ψ feedback in ``K_b``, but then
``T_{r→e_r}(0) = 1`` (a constant yaw rate would make ψ grow), which contradicts any tracking
weight with ``A < 1`` on ``e_r`` (the printed ``K_b`` has ψ gains ≤ 8·10⁻⁴ and a pole at
−10⁻⁴, audit M4). `tandemarm.control.composite.design_inner` therefore passes
``outer_states=("psi",)``: ψ is
removed from the synthesis model (exact for every ``T_i``, which do not depend on it), its
``K_b`` column is zero, and its integrator is closed by the outer PD loop of eq. (28).
"""

from tandemarm.control.hinf.channels import (
    CONSTRAINTS,
    closed_loop_channels,
    constraint_norms,
    full_order_gamma,
    generalized_plants,
    loop_transfer,
)
from tandemarm.control.hinf.plant import paper_disturbance_matrix
from tandemarm.control.hinf.synthesis import HinfResult, synthesize
from tandemarm.control.hinf.weights import (
    Weights,
    default_weights,
    lowpass_weight,
    rolloff_weight,
    tracking_weight,
)

__all__ = [
    "CONSTRAINTS",
    "HinfResult",
    "Weights",
    "closed_loop_channels",
    "constraint_norms",
    "default_weights",
    "full_order_gamma",
    "generalized_plants",
    "loop_transfer",
    "lowpass_weight",
    "paper_disturbance_matrix",
    "rolloff_weight",
    "synthesize",
    "tracking_weight",
]
