"""Controllers: their design (NumPy/SciPy/python-control, off the loop) and their in-loop
laws (JAX).

Design and analysis: `analysis` (exact H∞ norm, loop and disk margins), `hinf` (structured
static H∞ synthesis of the inner loop, eqs 21–27), `pd` (the outer PD's tuning), `l1` (the
L1 adaptive loop, eqs 29–56), `composite` (the paper's BC/AC design recipe), `wbc`
(tandemarm's whole-body controller: design and in-loop law), `plots`.

In-loop parts: `arm` (the arm's computed-torque PID and reach), `allocation`, `estimator`,
`governor`.

The package imports none of them: ``import tandemarm.control.arm`` does not load
python-control.
"""
