"""``tandemarm reproduce``, the project's main job: every stage of the study, to files.

Stages and what each writes under the output folder:

``trim``
    hover trims of :data:`REFERENCE_TRIMS` → ``trim.json``;
``audit``
    checks of the printed matrices, our model against eq. (19), grey-box calibration →
    ``audit/``;
``design-published``, ``design-ours``
    structured H∞ inner loop and outer PD on eq. (19) as printed / on our hover Jacobian →
    ``controller_published.json``, ``controller_ours.json`` (+ margin plots; ``design-ours``
    also writes ``controller_ours.composite.json``, the composite design the scenarios fly);
``scenarios``
    the simulation study of section 4 and scenario 4 with every registered controller (BC,
    AC, AC retuned, tandemarm's whole-body controller), seed 0, sensor noise on →
    ``scenarios/``;
``design-wbc``
    tandemarm's whole-body controller and the stability margins of its sampled loop →
    ``controller_wbc.json``.

The one dependency: ``scenarios`` flies the controller of ``design-ours``. With ``jobs = 1``
the stages run one after another in this process. With ``jobs ≥ 2`` (the default on a
machine with two cores or more) they run in worker processes: most of the work is
single-threaded (Python tracing, XLA compilation, the H∞ optimizer, matplotlib), so two
processes use two cores. The ``scenarios`` worker compiles its closed loop ahead of the
design (:func:`tandemarm.sim.scenarios.compile_scenarios`: a compiled program depends on
shapes only) while another worker designs the controller, then waits for it. Each stage's
console output goes to ``logs/<stage>.log`` and, line by line under its name, to the console;
``logs/times.json`` has the seconds of each stage and of the whole job.
Results are the same either way: every stage is deterministic and none reads another's
output but ``scenarios`` (the design, passed exactly as its JSON).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["REFERENCE_TRIMS", "STAGES", "default_jobs", "reproduce"]

REFERENCE_TRIMS = (  # (posture [deg], payload [kg]) reported by `reproduce`
    ((0.0, 90.0, 0.0), 0.0),
    ((0.0, 90.0, 0.0), 0.1),
    ((0.0, 90.0, 0.0), 0.5),
    ((0.0, 60.0, -30.0), 0.0),
    ((30.0, 90.0, -45.0), 0.1),
)

#: Stage names in the order a serial run takes them.
STAGES = ("trim", "audit", "design-published", "design-ours", "design-wbc", "scenarios")
#: The order stages are handed to worker processes: the longest chain first (the scenario
#: worker compiles while ``design-ours`` runs), then the independent stages.
_PARALLEL_ORDER = ("scenarios", "design-ours", "trim", "audit", "design-published",
                   "design-wbc")
_DESIGN_FILE = "controller_ours.composite.json"
_WBC_FILE = "controller_wbc.json"
#: BLAS/OpenMP threads of the worker processes (unless set already): the design's matrices
#: are tiny (≤ 40×40), and threaded BLAS on them, next to XLA's threads in the other worker,
#: made the H∞ synthesis about 2× slower on the 2-core machine (64 s against 30 s for its 10
#: starts, two runs minutes apart).
_WORKER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def default_jobs() -> int:
    """Worker processes by default: one per core, at most 3 (5 stages, one dependency)."""
    return max(1, min(3, os.cpu_count() or 1))


# ------------------------------------------------------------------------------ stages


def _stage_trim(config: str | None, out: Path, design_queue=None) -> None:
    from tandemarm.cli import _print_trim, _trim_record
    from tandemarm.params import load_params
    from tandemarm.trim import hover_trim

    params = load_params(config)
    records = []
    t0 = time.perf_counter()
    for k, (q, m) in enumerate(REFERENCE_TRIMS, 1):
        print(f"[{k}/{len(REFERENCE_TRIMS)}] trim at posture {q} deg, payload {m} kg",
              flush=True)
        rec = _trim_record(hover_trim(params, np.radians(q), m), params)
        records.append(rec)
        _print_trim(rec)
    path = out / "trim.json"
    path.write_text(json.dumps(records, indent=2))
    print(f"wrote {path} ({time.perf_counter() - t0:.1f} s)", flush=True)


def _stage_audit(config: str | None, out: Path, design_queue=None) -> None:
    from tandemarm.cli import _cmd_audit

    print("== audit of the printed matrices and of our model against eq. (19) ==", flush=True)
    _cmd_audit(argparse.Namespace(config=config, out=str(out / "audit"), no_calibrate=False))


def _design(model: str, config: str | None, out: Path) -> None:
    from tandemarm.cli import _cmd_design

    print(f"== control design on the {model} model ==", flush=True)
    _cmd_design(argparse.Namespace(model=model, config=config, starts=10, seed=0,
                                   out=str(out / f"controller_{model}.json")))


def _stage_design_published(config: str | None, out: Path, design_queue=None) -> None:
    _design("published", config, out)


def _stage_design_ours(config: str | None, out: Path, design_queue=None) -> str:
    _design("ours", config, out)
    return str(out / _DESIGN_FILE)


def _stage_design_wbc(config: str | None, out: Path, design_queue=None) -> None:
    from tandemarm.cli import _cmd_design_wbc

    print("== tandemarm's whole-body controller: design and margins ==", flush=True)
    _cmd_design_wbc(argparse.Namespace(config=config, out=str(out / _WBC_FILE),
                                       both_models=False))


def _stage_scenarios(config: str | None, out: Path, design_queue=None) -> None:
    from tandemarm.cli import _write_scenarios
    from tandemarm.control.composite import CompositeDesign, retune_for_l1
    from tandemarm.control.wbc import design_wbc
    from tandemarm.params import load_params
    from tandemarm.sim.controllers import names
    from tandemarm.sim.scenarios import SCENARIOS, compile_scenarios, run_scenarios

    controllers = names()
    print(f"== closed-loop scenarios {', '.join(SCENARIOS)} (section 4 and ours), "
          f"{', '.join(controllers)}, seed 0, sensor noise on ==", flush=True)
    params = load_params(config)
    say = lambda s: print(f"  {s}", flush=True)  # noqa: E731
    if design_queue is not None:  # a worker: compile now, fly the designs when they come
        dt = compile_scenarios(SCENARIOS, params, controllers=controllers, seed=0, noise=True,
                               progress=say)
        say(f"compiled in {dt:.1f} s; designing the whole-body controller")
        wbc = design_wbc(params, progress=say)
        say("waiting for the paper's controller (stage design-ours)")
        path = design_queue.get()
        if path is None:
            raise RuntimeError("stage design-ours failed: no controller to fly")
        composite = CompositeDesign.from_json(Path(path).read_text())
    else:
        wbc = design_wbc(params, progress=say)
        composite = CompositeDesign.from_json((out / _DESIGN_FILE).read_text())
    designs = {"bc": composite, "ac": composite, "ac-rt": retune_for_l1(composite, progress=say),
               "wbc": wbc}
    results = run_scenarios(SCENARIOS, params, controllers=controllers, gains="ours",
                            seed=0, noise=True, designs=designs, progress=say)
    _write_scenarios(results, out / "scenarios")


_FUNCS: dict[str, Callable[..., Any]] = {
    "trim": _stage_trim, "audit": _stage_audit, "design-published": _stage_design_published,
    "design-ours": _stage_design_ours, "design-wbc": _stage_design_wbc,
    "scenarios": _stage_scenarios,
}

# ------------------------------------------------------------------------------ workers

_QUEUE = None  # the design queue of this worker process (set by _worker_init)


def _worker_init(queue) -> None:
    global _QUEUE
    _QUEUE = queue
    from tandemarm.cli import _enable_cache

    _enable_cache()


def _in_worker(name: str, config: str | None, out: str) -> tuple[Any, float]:
    """Run stage ``name`` with its console output in ``out/logs/<name>.log``."""
    log = Path(out) / "logs" / f"{name}.log"
    t0 = time.perf_counter()
    with open(log, "w", buffering=1, encoding="utf-8") as f, contextlib.redirect_stdout(f):
        try:
            result = _FUNCS[name](config, Path(out), _QUEUE)
        except BaseException:
            f.write(traceback.format_exc())
            raise
    return result, time.perf_counter() - t0


class _Tail:
    """New complete lines of a growing text file."""

    def __init__(self, path: Path) -> None:
        self.path, self.pos, self.buf = path, 0, ""

    def lines(self, final: bool = False) -> list[str]:
        try:
            with open(self.path, encoding="utf-8", errors="replace") as f:
                f.seek(self.pos)
                chunk = f.read()
                self.pos = f.tell()
        except FileNotFoundError:
            return []
        self.buf += chunk
        *done, self.buf = self.buf.split("\n")
        if final and self.buf:
            done, self.buf = [*done, self.buf], ""
        return done


def reproduce(config: str | None = None, out: str | os.PathLike[str] = "out", *,
              jobs: int | None = None) -> int:
    """Run every stage (module docstring); returns the exit status (0: all stages done).

    Parameters
    ----------
    config : str, optional
        TOML parameter file merged over the defaults.
    out : path
        Output folder.
    jobs : int, optional
        Worker processes (default :func:`default_jobs`); 1 runs the stages in this process.
    """
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs = {jobs}: must be ≥ 1")
    out = Path(out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    from tandemarm.params import load_params

    load_params(config)  # a bad config fails here, before any worker starts
    t0 = time.perf_counter()
    times: dict[str, float] = {}
    failed: dict[str, str] = {}
    if jobs == 1:
        for name in STAGES:
            t1 = time.perf_counter()
            _FUNCS[name](config, out)
            times[name] = time.perf_counter() - t1
    else:
        _parallel(config, out, jobs, times, failed)
    total = time.perf_counter() - t0
    (out / "logs" / "times.json").write_text(json.dumps(
        {"jobs": jobs, "cores": os.cpu_count(), "total_s": total, "stages_s": times,
         "failed": failed}, indent=2))
    print("stage times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
    if failed:
        for name, err in failed.items():
            print(f"stage {name} FAILED: {err} (log: {out / 'logs' / (name + '.log')})")
        return 1
    print(f"done in {total:.1f} s with {jobs} process"
          f"{'es' if jobs > 1 else ''}; outputs under {out}/")
    return 0


@contextlib.contextmanager
def _environ(defaults: dict[str, str]):
    """Set these environment variables where unset (inherited by processes started inside),
    and restore the environment after."""
    added = [k for k in defaults if k not in os.environ]
    os.environ.update({k: defaults[k] for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _parallel(config, out: Path, jobs: int, times: dict, failed: dict) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # JAX is multithreaded: never fork it
    queue = ctx.Queue()
    tails = {n: _Tail(out / "logs" / f"{n}.log") for n in _PARALLEL_ORDER}
    for n in _PARALLEL_ORDER:
        (out / "logs" / f"{n}.log").unlink(missing_ok=True)
    width = max(map(len, _PARALLEL_ORDER))

    def show(name: str, final: bool = False) -> None:
        for line in tails[name].lines(final):
            print(f"[{name:<{width}}] {line}", flush=True)

    print(f"running {len(STAGES)} stages on {jobs} worker processes; each stage's output: "
          f"{out / 'logs'}/<stage>.log", flush=True)
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                               initargs=(queue,))
    with _environ(_WORKER_THREADS), pool as ex:
        futs: dict[Future, str] = {ex.submit(_in_worker, n, config, str(out)): n
                                   for n in _PARALLEL_ORDER}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for name in _PARALLEL_ORDER:
                show(name)
            for fut in done:
                name = futs[fut]
                show(name, final=True)
                err = fut.exception()
                if err is None:
                    result, times[name] = fut.result()
                    print(f"[{name:<{width}}] done in {times[name]:.1f} s", flush=True)
                else:
                    failed[name] = f"{type(err).__name__}: {err}"
                    result = None
                if name == "design-ours":
                    queue.put(result)  # the path of the design, or None: it failed
