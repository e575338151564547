"""The XLA:CPU option set on import (tandemarm.xla): a single closed-loop run is compiled as
one function, a vmapped batch is not, and both give the same trajectory; a batch flown in
lanes is the single run's program."""

from __future__ import annotations

import numpy as np
import pytest

from tandemarm import xla

_FLAG = f"--xla_backend_extra_options={xla.SMALL_LOOP_OPTION}={xla.SMALL_LOOP_BYTES}"


def test_configure_adds_the_option_once_and_respects_the_user():
    env: dict[str, str] = {}
    xla.configure(env)
    assert env["XLA_FLAGS"] == _FLAG
    assert xla.small_loop_bytes(env) == xla.SMALL_LOOP_BYTES
    xla.configure(env)  # a second import changes nothing
    assert env["XLA_FLAGS"] == _FLAG
    env = {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    xla.configure(env)
    assert env["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false " + _FLAG
    mine = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=64"
    env = {"XLA_FLAGS": mine}
    xla.configure(env)
    assert env["XLA_FLAGS"] == mine and xla.small_loop_bytes(env) == 64
    env = {"TANDEMARM_XLA_SMALL_LOOP": "0"}
    xla.configure(env)
    assert "XLA_FLAGS" not in env and xla.small_loop_bytes(env) is None


def test_the_option_is_in_effect_in_this_process():
    assert xla.small_loop_bytes() == xla.SMALL_LOOP_BYTES
    assert xla.in_effect()


def test_option_set_after_jax_started_is_reported_not_in_effect():
    """JAX reads XLA_FLAGS once, when it creates its backends: importing tandemarm after a
    JAX computation cannot change them, and the closed loop must know (it picks the plant's
    solver by it)."""
    import os
    import subprocess
    import sys

    code = ("import jax.numpy as jnp; jnp.ones(2) + 1; import tandemarm; "
            "from tandemarm import xla; print(xla.in_effect())")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[-1] == "False"


def _entry(text: str) -> str:
    """The ENTRY computation of a compiled HLO module's text."""
    return text[text.index("\nENTRY"):]


@pytest.mark.slow
def test_single_run_is_one_function_and_a_vmapped_batch_agrees(params):
    """A single run's loop compiles to one call (XLA's ``xla_cpu_small_call``); the same
    inputs in a vmapped batch of 8 give the same trajectory (the vmapped program uses the
    plant's other exact linear solver, multibody.forward_dynamics), and a batch flown in
    lanes is the single run bit for bit."""
    import jax
    import jax.numpy as jnp

    from tandemarm.control.composite import design_composite
    from tandemarm.sim.composite_loop import composite_block_params, composite_loop
    from tandemarm.sim.scenarios import build_scenario

    design = design_composite(params, "ours")
    run = build_scenario("2", params, ts=design.ts).runs[0]
    n = 300
    exo = {"p_ref": run.p_ref[:n], "q_ref": run.q_ref[:n], "payload": run.payload[:n],
           "payload_est": run.payload_est[:n], "wind": run.wind[:n],
           "noise": np.zeros((n, 18))}
    loop = composite_loop(design.ts)
    # the optional signals (zero when absent) are inputs of the compiled function too
    exo.update({k: np.zeros((n, *shape)) for k, shape in loop.optional.items() if k not in exo})
    bp = composite_block_params(design, adaptive=True)

    def compiled_text(bp_, x0_, exo_, batched):
        # the program run() calls (the exported one, else the loop's jit), compiled here:
        # run() below then finds it in the compilation cache instead of compiling it again
        exo_j, x0_j, _ = loop._inputs(x0_, exo_, batched)
        prog = loop._program((params, bp_, x0_j, exo_j), batched, False)
        if prog is None:
            return loop._run.lower(params, bp_, x0_j, exo_j, batched=batched).compile().as_text()
        call, leaves = prog
        return call.lower(*leaves).compile().as_text()

    single = _entry(compiled_text(bp, design.x_trim, exo, False))
    assert "xla_cpu_small_call" in single and " while(" not in single
    nb = 8
    bpb = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * nb), bp)
    exob = {k: np.stack([v] * nb) for k, v in exo.items()}
    x0b = np.stack([design.x_trim] * nb)
    # (whether XLA hoists the vmapped batch's loop too depends on its size against
    # SMALL_LOOP_BYTES: at 700 kB this batch of 8 short runs' is, a batch of 16 of 60 s not;
    # nothing relies on it since batches fly in lanes)
    a = loop.run(params, bp, design.x_trim, exo)
    # the vmapped program (kernels, the other solver): what a batch is where a single run is
    # not one function
    exo_j, x0_j, _ = loop._inputs(x0b, exob, True)
    vmapped = np.asarray(loop._run(params, bpb, x0_j, exo_j, batched=True)[0])
    moved = np.ptp(a.x[:, 12:15], axis=0).max()
    assert moved > 0.1  # the arm moves: the joint solve is exercised
    for j in range(nb):
        np.testing.assert_allclose(vmapped[j], a.x, rtol=0, atol=1e-9)
    # a batch flown in lanes (Loop.run where a single run is one function): the single run
    # bit for bit, on one thread or two
    assert loop.one_function()
    for threads in (1, 2):
        b = loop.run(params, bpb, x0b, exob, batched=True, threads=threads)
        for j in range(nb):
            np.testing.assert_array_equal(b.x[j], a.x)


def test_threads_from_the_environment_or_the_cores():
    assert xla.threads({"TANDEMARM_THREADS": "3"}) == 3
    assert xla.threads({}) >= 1
    for bad in ("0", "-2", "two", "1.5", "2000"):
        with pytest.raises(ValueError, match="TANDEMARM_THREADS"):
            xla.threads({"TANDEMARM_THREADS": bad})


@pytest.mark.heavy
def test_the_whole_body_controllers_run_is_one_function(params):
    """The WBC's single run compiles to one call too: its loop holds no LAPACK custom call
    (the controller's small solves are Gauss-Jordan and adjugates) and no float64 ``dot``
    that XLA:CPU hands to Eigen (the estimator's 9×9 products are elementwise), the two
    things XLA's SmallWhileLoopHoistingPass refuses, and it touches less than
    ``SMALL_LOOP_BYTES`` per sample (400-450 kB). As kernels it ran 4-5× slower."""
    import re

    from tandemarm.sim.controllers import controller, designs_for
    from tandemarm.sim.scenarios import build_scenario, scenario_signals

    design = designs_for(("wbc",), params, "ours", None)["wbc"]
    ctrl = controller("wbc")
    loop = ctrl.loop(float(design.ts), 0, None)
    bp = ctrl.block_params(design)
    sc = build_scenario("2", params, ts=float(design.ts), seed=0)
    n = 300
    exo = scenario_signals(sc.name, 0, sc.runs[0], params, np.asarray(design.x_trim)[0:3],
                           sc.runs[0].p_ref.shape[0], 0, True, noise_params=params)
    exo = {k: v[:n] for k, v in exo.items()}
    exo_j, x0_j, _ = loop._inputs(np.asarray(design.x_trim, float), exo, False)
    prog = loop._program((params, bp, x0_j, exo_j), False, False)
    if prog is None:
        text = loop._run.lower(params, bp, x0_j, exo_j, batched=False).compile().as_text()
    else:
        call, leaves = prog
        text = call.lower(*leaves).compile().as_text()
    assert not re.search(r"custom_call_target", text)
    entry = _entry(text)
    assert "xla_cpu_small_call" in entry and " while(" not in entry
