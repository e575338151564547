"""Where the plant's time goes on XLA:CPU: its parts timed one by one, with kernel counts.

Each part runs ``--evals`` times inside one ``lax.scan`` (no dispatch overhead; the input depends
on the carry, so nothing is hoisted), all parts compiled first and then timed interleaved, best
of ``--repeat`` (the machine is shared: compare rows of one run, not across runs). "kernels" is
the number of fused XLA kernels in the compiled program (``compiled.as_text()``), which sets the
single-trajectory time when XLA runs kernel by kernel. With tandemarm's XLA:CPU option (on by
default, :mod:`tandemarm.xla`) these small scans compile as one function and the figures are
arithmetic; run with ``TANDEMARM_XLA_SMALL_LOOP=0`` for the kernel-by-kernel figures. Nothing
is asserted, nothing is written.

    python benchmarks/bench_profile_plant.py [--evals 2000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import tandemarm
from tandemarm.model import multibody as mb
from tandemarm.model.plant import Env, aero_wrench, mixer, plant
from tandemarm.model.rotations import euler_rate_matrix, euler_to_rotation
from tandemarm.trim import hover_trim


def _scan(f, n):
    def run(x, us):
        def body(c, u):
            return c + 1e-9 * f(x + 1e-12 * c, u), None
        return jax.lax.scan(body, jnp.zeros_like(x), us)[0]
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evals", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    p = tandemarm.load_params()
    tr = hover_trim(p)
    env = Env.calm()
    x0 = jnp.asarray(tr.x)
    rng = np.random.default_rng(0)
    us = jnp.asarray(tr.u) + 0.01 * jnp.asarray(rng.standard_normal((args.evals, 7)))

    def split(x):
        return x[12:15], jnp.concatenate([x[6:12], x[15:18]]), x[3:6]

    def pad(v):
        return jnp.concatenate([v.reshape(-1), jnp.zeros(18)])[:18]

    def mh(fn):
        def f(x, u):
            q, nu, g = split(x)
            M, h = fn(p, q, nu, g)
            return pad(jnp.concatenate([h, M.sum(0)]))
        return f

    def fd(x, u):
        q, nu, g = split(x)
        return pad(mb.forward_dynamics(p, q, nu, jnp.concatenate([x[:6], u[4:7]]), g))

    def fdb(x, u):
        q, nu, g = split(x)
        return pad(mb.forward_dynamics(p, q, nu, jnp.concatenate([x[:6], u[4:7]]), g,
                                       solver="blocks"))

    def fdf(x, u):
        q, nu, g = split(x)
        return pad(mb.forward_dynamics(p, q, nu, jnp.concatenate([x[:6], u[4:7]]), g,
                                       solver="gauss-jordan-fenced"))

    def fdp(x, u):
        q, nu, g = split(x)
        return pad(mb.forward_dynamics_prescribed(p, q, nu, u[4:7], x[:6], g)[0])

    def rot(x, u):
        R = euler_to_rotation(x[3], x[4], x[5])
        return pad(jnp.concatenate([R.reshape(9), euler_rate_matrix(x[3], x[4]) @ x[9:12]]))

    parts = {
        "plant (torque)": lambda x, u: plant(p, x, u, env, "torque"),
        "plant (torque, fenced)": lambda x, u: plant(p, x, u, env, "torque",
                                                     "gauss-jordan-fenced"),
        "plant (prescribed)": lambda x, u: plant(p, x, u, env, "prescribed"),
        "M, h (composite bodies)": mh(mb.mass_and_bias),
        "M, h (RNEA, 10 directions)": mh(mb._mass_and_bias_rnea),
        "forward dynamics (torque)": fd,
        "forward dynamics (torque, blocks)": fdb,
        "forward dynamics (torque, fenced)": fdf,
        "forward dynamics (prescribed)": fdp,
        "aero wrench (ducts, vanes)": lambda x, u: pad(
            aero_wrench(p, x, *mixer(p, u[:4]), env).wrench),
        "rotations": rot,
    }
    compiled = {}
    for name, f in parts.items():
        t0 = time.perf_counter()
        compiled[name] = jax.jit(_scan(f, args.evals)).lower(x0, us).compile()
        compiled[name] = (compiled[name], time.perf_counter() - t0,
                          compiled[name].as_text().count(" fusion("))
    best = dict.fromkeys(parts, float("inf"))
    for _ in range(args.repeat):
        for name in parts:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled[name][0](x0, us))
            best[name] = min(best[name], time.perf_counter() - t0)
    print(f"plant parts ({os.cpu_count()} cores, jax {jax.__version__}), µs per evaluation")
    for name in parts:
        _, tc, nk = compiled[name]
        print(f"{name:32s} {best[name] / args.evals * 1e6:8.2f} µs  {nk:4d} kernels  "
              f"compile {tc:5.1f} s")


if __name__ == "__main__":
    main()
