"""tandemarm's XLA settings: one XLA:CPU option (a single simulation loop compiled as one
function), the persistent compilation cache (:func:`enable_compilation_cache`) and the
exported-program cache (:func:`exported`: a later process skips tracing and lowering).

XLA:CPU runs a compiled program as a sequence of kernels ("thunks"), one per fused op. A
closed-loop sample is ~560 small kernels, and calling them, with the two cores handing work
to each other, costs more than their arithmetic: 79 µs per sample on the 2-core machine,
against 47 µs as one function (docs/simulation.md, "Speed"). For a ``while`` loop (``lax.scan``)
whose one iteration touches fewer bytes than ``xla_cpu_small_while_loop_byte_threshold``
(XLA's default: 1 KiB), XLA instead emits the whole loop as one function and calls it once
(the ``SmallWhileLoopHoistingPass``); the kernels become plain function calls.

:data:`SMALL_LOOP_BYTES` raises that threshold so that a single closed-loop run (one
trajectory, the whole-body controller's included) qualifies (a vmapped batch may too, by its
size: nothing relies on it). A batch (``--controller
both``, the Monte Carlo campaigns, ``reproduce``) is flown in lanes
(``sim.closed_loop.Loop.run``): each run by the single run's program, :func:`threads` of them
at once. A program compiled as one function runs on the thread that calls it, so one thread
per core keeps every core busy, where the vmapped batch's kernels shared two cores worse
(``benchmarks/bench_batch_modes.py``, docs/simulation.md, "Speed"); and a run's result is
the single run's, bit for bit, whatever its batch or process. Where the option is not in
effect, a batch is one vmapped program. The closed loop picks the plant's linear solver to
match (``multibody.forward_dynamics``); both forms give the same trajectory to 1e-9
(``tests/test_xla_small_loop.py``).

The option must be in ``XLA_FLAGS`` before JAX creates its CPU backend, so it is set when
``tandemarm`` is imported. It is left alone if ``XLA_FLAGS`` already has
``--xla_backend_extra_options`` (yours wins) or if ``TANDEMARM_XLA_SMALL_LOOP=0``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import os
import re
import sys
import types
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = ["PROGRAMS_SWITCH", "SMALL_LOOP_BYTES", "SMALL_LOOP_OPTION", "THREADS_ENV", "NotKeyable",
           "cache_dir", "cached_program", "configure", "enable_compilation_cache",
           "exported", "fence", "fence_tree", "fingerprint", "in_effect", "map_lanes", "program",
           "program_dir", "program_key", "programs_enabled",
           "small_loop_bytes", "source_digest", "threads"]

#: XLA:CPU's name for the per-iteration byte bound below which a loop is one function.
SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"

#: The bound tandemarm sets [bytes per loop iteration, by XLA's cost analysis]. Bisected on
#: the closed loops (10 ms step): a composite run (``sim.composite_loop.composite_loop``)
#: touches under 250 kB per sample, a batch of 2 of them between 350 and 450 kB (then), a
#: whole-body controller's run (``control.wbc``) between 400 and 450 kB (60 s; 3 s and 300 s
#: runs qualify too). It was 300 kB, between a composite run and a batch of
#: 2, when batches flew as one vmapped program (faster as kernels on both cores); since they
#: fly in lanes (each run the single run's program, :meth:`~tandemarm.sim.closed_loop.Loop.run`)
#: only single runs need to qualify, and at 300 kB the WBC's did not (nor could it, while its
#: estimator's float64 9×9 products were Eigen calls: it is one function since they are
#: elementwise, 123 → 21 µs per sample; docs/simulation.md, "Speed"). 700 kB leaves the WBC
#: 1.5× its size and keeps a vmapped batch of 16 composite runs (taken where a run is not one
#: function, e.g. two plant steps per sample) as kernels: at 1 MB part of it was hoisted onto
#: one thread, 11.5 → 33 µs per run-sample (at 300, 500 and 700 kB: 11.5-11.7).
SMALL_LOOP_BYTES = 700_000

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


#: Set to a whole number of threads: how many runs of a batch in lanes fly at once.
THREADS_ENV = "TANDEMARM_THREADS"


def threads(environ: dict | None = None) -> int:
    """Runs of a batch flown at once (``sim.closed_loop.Loop.run``, a batch in lanes):
    ``TANDEMARM_THREADS``, else the cores this process may run on. A run compiled as one
    function runs on the thread that calls it, so one thread per core keeps every core busy.

    Raises
    ------
    ValueError
        If ``TANDEMARM_THREADS`` is not an integer in 1 … 1024.
    """
    env = os.environ if environ is None else environ
    raw = env.get(THREADS_ENV, "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if not 1 <= n <= 1024:
            raise ValueError(f"{THREADS_ENV}={raw!r}: allowed integers 1 … 1024")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


_default_threads = threads  # map_lanes' keyword hides the function's name


def map_lanes(fn: Callable[[Any], Any], items: Iterable[Any], threads: int | None = None
              ) -> list[Any]:
    """``[fn(item) for item in items]``, ``threads`` at once (default :func:`threads`; one:
    in this thread), in the items' order; an exception of ``fn`` (or Ctrl-C) is raised here
    once the lanes running finish, the items not started dropped. The lanes of a batch
    (``sim.closed_loop.Loop.run``, a campaign's batch, ``sim.integrate.simulate_batch``): a
    loop compiled as one function runs on the thread that calls it, and releases the
    interpreter while it runs."""
    items = list(items)
    n = min(len(items), _default_threads() if threads is None else int(threads))
    if n <= 1:
        return [fn(i) for i in items]
    pool = concurrent.futures.ThreadPoolExecutor(n, thread_name_prefix="tandemarm-lane")
    try:
        futs = [pool.submit(fn, i) for i in items]
        return [f.result() for f in futs]
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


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


# ------------------------------------------------------------------ exported programs
# JAX's persistent cache skips XLA for a program it has compiled before, but a new process
# still traces and lowers the Python function to find the program's cache key: 2-3 s for a
# closed loop, every start. The exported-program cache keeps the traced and lowered program
# itself (``jax.export``'s serialized StableHLO) under a key computed without tracing: the
# digest of tandemarm's own source files, the JAX versions and settings, a fingerprint of
# the Python objects the function closes over (:func:`fingerprint`) and the arguments'
# shapes. A function whose closure holds anything that cannot be fingerprinted by value (a
# function from outside tandemarm, an unknown object) is not cached: it is traced as usual.

#: Set to ``0`` to trace every program afresh (the exported-program cache off).
PROGRAMS_SWITCH = "TANDEMARM_PROGRAM_CACHE"

_PROGRAMS: dict[str, Callable] = {}  # key → jitted call, this process


class NotKeyable(TypeError):
    """An object :func:`fingerprint` cannot reduce to its value."""


def program_dir() -> Path:
    """Exported programs, beside the compilation cache (``…/programs``)."""
    return cache_dir().parent / "programs"


def programs_enabled() -> bool:
    """Whether the exported-program cache is on (``TANDEMARM_PROGRAM_CACHE`` not ``0``)."""
    return os.environ.get(PROGRAMS_SWITCH, "1").strip() != "0"


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of tandemarm's Python and TOML files (paths and contents): any change of the
    code or its data makes every exported program's key new."""
    root = Path(__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".toml") and f.is_file():
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _ours(module: str | None) -> bool:
    return module is not None and (module == "tandemarm" or module.startswith("tandemarm."))


_LIBRARIES = ("jax", "jaxlib", "numpy", "builtins", "math", "operator")


def _feed(h, obj, depth: int) -> None:
    if depth > 40:
        raise NotKeyable("nesting deeper than 40")
    t = type(obj)
    if obj is None or t in (bool, int, float, complex, str, bytes):
        h.update(f"{t.__name__}:{obj!r};".encode())
        return
    if isinstance(obj, jax.core.Tracer):
        raise NotKeyable("a traced value")
    if isinstance(obj, np.ndarray | np.generic | jax.Array):
        a = np.asarray(obj)
        if a.dtype == object:
            raise NotKeyable("an object array")
        h.update(f"array:{a.dtype.str}:{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes())
        return
    if t in (tuple, list, frozenset, set):
        items = sorted(obj, key=repr) if t in (frozenset, set) else obj
        h.update(f"{t.__name__}[{len(obj)}](".encode())
        for x in items:
            _feed(h, x, depth + 1)
        h.update(b")")
        return
    if t is dict:
        h.update(f"dict[{len(obj)}](".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k, depth + 1)
            _feed(h, obj[k], depth + 1)
        h.update(b")")
        return
    if isinstance(obj, functools.partial):
        _feed_group(h, "partial", (obj.func, obj.args, obj.keywords), depth)
        return
    if isinstance(obj, types.MethodType):
        _feed_group(h, "method", (obj.__func__, obj.__self__), depth)
        return
    wrapped = getattr(obj, "__wrapped__", None)
    if wrapped is not None and callable(obj):  # jax.jit, functools.wraps: the function inside
        _feed_group(h, f"wraps:{t.__qualname__}", (wrapped,), depth)
        return
    if isinstance(obj, types.FunctionType):
        if (obj.__module__ or "").split(".")[0] in _LIBRARIES:  # the version is in the key
            h.update(f"libfn:{obj.__module__}.{obj.__qualname__};".encode())
            return
        # tandemarm's code is in source_digest; the values it closes over are fed here
        if not _ours(obj.__module__):
            raise NotKeyable(f"function {obj.__module__}.{obj.__qualname__} (not tandemarm's)")
        h.update(f"function:{obj.__module__}:{obj.__qualname__}(".encode())
        _feed(h, obj.__defaults__, depth + 1)
        _feed(h, obj.__kwdefaults__, depth + 1)
        for cell in obj.__closure__ or ():
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell
                h.update(b"empty;")
                continue
            _feed(h, value, depth + 1)
        h.update(b")")
        return
    if isinstance(obj, types.ModuleType):
        if not (_ours(obj.__name__) or obj.__name__.split(".")[0] in _LIBRARIES):
            raise NotKeyable(f"module {obj.__name__}")
        h.update(f"module:{obj.__name__};".encode())
        return
    if isinstance(obj, type):
        if not (_ours(obj.__module__) or obj.__module__.split(".")[0] in _LIBRARIES):
            raise NotKeyable(f"class {obj.__module__}.{obj.__qualname__}")
        h.update(f"class:{obj.__module__}.{obj.__qualname__};".encode())
        return
    mod = getattr(t, "__module__", "") or ""
    if callable(obj) and mod.split(".")[0] in _LIBRARIES and hasattr(obj, "__qualname__"):
        # a library function (jnp.sin, a ufunc): named; the library's version is in the key
        h.update(f"libfn:{getattr(obj, '__module__', mod)}.{obj.__qualname__};".encode())
        return
    if not _ours(mod):
        raise NotKeyable(f"object of {mod}.{t.__qualname__}")
    if dataclasses.is_dataclass(obj):
        h.update(f"dataclass:{mod}.{t.__qualname__}(".encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name), depth + 1)
        h.update(b")")
        return
    if isinstance(obj, tuple) and hasattr(t, "_fields"):  # a NamedTuple
        h.update(f"namedtuple:{mod}.{t.__qualname__}".encode())
        _feed(h, tuple(obj), depth + 1)
        return
    if hasattr(obj, "__dict__") and not hasattr(t, "__slots__"):
        h.update(f"object:{mod}.{t.__qualname__}".encode())
        _feed(h, vars(obj), depth + 1)
        return
    raise NotKeyable(f"object of {mod}.{t.__qualname__}")


def _feed_group(h, tag: str, parts: tuple, depth: int) -> None:
    h.update(f"{tag}(".encode())
    for x in parts:
        _feed(h, x, depth + 1)
    h.update(b")")


def fingerprint(obj: object) -> str:
    """A digest of ``obj`` by value, for :func:`cached_program`'s key: numbers, strings,
    arrays (dtype, shape, bytes), containers, tandemarm's functions (by name, their defaults
    and what they close over: the code itself is in :func:`source_digest`), tandemarm's
    dataclasses and objects (their fields), library functions by name.

    Raises
    ------
    NotKeyable
        For anything else (a function or object from outside tandemarm, a traced value).
    """
    h = hashlib.sha256()
    _feed(h, obj, 0)
    return h.hexdigest()


def program_key(*parts: object) -> str:
    """The key of an exported program: ``parts`` (fingerprinted) with the source digest,
    the JAX and NumPy versions, the x64 setting and ``XLA_FLAGS``."""
    import jaxlib

    return fingerprint((source_digest(), jax.__version__, jaxlib.__version__, np.__version__,
                        bool(jax.config.jax_enable_x64), os.environ.get("XLA_FLAGS", ""),
                        parts))


def _aval(v) -> str:
    a = v if isinstance(v, jax.ShapeDtypeStruct) else jax.typeof(v)
    return f"{np.dtype(a.dtype).str}{tuple(a.shape)}{'w' if getattr(a, 'weak_type', False) else ''}"


def exported(name: str, fn: Callable, args: tuple, key: object = None
             ) -> tuple[Callable, list] | None:
    """``(call, leaves)`` with ``call(*leaves) == fn(*args)`` (the same program, its outputs'
    structure included), by way of the exported-program cache (:func:`cached_program`);
    ``call.lower(*leaves).compile()`` compiles it ahead. ``args`` may hold
    ``jax.ShapeDtypeStruct`` for arrays (compile ahead of the values).

    The key fingerprints ``key`` (default ``fn`` itself: what decides the program beyond
    tandemarm's code) with the arguments' structure and shapes. Returns None where the cache
    is off (:data:`PROGRAMS_SWITCH`) or ``key`` cannot be fingerprinted: call ``fn`` then.

    tandemarm's code enters the key as its files' digest (:func:`source_digest`), not as the
    objects in memory: a tandemarm function replaced at run time (a monkeypatch) is not
    seen. Switch the cache off for that.
    """
    if not programs_enabled():
        return None
    try:
        fp = fingerprint(fn if key is None else key)
    except NotKeyable:
        return None
    leaves, tree = jax.tree.flatten(args)
    k = program_key(name, fp, str(tree), [_aval(v) for v in leaves])

    def export():
        from jax import export as jexport

        def flat(*lv):
            return fn(*jax.tree.unflatten(tree, lv))

        return jexport.export(jax.jit(flat))(*leaves)

    try:
        call = cached_program(name, k, export)
    except Exception:  # a program jax.export refuses (a host callback, ...), or an error of
        return None  # the program itself: the caller's plain jit raises it again
    return call, leaves


def program(name: str, fn: Callable, args: tuple) -> Callable:
    """``fn`` as a call for arguments shaped like ``args``, by way of the exported-program
    cache (:func:`exported`: a later process loads it instead of tracing); ``jax.jit(fn)``
    where the cache is off or ``fn`` cannot be keyed. Arrays are passed on as NumPy (a
    weak-typed JAX array, an output fed back, would make the jitted call trace anew)."""
    prog = exported(name, fn, args)
    if prog is None:
        return jax.jit(fn)
    call = prog[0]
    return lambda *a: call(*(np.asarray(v) for v in jax.tree.leaves(a)))


#: Exported programs kept on disk: beyond this many, the least recently used go (each
#: change of tandemarm's code makes new keys; a program is 0.1-1 MB).
PROGRAMS_KEPT = 200


def _evict(folder: Path) -> None:
    files = sorted(folder.glob("*.jaxexport"), key=lambda f: f.stat().st_mtime)
    for f in files[:max(0, len(files) - PROGRAMS_KEPT)]:
        try:
            f.unlink()
        except OSError:  # another process removed it first
            pass


def cached_program(name: str, key: str, export: Callable[[], object]) -> Callable:
    """The jitted call of the exported program ``name`` stored under ``key``.

    Looked up in this process, then in :func:`program_dir`; if absent or unreadable,
    ``export()`` traces and lowers it (returns a ``jax.export.Exported``) and it is
    written there (a cache that cannot be written is skipped). The call runs the stored
    program, whose XLA compilation the persistent cache keeps as usual.
    """
    hit = _PROGRAMS.get(key)
    if hit is not None:
        return hit
    from jax import export as jexport

    path = program_dir() / f"{name}-{key[:32]}.jaxexport"
    exp = None
    try:
        with open(path, "rb") as fh:
            head = json.loads(fh.readline())
            blob = fh.read()
        if head.get("key") == key:
            exp = jexport.deserialize(bytearray(blob))
            os.utime(path)  # recently used: the last to be evicted
    except (OSError, ValueError, KeyError, TypeError):
        exp = None
    if exp is None:
        exp = export()
        try:
            from tandemarm.files import atomic_write

            head = json.dumps({"key": key}).encode() + b"\n"
            blob = bytes(exp.serialize())
            atomic_write(path, lambda tmp: tmp.write_bytes(head + blob))
            _evict(path.parent)
        except (OSError, ImportError, ValueError):  # a read-only cache, no flatbuffers, or
            pass  # a pytree JAX cannot serialize: used in this process, not kept
    hit = _PROGRAMS[key] = jax.jit(exp.call)
    return hit


# ------------------------------------------------------------------ fusion fences
def fence(a: jax.Array) -> jax.Array:
    """a + 0·a: the same values (a non-finite entry stays non-finite), but an op with two
    array operands, which XLA:CPU materialises instead of copying the scalar expressions
    behind ``a`` into every fused loop or kernel that reads it (``optimization_barrier``
    does not: it is removed before fusion). Used where a shared, costly expression (the
    aerodynamic wrench, a link rotation, the ducts' inflow) would otherwise be evaluated
    once per consumer (docs/simulation.md, "Speed")."""
    return a + 0.0 * a


def fence_tree(tree):
    """:func:`fence` of a pytree of scalars (or arrays of one broadcast shape): the leaves
    stacked into one array, fenced, and handed back in the tree's structure; the same
    values, one materialised array."""
    import jax.numpy as jnp

    leaves, tdef = jax.tree.flatten(tree)
    arrs = [jnp.asarray(v, dtype=float) for v in leaves]
    shape = jnp.broadcast_shapes(*[a.shape for a in arrs])
    st = fence(jnp.stack([jnp.broadcast_to(a, shape) for a in arrs]))
    return jax.tree.unflatten(tdef, [st[i] for i in range(len(arrs))])

