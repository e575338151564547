"""The whole-body controller's targets (issue 13) flown as campaigns (issue 17).

``tandemarm targets`` flies every scenario over a range of seeds (sensor noise on; scenario
3.3 also in moderate turbulence, reported without a bound) and, with ``--robustness``, every
corner of :data:`tandemarm.sim.targets.CORNERS` (the controllers keep their nominal design;
each vehicle starts from its own hover trim). Each of these is one campaign
(:mod:`tandemarm.campaign.runner`) built here as data:

* **seeds**: mission M, ``seeds = "index"`` from the first seed, one run per seed (run i
  flies the noise, joint motion and gusts of ``tandemarm scenario M --seed first + i``);
  a list of seeds with gaps is one campaign per contiguous range;
* **corners**: mission M, ``design = "grid"`` over the corners (every quantity of
  :data:`~tandemarm.sim.targets.CORNERS` a relative choice of ±its bound), ``seeds =
  "fixed"`` (every corner flies the same seed).

So the table comes from the same engine as every other multi-seed figure: batched, on Dask
(``workers``), one Parquet row per run, and resumable. Each campaign has its own directory
under ``OUT/campaigns/`` named by its mission and its specification's digest: a ``targets``
run killed at any point and started again with the same arguments flies only what is
missing, and other arguments make other directories beside it.

:func:`values_from_rows` turns the rows into the figures of :data:`tandemarm.sim.targets.
TARGETS` (one dict per seed or corner), which :func:`tandemarm.sim.targets.render_targets`
tabulates. A row's figures are those of :func:`tandemarm.sim.targets.target_values` on the
same run (``tests/test_campaign_targets.py``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from tandemarm.campaign.spec import Campaign, parse_campaign
from tandemarm.params import Params
from tandemarm.sim.scenarios import SCENARIOS
from tandemarm.sim.targets import CORNERS

__all__ = ["MODERATE", "ROW_TARGETS", "corner_campaign", "run_targets", "seed_campaign",
           "seed_ranges", "values_from_rows"]

#: Label of scenario 3.3 flown in moderate turbulence (reported, no bound).
MODERATE = "3.3 moderate"

#: Row column → target key (:data:`tandemarm.sim.targets.TARGETS`), per mission label.
ROW_TARGETS: dict[str, dict[str, str]] = {
    "1": {"t5_x_s": "1 x", "t5_y_s": "1 y", "t5_z_s": "1 z", "t5_psi_s": "1 psi",
          "overshoot_pct": "1 overshoot", "steady_error_m": "1 ss"},
    "2": {"rmse_x_m": "2 x", "rmse_y_m": "2 y", "rmse_z_m": "2 z", "rmse_psi_deg": "2 psi",
          "governor_share": "2 governor"},
    "3.1": {"ee_max_m": "3.1 max", "ee_rms_m": "3.1 rms"},
    "3.2": {"ee_max_m": "3.2 max", "ee_rms_m": "3.2 rms"},
    "3.3": {"ee_max_m": "3.3 max", "ee_rms_m": "3.3 rms", "gust_side_max_m_s": "3.3 side gust"},
    MODERATE: {"ee_max_m": "3.3 moderate max", "ee_rms_m": "3.3 moderate rms"},
    "4": {"push_max_m": "4 displacement", "push_recovery_s": "4 recovery"},
}


def _mission(label: str) -> tuple[str, str]:
    """(scenario, gust severity) of a mission label."""
    return ("3.3", "moderate") if label == MODERATE else (label, "light")


def _campaign(raw: dict[str, Any], params: Params, config: str | None) -> Campaign:
    camp = parse_campaign(raw)
    # the nominal vehicle is the one the caller flies (its --config): the digest holds it
    return dataclasses.replace(camp, nominal=params, config=config)


def seed_ranges(seeds: Sequence[int]) -> list[tuple[int, int]]:
    """``seeds`` (sorted, each once) as contiguous ranges ``(first, count)``."""
    out: list[tuple[int, int]] = []
    for s in sorted({int(v) for v in seeds}):
        if out and out[-1][0] + out[-1][1] == s:
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((s, 1))
    return out


def seed_campaign(label: str, first: int, count: int, controllers: Sequence[str],
                  params: Params, config: str | None = None) -> Campaign:
    """Mission ``label`` (a scenario, or :data:`MODERATE`) flown over seeds ``first`` …
    ``first + count − 1``, sensor noise on, by ``controllers``."""
    scenario, gust = _mission(label)
    return _campaign({"campaign": {
        "name": f"targets {label}, seeds {first}:{first + count}", "mission": scenario,
        "controllers": list(controllers), "runs": int(count), "seeds": "index",
        "first_seed": int(first), "noise": True, "gust": gust}}, params, config)


def corner_campaign(label: str, seed: int, controllers: Sequence[str], params: Params,
                    config: str | None = None) -> Campaign:
    """Mission ``label`` flown once at every corner of :data:`CORNERS` (seed ``seed``)."""
    scenario, gust = _mission(label)
    return _campaign({
        "campaign": {"name": f"targets {label}, model-error corners, seed {seed}",
                     "mission": scenario, "controllers": list(controllers),
                     "design": "grid", "seeds": "fixed", "first_seed": int(seed),
                     "noise": True, "gust": gust},
        "uncertain": {name: {"dist": "choice", "relative": True, "values": [-rel, rel]}
                      for name, rel in CORNERS.items()}}, params, config)


def values_from_rows(rows_by_label: Mapping[str, Sequence[Mapping[str, Any]]],
                     controller: str) -> list[dict[str, float]]:
    """The figures of :data:`tandemarm.sim.targets.TARGETS` per run index (a seed or a
    corner) from campaign rows, ``rows_by_label[label]`` the rows of one mission.

    ``lost`` counts the missions lost in light conditions (every label but
    :data:`MODERATE`), ``3.3 moderate lost`` that one. A figure a row does not have (NaN: a
    run that could not be flown, or a mission without it) is left out of that run's dict.
    """
    by_index: dict[int, dict[str, float]] = {}
    for label, rows in rows_by_label.items():
        cols = ROW_TARGETS[label]
        lost_key = "3.3 moderate lost" if label == MODERATE else "lost"
        for r in rows:
            if r["controller"] != controller:
                continue
            v = by_index.setdefault(int(r["index"]), {"lost": 0.0})
            if label == MODERATE:
                v.setdefault(lost_key, 0.0)
            if r.get("error"):
                continue
            v[lost_key] = v.get(lost_key, 0.0) + (1.0 if r["lost"] else 0.0)
            for col, key in cols.items():
                x = r.get(col)
                if x is not None and not (isinstance(x, float) and math.isnan(x)):
                    v[key] = float(x)
    return [by_index[i] for i in sorted(by_index)]


def run_targets(seeds: Sequence[int], controllers: Sequence[str], params: Params, out: Path,
                *, names: Sequence[str] | None = None, corners: bool = False,
                corner_seed: int = 0, corner_controllers: Sequence[str] = ("wbc",),
                designs: Mapping[str, Any] | None = None, workers: int = 2,
                config: str | None = None,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fly the targets' campaigns (module docstring) into ``out/campaigns/``.

    Parameters
    ----------
    seeds : the seeds of the per-seed table.
    controllers : the controllers of that table.
    params : the nominal vehicle (the controllers are designed on it).
    out : folder; each campaign's directory is ``out/campaigns/<label>-<digest>``.
    names : the scenarios to fly (default every one; "3.3" adds :data:`MODERATE`).
    corners : also fly every model-error corner (``corner_seed``, ``corner_controllers``).
    designs : controller → design, used instead of the default designs.
    workers : Dask worker processes (0: in this process).
    config : the parameter file ``params`` was read from (recorded in the campaigns).

    Returns
    -------
    dict
        ``"seeds"``: {controller: [figures per seed]}; ``"seed_list"``; with ``corners``,
        ``"corners"``: [{"draw": {quantity: fraction}, "values": {controller: figures}}];
        ``"campaigns"``: the campaign directories; ``"errors"``: rows that could not be
        flown; ``"seconds"``.
    """
    from tandemarm.campaign.runner import read_rows, run_campaign
    from tandemarm.sim.controllers import designs_for

    t0 = time.perf_counter()
    say = progress or (lambda s: None)
    names = tuple(SCENARIOS if names is None else names)
    labels = [n for n in SCENARIOS if n in names]
    if "3.3" in labels:
        labels.insert(labels.index("3.3") + 1, MODERATE)
    every = tuple(dict.fromkeys([*controllers, *(corner_controllers if corners else ())]))
    designs = designs_for(every, params, "ours", designs, progress=say)
    root = Path(out) / "campaigns"
    dirs: list[str] = []
    errors = 0
    cluster = None
    if workers:
        # one local cluster for every campaign: its workers keep their compiled loops from
        # one campaign to the next (a batch shape of one mission serves another of the same
        # length), instead of a cluster started, and every loop compiled again, per mission
        from tandemarm.campaign.runner import local_cluster

        say(f"starting a local Dask cluster of {workers} worker process"
            f"{'es' if workers > 1 else ''} (one thread each) for the campaigns")
        cluster = local_cluster(workers)

    def fly(camp: Campaign, slug: str, batch: int) -> list[dict[str, Any]]:
        nonlocal errors
        d = root / f"{slug}-{camp.digest[:10]}"
        run_campaign(camp, d, workers=0, batch_size=batch,
                     scheduler=None if cluster is None else cluster.scheduler_address,
                     designs={c: designs[c] for c in camp.controllers},
                     progress=lambda s: say(f"{slug}: {s}"))
        dirs.append(str(d))
        rows = read_rows(d)
        errors += sum(bool(r["error"]) for r in rows)
        return rows

    try:
        res = _fly_all(fly, seeds, labels, controllers, corners, corner_seed,
                       corner_controllers, params, config)
    finally:
        if cluster is not None:
            cluster.close()
    res["campaigns"] = dirs
    res["errors"] = errors
    res["seconds"] = time.perf_counter() - t0
    return res


