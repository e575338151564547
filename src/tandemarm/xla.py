"""tandemarm's XLA settings: one XLA:CPU option (a single simulation loop compiled as one
function) and the persistent compilation cache (:func:`enable_compilation_cache`).

XLA:CPU runs a compiled program as a sequence of kernels ("thunks"), one per fused op. A
closed-loop sample is ~560 small kernels, and calling them, with the two cores handing work
to each other, costs more than their arithmetic: 79 µs per sample on the 2-core machine,
against 47 µs as one function (docs/simulation.md, "Speed"). For a ``while`` loop (``lax.scan``)
whose one iteration touches fewer bytes than ``xla_cpu_small_while_loop_byte_threshold``
(XLA's default: 1 KiB), XLA instead emits the whole loop as one function and calls it once
(the ``SmallWhileLoopHoistingPass``); the kernels become plain function calls.

:data:`SMALL_LOOP_BYTES` raises that threshold so that a single closed-loop run (one
trajectory) qualifies, while a batch of 2 or more runs (``--controller both``, the Monte
Carlo and ``reproduce`` batches) keeps the multi-kernel form: it uses both cores and, as one
function, would compile 1.5–2× slower and run no faster per run. The closed loop picks the
plant's linear solver to match (``multibody.forward_dynamics``); both forms give the same
trajectory to 1e-9 (``tests/test_xla_small_loop.py``).

The option must be in ``XLA_FLAGS`` before JAX creates its CPU backend, so it is set when
``tandemarm`` is imported. It is left alone if ``XLA_FLAGS`` already has
``--xla_backend_extra_options`` (yours wins) or if ``TANDEMARM_XLA_SMALL_LOOP=0``.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import jax

__all__ = ["SMALL_LOOP_BYTES", "SMALL_LOOP_OPTION", "cache_dir", "configure",
           "enable_compilation_cache", "in_effect", "small_loop_bytes"]

#: XLA:CPU's name for the per-iteration byte bound below which a loop is one function.
SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"

#: The bound tandemarm sets [bytes per loop iteration, by XLA's cost analysis]. Bisected on
#: the composite closed loop (``sim.composite_loop.composite_loop``, 10 ms step): one run
#: touches under 250 kB per sample, a batch of 2 between 350 and 450 kB. The bound sits
#: between them: a batch runs faster as kernels on both cores (docs/simulation.md, "Speed").
SMALL_LOOP_BYTES = 300_000

_ENV_SWITCH = "TANDEMARM_XLA_SMALL_LOOP"

#: Whether JAX had created its backends before :func:`configure` ran (then the option, set
#: too late, is not in effect in this process).
_LATE = False


def _backends_exist() -> bool:
    xb = sys.modules.get("jax._src.xla_bridge")
    check = getattr(xb, "backends_are_initialized", None)
    return bool(check()) if check is not None else False


def configure(environ: dict | None = None) -> None:
    """Add the option to ``XLA_FLAGS`` (module docstring); a no-op if the user set theirs."""
    global _LATE
    env = os.environ if environ is None else environ
    if environ is None:
        _LATE = _backends_exist()
    if env.get(_ENV_SWITCH, "1").strip() == "0":
        return
    flags = env.get("XLA_FLAGS", "")
    if "xla_backend_extra_options" in flags:
        return
    env["XLA_FLAGS"] = (f"{flags} --xla_backend_extra_options="
                        f"{SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}").strip()


def small_loop_bytes(environ: dict | None = None) -> int | None:
    """The threshold in effect per ``XLA_FLAGS`` [bytes], or None if XLA's default applies.

    This reads the environment: it is what a JAX backend created now would use (one created
    before the flag was set keeps XLA's default).
    """
    env = os.environ if environ is None else environ
    m = re.search(SMALL_LOOP_OPTION + r"=(\d+)", env.get("XLA_FLAGS", ""))
    return int(m.group(1)) if m else None


def in_effect() -> bool:
    """Whether this process's JAX CPU backend runs with a raised small-loop threshold: the
    option is in ``XLA_FLAGS`` (ours or the user's) and was there before JAX created its
    backends. The closed loop picks the plant's solver by it."""
    b = small_loop_bytes()
    return b is not None and b > 1024 and not _LATE


#: Seconds of compilation above which a program goes to the persistent cache.
CACHE_MIN_COMPILE_S = 0.5


def cache_dir() -> Path:
    """The persistent compilation cache: ``$TANDEMARM_CACHE``, else
    ``~/.cache/tandemarm/jax`` (the design cache sits beside it, ``…/designs``)."""
    return Path(os.environ.get("TANDEMARM_CACHE", Path.home() / ".cache" / "tandemarm" / "jax"))


def enable_compilation_cache() -> None:
    """Keep compiled programs on disk (:func:`cache_dir`), so a second ``tandemarm`` process
    of the same shapes skips XLA; a cache folder that cannot be made (a read-only home) runs
    without it."""
    cache = cache_dir()
    try:
        cache.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    except OSError:  # read-only home: run without the persistent cache
        pass
