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

After the stages, a final step writes the HTML report of everything they wrote →
``report.html`` (:mod:`tandemarm.report`; its status is the manifest's ``report``), and
the manifest is written again to list it.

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

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import platform
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from tandemarm import blas, stages
from tandemarm.control.composite import CompositeDesign, retune_for_l1
from tandemarm.control.wbc import design_wbc
from tandemarm.files import write_json
from tandemarm.interrupt import deferred_sigint
from tandemarm.params import load_params, to_dict
from tandemarm.sim.controllers import names as controller_names
from tandemarm.sim.metrics import describe_lost, lost_runs
from tandemarm.sim.scenarios import SCENARIOS, compile_scenarios, run_scenarios
from tandemarm.stages import REFERENCE_TRIMS
from tandemarm.status import FAILED, INTERRUPTED, LOST, OK
from tandemarm.trim import require_flyable
from tandemarm.xla import enable_compilation_cache

__all__ = ["MANIFEST", "REFERENCE_TRIMS", "STAGES", "default_jobs", "reproduce",
           "write_manifest"]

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
    stages.trims(load_params(config), out)


def _stage_audit(config: str | None, out: Path, design_queue=None) -> None:
    print("== audit of the printed matrices and of our model against eq. (19) ==", flush=True)
    stages.audit(load_params(config), out / "audit")


def _design(model: str, config: str | None, out: Path) -> None:
    print(f"== control design on the {model} model ==", flush=True)
    params = None if model == "published" else load_params(config)
    stages.design(model, params, out / f"controller_{model}.json", starts=10, seed=0)


def _stage_design_published(config: str | None, out: Path, design_queue=None) -> None:
    _design("published", config, out)


def _stage_design_ours(config: str | None, out: Path, design_queue=None) -> str:
    _design("ours", config, out)
    return str(out / _DESIGN_FILE)


def _stage_design_wbc(config: str | None, out: Path, design_queue=None) -> None:
    print("== tandemarm's whole-body controller: design and margins ==", flush=True)
    stages.design_wbc(load_params(config), out / _WBC_FILE)


def _stage_scenarios(config: str | None, out: Path, design_queue=None
                     ) -> list[tuple[str, str, str, float]]:
    controllers = controller_names()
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
    stages.scenarios(results, out / "scenarios")
    return lost_runs({n: r.metrics for n, r in results.items()})


_FUNCS: dict[str, Callable[..., Any]] = {
    "trim": _stage_trim, "audit": _stage_audit, "design-published": _stage_design_published,
    "design-ours": _stage_design_ours, "design-wbc": _stage_design_wbc,
    "scenarios": _stage_scenarios,
}

# ------------------------------------------------------------------------------ workers

_QUEUE = None  # the design queue of this worker process (set by _worker_init)


#: Seconds between a worker's checks that its parent is alive.
PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    """Exit this worker at once when its parent dies (re-parented: the out-of-memory killer
    or a SIGKILL took it), instead of running on and writing files nobody asked for."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(INTERRUPTED)


def _worker_init(queue, parent: int) -> None:
    global _QUEUE
    _QUEUE = queue

    # Ctrl-C reaches the whole process group: the parent cancels and ends the workers, so a
    # worker ignores SIGINT instead of printing a traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="parent-watch").start()
    enable_compilation_cache()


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


class _Tee:
    """A text stream writing to several (the console and a stage's log)."""

    def __init__(self, *streams) -> None:
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()


def _serial(config, out: Path, times: dict, failed: dict, results: dict) -> None:
    """Every stage in this process, one after another, each one's output on the console and
    in ``logs/<stage>.log``; a failing stage is reported (its traceback in its log) and the
    next ones still run, as with workers."""
    for name in STAGES:
        log = out / "logs" / f"{name}.log"
        t1 = time.perf_counter()
        with open(log, "w", buffering=1, encoding="utf-8") as f, \
                contextlib.redirect_stdout(_Tee(sys.stdout, f)):
            try:
                results[name] = _FUNCS[name](config, out)
            except (Exception, SystemExit) as err:  # reported below; Ctrl-C passes
                f.write(traceback.format_exc())
                failed[name] = f"{type(err).__name__}: {err}"
                continue
        times[name] = time.perf_counter() - t1
        print(f"[{name}] done in {times[name]:.1f} s", flush=True)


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
    params = load_params(config)  # a bad config fails here, before any worker starts
    require_flyable(params)  # and a vehicle that cannot hover within its limits
    t0 = time.perf_counter()
    started = time.time_ns()
    times: dict[str, float] = {}
    failed: dict[str, str] = {}
    results: dict[str, Any] = {}
    interrupted = False
    try:
        if jobs == 1:
            _serial(config, out, times, failed, results)
        else:
            _parallel(config, out, jobs, times, failed, results)
    except KeyboardInterrupt:
        interrupted = True
    total = time.perf_counter() - t0
    lost = results.get("scenarios") or []
    stage_status = {n: ("done" if n in times else f"failed: {failed[n]}" if n in failed
                        else "interrupted" if interrupted else "not run") for n in STAGES}
    code = (INTERRUPTED if interrupted else FAILED if failed else LOST if lost else OK)
    timing = {"jobs": jobs, "cores": os.cpu_count(), "total_s": total, "stages_s": times,
              "failed": failed, "interrupted": interrupted}
    write_json(out / "logs" / "times.json", timing)
    stale = write_manifest(out, started, params, config, stage_status, code, lost)
    report_path = None
    if not interrupted:
        # the final step, after the stages: the report of everything they wrote (it reads
        # the manifest just written), then the manifest again, listing the report
        t1 = time.perf_counter()
        report_path, report_err = _final_report(out)
        timing["report_s"] = time.perf_counter() - t1
        write_json(out / "logs" / "times.json", timing)
        report_state = "done" if report_err is None else f"failed: {report_err}"
        if report_err is not None:
            print(f"report FAILED: {report_err}")
            code = FAILED
        stale = write_manifest(out, started, params, config, stage_status, code, lost,
                               report=report_state)
    print("stage times [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in times.items())
          + (f"; report {timing['report_s']:.1f}" if "report_s" in timing else ""))
    if report_path is not None:
        print(f"report: {report_path}")
    if stale:
        print(f"{len(stale)} file(s) under {out}/ are not from this run (listed as stale in "
              f"{out / MANIFEST}): {', '.join(stale[:5])}{' …' if len(stale) > 5 else ''}")
    if interrupted:
        print(f"tandemarm reproduce: interrupted after {total:.1f} s; queued stages "
              f"cancelled, running ones ended (exit status {INTERRUPTED})")
        return INTERRUPTED
    if failed or code == FAILED:
        for name, err in failed.items():
            print(f"stage {name} FAILED: {err} (log: {out / 'logs' / (name + '.log')})")
        return FAILED
    print(f"done in {total:.1f} s with {jobs} process"
          f"{'es' if jobs > 1 else ''}; outputs under {out}/ ({out / MANIFEST})")
    if lost:
        runs = describe_lost(lost)
        print(f"{len(lost)} flown run(s) lost control (scenarios/scenarios.md; exit status "
              f"{LOST}): {runs}")
        return LOST
    return OK


#: The manifest of the last run, under the output folder.
MANIFEST = "manifest.json"


def _final_report(out: Path) -> tuple[Path | None, str | None]:
    """The HTML report of the run's outputs (:func:`tandemarm.report.write_report`): its
    path and None, or None and the error (the run's files stay as they are)."""
    from tandemarm.report import write_report  # lazy: plotly, three.js

    try:
        return write_report(out), None
    except Exception as err:  # reported by the caller; the stages' results stand
        return None, f"{type(err).__name__}: {err}"


def write_manifest(out: Path, started_ns: int, params, config: str | None,
                   stage_status: dict[str, str], code: int,
                   lost: list[tuple[str, str, str, float]], *,
                   report: str | None = None) -> list[str]:
    """Write ``out/manifest.json``: every file this run wrote (SHA-256, bytes), each stage's
    status, the exit status, the runs that lost control, the versions, the parameters' hash
    and (``report``) the final report step's status; files under ``out`` older than the run
    are listed as ``stale`` (an earlier run's, not rewritten by this one) and their paths
    returned."""

    files, stale = {}, []
    for f in sorted(p for p in out.rglob("*") if p.is_file()):
        rel = f.relative_to(out).as_posix()
        if rel == MANIFEST:
            continue
        if f.stat().st_mtime_ns < started_ns:
            stale.append(rel)
            continue
        files[rel] = {"sha256": hashlib.sha256(f.read_bytes()).hexdigest(),
                      "bytes": f.stat().st_size}

    def ver(pkg: str) -> str | None:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return None

    blob = json.dumps(to_dict(params), sort_keys=True, default=str).encode()
    manifest = {
        "started_unix_s": started_ns / 1e9, "finished_unix_s": time.time(),
        "exit_status": code, "stages": stage_status, "config": config,
        "parameters_sha256": hashlib.sha256(blob).hexdigest(),
        "lost_control": [{"scenario": n, "run": lab, "controller": c, "time_s": t}
                         for n, lab, c, t in lost],
        "versions": {"python": platform.python_version(),
                     **{p: ver(p) for p in ("tandemarm", "jax", "jaxlib", "numpy", "scipy",
                                            "control", "slycot")}},
        # the designs depend on the BLAS kernels' rounding (tandemarm.blas)
        "blas": {"kernels": blas.kernel(),
                 "pinned": blas.pinned() is None, "not_pinned_because": blas.pinned()},
        "files": files, "stale": stale}
    if report is not None:
        manifest["report"] = report
    write_json(out / MANIFEST, manifest)
    return stale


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


def _parallel(config, out: Path, jobs: int, times: dict, failed: dict, results: dict
              ) -> None:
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
    with _environ(_WORKER_THREADS):
        ex = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                                 initargs=(queue, os.getpid()))
    try:
        futs: dict[Future, str] = {ex.submit(_in_worker, n, config, str(out)): n
                                   for n in _PARALLEL_ORDER}
        pending = set(futs)
        with deferred_sigint() as check:  # Ctrl-C raises here, never inside wait()
            while pending:
                check()
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for name in _PARALLEL_ORDER:
                    show(name)
                for fut in done:
                    name = futs[fut]
                    show(name, final=True)
                    err = fut.exception()
                    if err is None:
                        results[name], times[name] = fut.result()
                        print(f"[{name:<{width}}] done in {times[name]:.1f} s", flush=True)
                    else:
                        failed[name] = f"{type(err).__name__}: {err}"
                    if name == "design-ours":
                        queue.put(results.get(name))  # the design's path, or None: it failed
    except BaseException:  # Ctrl-C (or any error here): nothing may run on after us
        _stop_workers(ex)
        raise
    ex.shutdown(wait=True)


def _stop_workers(ex: ProcessPoolExecutor, grace_s: float = 2.0) -> None:
    """Cancel the queued stages and end the running ones: SIGTERM to every worker, SIGKILL
    to any still alive after ``grace_s``."""
    ex.shutdown(wait=False, cancel_futures=True)
    procs = mp.active_children()
    for p in procs:
        p.terminate()
    t_end = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, t_end - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)