def _fly_all(fly, seeds, labels, controllers, corners, corner_seed, corner_controllers,
             params, config) -> dict[str, Any]:
    """:func:`run_targets`' campaigns, each flown by ``fly(campaign, slug, batch_size)``
    (which returns its rows); the per-seed and per-corner figures."""
    # one batch per controller and mission where the range allows (one compiled shape)
    seed_rows: dict[str, list[dict[str, Any]]] = {lab: [] for lab in labels}
    offset = 0
    for first, count in seed_ranges(seeds):
        for lab in labels:
            camp = seed_campaign(lab, first, count, controllers, params, config)
            rows = fly(camp, f"seeds-{lab.replace(' ', '-')}", min(count, 32))
            # index within the table's seed list: campaigns of later ranges follow on
            seed_rows[lab] += [dict(r, index=int(r["index"]) + offset) for r in rows]
        offset += count
    res: dict[str, Any] = {
        "seeds": {c: values_from_rows(seed_rows, c) for c in controllers},
        "seed_list": [s for f, n in seed_ranges(seeds) for s in range(f, f + n)]}
    if corners:
        corner_rows: dict[str, list[dict[str, Any]]] = {}
        camps = {}
        for lab in (n for n in labels if n != MODERATE):
            camps[lab] = corner_campaign(lab, corner_seed, corner_controllers, params, config)
            corner_rows[lab] = fly(camps[lab], f"corners-{lab}", camps[lab].runs)
        vals = {c: values_from_rows(corner_rows, c) for c in corner_controllers}
        any_camp = next(iter(camps.values()))
        res["corners"] = [{"draw": dict(any_camp.draw(i).values),
                           "values": {c: vals[c][i] for c in corner_controllers}}
                          for i in range(any_camp.runs)]
    return res
