"""Running a campaign (issue 17): batches on Dask, rows as batches finish, resumable.

:func:`run_campaign` designs each controller once on the nominal vehicle, splits every
controller's runs into batches of ``batch_size`` consecutive indices and flies them
(:func:`tandemarm.campaign.batch.fly_batch`):

* in this process (``workers=0``), its runs one per core at once and one more (a batch in
  lanes, :data:`tandemarm.campaign.batch.EXTRA_LANES`), or
* on a Dask cluster: a ``LocalCluster`` of ``workers`` single-threaded worker processes by
  default, each flying its share of the cores' runs at once and one more, or any running
  scheduler (``scheduler="tcp://HOST:PORT"``), whose workers fly two runs per task and as
  many tasks at once as they have threads. The campaign and the designs are sent to the
  workers once; each worker compiles the run's shape once (the on-disk compilation cache,
  :func:`tandemarm.xla.cache_dir`, is shared by the processes of one machine) and flies
  batch after batch.

The driver writes each finished batch as one Parquet part (a temporary file renamed, so a
part is whole or absent) with the trajectories it keeps, then reports runs done / total, runs
per second and the time left. Killed at any point and started again with the same
specification and directory, the campaign flies only the runs no part holds, in the same
batches (the batch size is the directory's, :mod:`tandemarm.campaign.schema`): every run
is in the final dataset exactly once, with the values an uninterrupted campaign gives. A
different specification against an existing directory is refused.

When every run is done the worst runs of each controller (by the mission's primary metric,
:data:`~tandemarm.campaign.schema.PRIMARY`) are flown again to keep their trajectories (a
run is a function of the specification and its index), and ``runs.parquet`` is written.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm.campaign.schema import BATCH_SIZE, KEEP_SAMPLE, KEEP_WORST, PRIMARY
from tandemarm.campaign.spec import Campaign

__all__ = ["CampaignDirError", "CampaignResult", "local_cluster", "read_rows", "run_campaign"]

MANIFEST = "campaign.json"
PARTS = "parts"
TRAJ = "traj"
RUNS = "runs.parquet"


class CampaignDirError(ValueError):
    """The output directory belongs to another campaign, or is not a campaign's."""


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did: the directory, runs in it / expected (per controller
    × runs), runs flown by this call, lost and diverged and errored rows, wall seconds."""

    out: Path
    done: int
    total: int
    flown: int
    lost: int
    diverged: int
    errors: int
    seconds: float

    @property
    def complete(self) -> bool:
        """Every run of every controller has its row."""
        return self.done == self.total


def _manifest(campaign: Campaign, batch_size: int) -> dict[str, Any]:
    import tandemarm

    return {"digest": campaign.digest, "source": campaign.source, "batch_size": batch_size,
            "mission": campaign.mission, "controllers": list(campaign.controllers),
            "runs": campaign.runs, "tandemarm": getattr(tandemarm, "__version__", "")}


def _prepare_dir(campaign: Campaign, out: Path, batch_size: int,
                 say: Callable[[str], None]) -> int:
    """Check or create ``out``; the batch size to use (the directory's on a resume)."""
    man = out / MANIFEST
    if man.exists():
        try:
            old = json.loads(man.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise CampaignDirError(f"{man}: unreadable ({err}); not a campaign directory "
                                   "this version wrote") from None
        if old.get("digest") != campaign.digest:
            raise CampaignDirError(
                f"{out} holds another campaign (its specification's digest "
                f"{str(old.get('digest'))[:12]}…, this one's {campaign.digest[:12]}…): "
                "a campaign directory belongs to one specification; give another --out, or "
                "remove the directory to start over")
        for d in (out / PARTS, out / TRAJ):  # what a killed writer left half-written
            for tmp in d.glob(".*.tmp*"):
                tmp.unlink(missing_ok=True)
        bs = int(old.get("batch_size", batch_size))
        if bs != batch_size:
            say(f"resuming with the directory's batch size {bs} (asked {batch_size}): the "
                "runs keep their batches")
        return bs
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CampaignDirError(f"{out} exists and is not a campaign directory (no {MANIFEST}); "
                               "give an empty or new directory")
    out.mkdir(parents=True, exist_ok=True)
    _atomic_text(man, json.dumps(_manifest(campaign, batch_size), indent=1, default=str))
    return batch_size


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _part_name(controller: str, first: int) -> str:
    return f"{controller}-{first:07d}.parquet"


def _traj_name(controller: str, index: int) -> str:
    return f"{TRAJ}/{controller}-{index:07d}.npz"


def read_rows(out: str | Path) -> list[dict[str, Any]]:
    """Every row of the parts in ``out`` (a finished or partial campaign), as dicts, sorted
    by controller then index."""
    import pyarrow.parquet as pq

    parts = sorted((Path(out) / PARTS).glob("*.parquet"))
    rows: list[dict[str, Any]] = []
    for p in parts:
        rows.extend(pq.read_table(p).to_pylist())
    return sorted(rows, key=lambda r: (str(r["controller"]), int(r["index"])))


def _write_part(out: Path, batch_out, keep_dir: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    for idx, rec in batch_out.trajectories.items():  # the trajectories first: a part's
        rel = _traj_name(batch_out.controller, idx)   # traj_file always exists
        path = out / rel
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **rec)
        os.replace(tmp, path)
        for r in batch_out.rows:
            if r["index"] == idx:
                r["traj_file"] = rel
    first = min(int(r["index"]) for r in batch_out.rows)
    path = keep_dir / _part_name(batch_out.controller, first)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(pa.Table.from_pylist(batch_out.rows), tmp)
    os.replace(tmp, path)


def _chunks(indices: list[int], size: int) -> Iterable[list[int]]:
    for k in range(0, len(indices), size):
        yield indices[k:k + size]


def _batches(campaign: Campaign, done: set[tuple[str, int]], batch_size: int
             ) -> list[tuple[str, list[int]]]:
    """The missing runs in their batches: batch k of a controller is indices
    [k·size, (k+1)·size), so a resumed campaign flies the same batches; batch k of every
    controller before batch k + 1 (a process builds each run's mission once,
    :func:`tandemarm.campaign.batch.fly_batch`)."""
    out = []
    for k in range(0, campaign.runs, batch_size):
        for c in campaign.controllers:
            chunk = [i for i in range(k, min(k + batch_size, campaign.runs))
                     if (c, i) not in done]
            if chunk:
                out.append((c, chunk))
    return out


def _keep(chunk: list[int]) -> set[int]:
    return {i for i in chunk if i < KEEP_SAMPLE}


#: The Dask setting that has a nanny start its worker with ``MALLOC_TRIM_THRESHOLD_=65536``
#: (distributed's default, against memory fragmentation in long-lived workers). Setting that
#: variable at all turns off glibc's dynamic mmap threshold, so every large array a run
#: allocates (its trajectory and signals, several MB) is mapped and unmapped again and its
#: pages faulted in afresh: a scenario-2 run then costs 67-69 ms of one core against 54-58
#: ms without it (two plain processes of 2 lanes each, 160 runs each, 2 cores; a two-worker
#: LocalCluster with it: 65 ms, 1,742-1,843 simulated s per s). The local cluster a campaign
#: starts leaves the variable out, so its workers allocate as this process does (its memory
#: stays bounded by the batch, benchmarks/bench_campaign.py); a variable the user exported
#: still reaches the workers, and a scheduler's workers (``--scheduler``) keep their own
#: settings.
_TRIM_KEY = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"



def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes, started
    without distributed's ``MALLOC_TRIM_THRESHOLD_`` (:data:`_TRIM_KEY`); close it after use."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({_TRIM_KEY: None}):  # None: the nanny leaves the variable out
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=40)


class _Executor:
    """Runs :func:`~tandemarm.campaign.batch.fly_batch` tasks in this process or on Dask."""

    def __init__(self, campaign: Campaign, designs: dict[str, Any], workers: int,
                 scheduler: str | None, say: Callable[[str], None]):
        self.campaign, self.designs, self.say = campaign, designs, say
        self.client = self.cluster = None
        # cores a task keeps busy (a batch in lanes, fly_batch: one lane more than these):
        # this process's cores; a local cluster's worker its share of them; a scheduler's
        # worker one per task (it runs as many tasks at once as it has threads)
        from tandemarm.xla import threads

        self.threads = (None if scheduler is None and workers == 0 else
                        1 if scheduler is not None else max(1, threads() // workers))
        if scheduler is None and workers == 0:
            return
        try:
            from dask.distributed import Client
        except ImportError as err:  # pragma: no cover - a dependency of the project
            raise RuntimeError(f"Dask is not installed ({err}); pip install "
                               "'dask[distributed]', or run in this process (--workers 0)"
                               ) from None
        if scheduler is not None:
            say(f"connecting to the Dask scheduler at {scheduler}")
            self.client = Client(scheduler, timeout="30s")
        else:
            say(f"starting a local Dask cluster of {workers} worker process"
                f"{'es' if workers > 1 else ''} (one thread each)")
            self.cluster = local_cluster(workers)
            self.client = Client(self.cluster)
        nw = len(self.client.scheduler_info().get("workers", {}))
        say(f"Dask: {nw} worker{'s' if nw != 1 else ''} at {self.client.scheduler.address}")
        self._camp = self.client.scatter(campaign, broadcast=True)
        self._designs = {c: self.client.scatter(d, broadcast=True) for c, d in designs.items()}

    def run(self, tasks: list[tuple[str, list[int], set[int]]], batch_size: int):
        """Yield each task's :class:`~tandemarm.campaign.batch.BatchOut` as it finishes."""
        from tandemarm.campaign.batch import fly_batch

        if self.client is None:
            for c, chunk, keep in tasks:
                yield fly_batch(self.campaign, c, self.designs[c], chunk, batch_size, keep=keep,
                                threads=self.threads)
            return
        from dask.distributed import as_completed

        futs = [self.client.submit(fly_batch, self._camp, c, self._designs[c], chunk,
                                   batch_size, keep=keep, threads=self.threads, pure=False)
                for c, chunk, keep in tasks]
        try:
            for f in as_completed(futs):
                yield f.result()
        finally:
            for f in futs:
                f.cancel()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _worst(rows: list[dict[str, Any]], controller: str, metric: str) -> list[int]:
    vals = [(float(r[metric]), int(r["index"])) for r in rows
            if r["controller"] == controller and not r["error"] and not math.isnan(
                float(r[metric]))]
    vals.sort(key=lambda v: (-v[0], v[1]))
    return [i for _, i in vals[:KEEP_WORST]]


def _finish(campaign: Campaign, out: Path, executor: _Executor, batch_size: int,
            say: Callable[[str], None]) -> list[dict[str, Any]]:
    """Keep the worst runs' trajectories (flown again) and write ``runs.parquet``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = read_rows(out)
    metric = PRIMARY[campaign.mission]
    tasks = []
    for c in campaign.controllers:
        need = [i for i in _worst(rows, c, metric) if not (out / _traj_name(c, i)).exists()]
        tasks += [(c, chunk, set(chunk)) for chunk in _chunks(sorted(need), batch_size)]
    if tasks:
        say(f"flying the worst runs again to keep their trajectories (by {metric}): "
            + "; ".join(f"{c} {chunk}" for c, chunk, _ in tasks))
        for b in executor.run(tasks, batch_size):
            for idx, rec in b.trajectories.items():
                path = out / _traj_name(b.controller, idx)
                tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
                np.savez_compressed(tmp, **rec)
                os.replace(tmp, path)
    for r in rows:
        rel = _traj_name(r["controller"], int(r["index"]))
        if not r["traj_file"] and (out / rel).exists():
            r["traj_file"] = rel
    tmp = out / f".{RUNS}.{os.getpid()}.tmp"
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    os.replace(tmp, out / RUNS)
    return rows


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    return f"{s / 60:.1f} min" if s >= 120 else f"{s:.0f} s"


def run_campaign(campaign: Campaign, out: str | Path, *, workers: int = 2,
                 scheduler: str | None = None, batch_size: int = BATCH_SIZE,
                 designs: dict[str, Any] | None = None,
                 progress: Callable[[str], None] | None = None) -> CampaignResult:
    """Fly every missing run of ``campaign`` into directory ``out`` (module docstring).

    Parameters
    ----------
    campaign : Campaign
        The checked specification (:func:`tandemarm.campaign.spec.load_campaign`).
    out : path
        The campaign directory (created; an existing one must hold this campaign).
    workers : int
        Worker processes of the local Dask cluster; 0 flies in this process.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``) instead of a local cluster.
    batch_size : int
        Runs per batch: one task, one Parquet part (a resumed campaign keeps its directory's).
    designs : dict controller → design, optional
        Designs to use instead of designing (or loading from the cache) on the nominal vehicle.
    progress : callable(str), optional
        Receives the progress lines.

    Returns
    -------
    CampaignResult

    Raises
    ------
    CampaignDirError
        ``out`` belongs to another specification or is not a campaign directory.
    """
    from tandemarm.sim.controllers import designs_for

    t0 = time.perf_counter()
    say = progress or (lambda s: None)
    if not (isinstance(batch_size, int) and 1 <= batch_size <= 4096):
        raise ValueError(f"batch_size = {batch_size!r}: allowed integers 1 … 4096")
    if not (isinstance(workers, int) and 0 <= workers <= 256):
        raise ValueError(f"workers = {workers!r}: allowed integers 0 … 256 (0: this process)")
    out = Path(out)
    batch_size = _prepare_dir(campaign, out, batch_size, say)
    (out / PARTS).mkdir(exist_ok=True)
    (out / TRAJ).mkdir(exist_ok=True)
    total = campaign.runs * len(campaign.controllers)
    done = {(str(r["controller"]), int(r["index"])) for r in read_rows(out)}
    batches = _batches(campaign, done, batch_size)
    say(f"campaign {campaign.name or campaign.mission!r}: mission {campaign.mission}, "
        f"controllers {', '.join(campaign.controllers)}, {campaign.runs} runs each; "
        f"{len(done)} of {total} done, {len(batches)} batch{'es' if len(batches) != 1 else ''}"
        f" of up to {batch_size} to fly")
    say("designing the controllers on the nominal vehicle (or loading them from the cache)")
    designs = designs_for(campaign.controllers, campaign.nominal, "ours", designs,
                          progress=lambda s: say("  " + s))
    executor = _Executor(campaign, designs, workers if scheduler is None else 0, scheduler, say)
    flown = 0
    try:
        t1 = time.perf_counter()
        tasks = [(c, chunk, _keep(chunk)) for c, chunk in batches]
        if tasks:
            say("flying (the first batches compile the loop: 5-15 s per process)")
        sim_s = 0.0
        for b in executor.run(tasks, batch_size):
            _write_part(out, b, out / PARTS)
            flown += len(b.rows)
            sim_s += b.simulated_s
            wall = time.perf_counter() - t1
            left = (total - len(done) - flown) * wall / flown
            say(f"{len(done) + flown}/{total} runs ({flown / wall:.2f} runs/s, "
                f"{sim_s / wall:.0f} simulated s per s, {_fmt_s(left)} left)")
        rows = read_rows(out)
        if len(rows) == total:
            rows = _finish(campaign, out, executor, batch_size, say)
    finally:
        executor.close()
    res = CampaignResult(out, len(rows), total, flown,
                         lost=sum(bool(r["lost"]) for r in rows),
                         diverged=sum(bool(r["diverged"]) for r in rows),
                         errors=sum(bool(r["error"]) for r in rows),
                         seconds=time.perf_counter() - t0)
    say(f"{res.done}/{res.total} runs in {out} ({res.lost} lost control, {res.diverged} "
        f"diverged, {res.errors} could not be flown); {res.seconds:.1f} s")
    return res
