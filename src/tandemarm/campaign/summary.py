"""The statistics of a campaign's rows: per controller and metric, with bootstrap intervals.

A campaign (issue 17) flies one mission many times over drawn uncertainties; this module
reads what a campaign directory holds (:mod:`tandemarm.campaign.schema`) and says how the
controllers compare:

* per controller and per metric the mission defines (:data:`~tandemarm.campaign.schema.
  METRICS`): the median, the 90th percentile and the worst run (the largest value; lower is
  better for every metric), each with a 95 % bootstrap percentile interval;
* the loss-of-control rate (the share of flown runs with ``lost``) with its bootstrap
  interval, the count of diverged runs and of errored runs;
* the sensitivity of the mission's primary metric (:data:`~tandemarm.campaign.schema.
  PRIMARY`) to each uncertain quantity: the Spearman rank correlation between the draw and
  the metric, with its bootstrap interval.

Conventions:

* A row with an ``error`` (a run that could not be flown) is left out of every statistic
  and counted. A row whose metric is NaN (not computed for that run) is left out of that
  metric's statistics and counted. ±∞ is kept (it is a value: it sorts last).
* The metrics of runs that lost control are kept: they are what those runs did. The text
  says how many there are.
* The bootstrap resamples the runs (with replacement) ``n_boot`` times with a seeded NumPy
  generator, one stream per (seed, controller, statistic), so a statistic does not change
  when another is added. The interval is the 2.5th to 97.5th percentile of the resampled
  statistic. A resample never holds a value beyond the observed worst, so the interval of
  the worst run ends at it: read it as what the runs seen allow, not a bound on what more
  runs would find.
* A choice quantity with string values (``gust``) enters the rank correlation as its
  position in the specification's ``values`` list.
* A directory without ``runs.parquet`` is a campaign still running (or killed): its parts
  are read and the summary says it is incomplete (rows found of runs × controllers).

Files written beside the rows: ``summary.md`` (:attr:`Summary.text`), ``summary.json``
(:attr:`Summary.tables`, strict JSON by :mod:`tandemarm.files`: NaN is ``null``),
``summary_distributions.png`` and ``summary_sensitivity.png``. matplotlib and scipy are
imported when a figure or a correlation is made, not with this module.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tandemarm.campaign.schema import METRICS, PRIMARY, Metric, draw_column
from tandemarm.files import new_figure, save_figure, write_json, write_text

__all__ = ["CONFIDENCE", "MIN_SENSITIVITY_ROWS", "Summary", "SummaryError", "brief_table",
           "load_rows", "mission_metrics", "summarize"]

#: Level of every interval of the summary (percentile bootstrap).
CONFIDENCE = 0.95
#: Fewest flown rows of a controller for its rank correlations (fewer: the panel is skipped).
MIN_SENSITIVITY_ROWS = 5
#: Largest number of resampled values held at once (resamples × runs); the bootstrap works
#: in chunks of this size, each chunk one vectorised NumPy operation.
_CHUNK = 4_000_000
_DPI = 110
_QUANTILES = (0.5, 0.9, 1.0)
_STATS = ("median", "p90", "max")


class SummaryError(ValueError):
    """A campaign directory that cannot be summarised (the message names the path)."""


@dataclass(frozen=True)
class Summary:
    """What :func:`summarize` found: ``text`` the Markdown report (also ``summary.md``),
    ``tables`` the same figures as a JSON-ready dict (also ``summary.json``) and
    ``figures`` the PNG files written."""

    text: str
    tables: dict[str, Any]
    figures: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class _Loaded:
    meta: dict[str, Any]
    rows: dict[str, np.ndarray]
    origin: str            # "runs.parquet" or "parts"
    files: int             # files read
    duplicates: int        # rows dropped as repeats of a (controller, index) already read


# ---------------------------------------------------------------------------------------
# reading


def _read_meta(directory: Path) -> dict[str, Any]:
    path = directory / "campaign.json"
    if not path.is_file():
        raise SummaryError(f"{path}: no campaign.json (is {directory} a campaign directory? "
                           "it is written by `tandemarm campaign run SPEC --out DIR`)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SummaryError(f"{path}: not JSON ({err})") from None
    src = meta.get("source") if isinstance(meta, dict) else None
    camp = src.get("campaign") if isinstance(src, dict) else None
    if not isinstance(camp, Mapping) or "mission" not in camp:
        raise SummaryError(f"{path}: no source.campaign.mission (the specification as read)")
    return meta


def _to_numpy(col: Any) -> np.ndarray:
    """One pyarrow column as NumPy: numbers as float64 (null → NaN) unless integers without
    nulls, booleans (null → False), anything else an object array of str (null → "")."""
    import pyarrow as pa
    import pyarrow.compute as pc

    t = col.type
    if pa.types.is_boolean(t):
        return np.asarray(pc.fill_null(col, False).to_numpy(), dtype=bool)
    if pa.types.is_integer(t) and col.null_count == 0:
        return np.asarray(col.to_numpy(), dtype=np.int64)
    if pa.types.is_integer(t) or pa.types.is_floating(t):
        return np.asarray(pc.cast(col, pa.float64()).to_numpy(), dtype=float)
    if pa.types.is_null(t):
        return np.full(len(col), np.nan)
    vals = col.to_pylist()
    return np.array(["" if v is None else str(v) for v in vals], dtype=object)


def _load(directory: str | os.PathLike[str]) -> _Loaded:
    import pyarrow as pa
    import pyarrow.parquet as pq

    directory = Path(directory)
    meta = _read_meta(directory)
    runs = directory / "runs.parquet"
    if runs.is_file():
        paths, origin = [runs], "runs.parquet"
    else:
        paths = sorted(p for p in (directory / "parts").glob("*.parquet")
                       if not p.name.startswith("."))
        origin = "parts"
    tables = []
    for p in paths:
        try:
            tables.append(pq.read_table(p))
        except (OSError, pa.ArrowException) as err:
            raise SummaryError(f"{p}: not a readable Parquet file ({err})") from None
    tables = [t for t in tables if t.num_rows]
    if not tables:
        raise SummaryError(f"{directory}: no rows (neither runs.parquet nor a part in "
                           f"{directory / 'parts'} holds one)")
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowException, TypeError) as err:
        raise SummaryError(f"{directory}: the parts do not share one schema ({err})") from None
    for name in ("controller", "index"):
        if name not in table.column_names:
            raise SummaryError(f"{paths[0]}: no column {name!r} (columns: "
                               f"{', '.join(table.column_names)})")
    rows = {name: _to_numpy(table.column(name)) for name in table.column_names}
    rows["controller"] = rows["controller"].astype(str).astype(object)
    # one row per (controller, index), sorted; a part read twice would count its runs twice
    _, code = np.unique(rows["controller"].astype(str), return_inverse=True)
    if not np.isfinite(np.asarray(rows["index"], dtype=float)).all():
        raise SummaryError(f"{paths[0]}: a row without a run index")
    index = np.asarray(rows["index"], dtype=np.int64)
    rows["index"] = index
    span = int(index.max()) - int(index.min()) + 1
    key = code.astype(np.int64).ravel() * span + (index - index.min())
    _, first = np.unique(key, return_index=True)
    rows = {k: v[first] for k, v in rows.items()}
    return _Loaded(meta, rows, origin, len(paths), len(key) - len(first))


def load_rows(directory: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The rows of a campaign directory as NumPy columns, one row per (controller, index),
    sorted by controller and index.

    ``runs.parquet`` if the campaign is complete, else the parts written so far
    (``parts/*.parquet``) concatenated. Column meanings and units:
    :mod:`tandemarm.campaign.schema`. Numbers are float64 (null → NaN; integer columns
    without nulls stay int64), flags bool, strings object arrays of ``str`` (null → ``""``).

    Parameters
    ----------
    directory : path
        The campaign directory (holds ``campaign.json``).

    Returns
    -------
    dict of str to numpy.ndarray
        Column name → values, all of one length.

    Raises
    ------
    SummaryError
        No ``campaign.json``, no rows, or a file that cannot be read (the path named).
    """
    return _load(directory).rows


def mission_metrics(mission: str) -> tuple[Metric, ...]:
    """The metrics mission ``mission`` defines (:data:`~tandemarm.campaign.schema.METRICS`
    of every mission or naming it), in the schema's order."""
    return tuple(m for m in METRICS if not m.missions or mission in m.missions)


# ---------------------------------------------------------------------------------------
# statistics


def _rng(seed: int, controller: str, what: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(controller.encode()),
                                  zlib.crc32(what.encode())])


def _quantiles(x: np.ndarray, qs: Any) -> np.ndarray:
    """Quantiles ``qs`` of ``x`` along its last axis (linear interpolation, NumPy's default
    method), safe with ±∞ (no NaN from ∞ − ∞): shape ``x.shape[:-1] + (len(qs),)``. The
    order statistics needed are found by a partition, not a sort (linear time)."""
    n = x.shape[-1]
    h = (n - 1) * np.asarray(qs, dtype=float)
    lo = np.floor(h).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    frac = h - lo
    s = np.partition(x, np.unique(np.concatenate([lo, hi])), axis=-1)
    a, b = s[..., lo], s[..., hi]
    with np.errstate(invalid="ignore"):
        v = a + frac * (b - a)
    return np.where((a == b) | (frac == 0), a, v)


def _bootstrap(n: int, stat: Callable[[np.ndarray], np.ndarray], n_boot: int,
               rng: np.random.Generator) -> np.ndarray:
    """``stat`` of ``n_boot`` resamples (with replacement) of ``n`` runs. ``stat`` maps the
    indices of ``k`` resamples, shape ``(k, n)``, to their statistics ``(k, ...)`` in one
    vectorised step; the resamples go in chunks of :data:`_CHUNK` indices. Returns
    ``(n_boot, ...)``."""
    chunk = max(1, _CHUNK // max(n, 1))
    out = []
    for start in range(0, n_boot, chunk):
        k = min(chunk, n_boot - start)
        out.append(stat(rng.integers(0, n, size=(k, n))))
    return np.concatenate(out, axis=0)


def _interval(boot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval (:data:`CONFIDENCE`) of bootstrap values along axis 0, NaN
    resamples left out."""
    alpha = 0.5 * (1.0 - CONFIDENCE)
    b = np.moveaxis(np.asarray(boot, dtype=float), 0, -1)
    lo, hi = np.full(b.shape[:-1], np.nan), np.full(b.shape[:-1], np.nan)
    for i in np.ndindex(b.shape[:-1]):
        v = b[i][~np.isnan(b[i])]
        if v.size:
            lo[i], hi[i] = _quantiles(v, (alpha, 1.0 - alpha))
    return lo, hi


def _est(value: float, lo: float, hi: float) -> dict[str, float]:
    return {"value": float(value), "low": float(lo), "high": float(hi)}


_NAN_EST = {"value": math.nan, "low": math.nan, "high": math.nan}


def _metric_stats(x: np.ndarray, n_boot: int, rng: np.random.Generator) -> dict[str, Any]:
    """Median, p90, max of ``x`` (NaN left out) with their bootstrap intervals."""
    nan = int(np.isnan(x).sum())
    x = x[~np.isnan(x)]
    out: dict[str, Any] = {"n": int(x.size), "nan": nan}
    if not x.size:
        return out | {s: dict(_NAN_EST) for s in _STATS}
    point = _quantiles(x, _QUANTILES)
    boot = _bootstrap(x.size, lambda idx: _quantiles(x[idx], _QUANTILES), n_boot, rng)
    lo, hi = _interval(boot)
    return out | {s: _est(point[j], lo[j], hi[j]) for j, s in enumerate(_STATS)}


def _rate_stats(flag: np.ndarray, n_boot: int, rng: np.random.Generator) -> dict[str, float]:
    if not flag.size:
        return dict(_NAN_EST)
    f = flag.astype(float)
    boot = _bootstrap(f.size, lambda idx: f[idx].mean(axis=-1), n_boot, rng)
    lo, hi = _interval(boot)
    return _est(f.mean(), lo, hi)


def _group_ranks(counts: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Average rank in each resample of each run, from how often the resample holds each run
    (``counts``, shape ``(k, n)``) and the run's tie group (``group``: the position of its
    value among the distinct values, ascending). Rank of a run = the resampled runs with a
    smaller value + (the resampled runs of its value + 1) / 2: no sort per resample."""
    order = np.argsort(group, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(group[order]) != 0])
    g = np.add.reduceat(counts[:, order], starts, axis=1)  # (k, n_groups)
    rank = np.cumsum(g, axis=1) - g + 0.5 * (g + 1.0)
    return rank[:, group]


def _spearman_resamples(x: np.ndarray, y: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Spearman's rho of the resamples ``x[idx[j]]``, ``y[idx[j]]`` (``idx`` of shape
    ``(k, n)``), ties by average ranks as :func:`scipy.stats.spearmanr`: the Pearson
    correlation of the ranks, computed over the distinct runs weighted by their counts
    (linear time per resample). NaN where a resample's draws are all one value."""
    k, n = idx.shape
    counts = np.bincount((np.arange(k)[:, None] * x.size + idx).ravel(),
                         minlength=k * x.size).reshape(k, x.size).astype(float)
    _, gx = np.unique(x, return_inverse=True)
    _, gy = np.unique(y, return_inverse=True)
    gx, gy = gx.ravel(), gy.ravel()
    rx, ry = _group_ranks(counts, gx), _group_ranks(counts, gy)
    mean = 0.5 * (n + 1.0)  # of the ranks 1 … n, ties averaged
    dx, dy = rx - mean, ry - mean
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (counts * dx * dy).sum(axis=1) / np.sqrt(
            (counts * dx * dx).sum(axis=1) * (counts * dy * dy).sum(axis=1))
    return np.clip(r, -1.0, 1.0)


def _spearman(x: np.ndarray, y: np.ndarray, n_boot: int,
              rng: np.random.Generator) -> dict[str, float]:
    import warnings

    from scipy.stats import spearmanr  # lazy (heavy)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a constant draw: rho is NaN, said in the text
        rho = float(spearmanr(x, y).statistic)
    if math.isnan(rho):
        return _est(math.nan, math.nan, math.nan) | {"n": int(x.size)}
    boot = _bootstrap(x.size, lambda idx: _spearman_resamples(x, y, idx), n_boot, rng)
    lo, hi = _interval(boot)
    return _est(rho, lo, hi) | {"n": int(x.size)}


def _encode(name: str, values: np.ndarray, spec: Mapping[str, Any]) -> tuple[np.ndarray, str]:
    """The draws of quantity ``name`` as numbers: a string choice by its position in the
    specification's ``values`` (NaN if not there); returns (numbers, note or "")."""
    if values.dtype != object:
        return np.asarray(values, dtype=float), ""
    order = list(spec.get("values", ()))
    pos = {str(v): float(i) for i, v in enumerate(order)}
    num = np.array([pos.get(str(v), np.nan) for v in values], dtype=float)
    return num, f"`{name}` ranked by its order in the specification: " + ", ".join(
        f"{v} = {i}" for i, v in enumerate(order))


# ---------------------------------------------------------------------------------------
# the summary


def summarize(directory: str | os.PathLike[str], *, n_boot: int = 2000, seed: int = 0,
              figures: bool = True) -> Summary:
    """Summarise the campaign in ``directory`` and write ``summary.md``, ``summary.json``
    and (``figures``) the two PNG figures beside its rows (module docstring for the
    conventions).

    Parameters
    ----------
    directory : path
        The campaign directory (``campaign.json`` and ``runs.parquet`` or ``parts/``).
    n_boot : int
        Bootstrap resamples of the runs per statistic (≥ 1).
    seed : int
        Seed of the bootstrap (≥ 0): one seed gives the same intervals.
    figures : bool
        Write ``summary_distributions.png`` (each metric's values per controller, in the
        metric's unit) and ``summary_sensitivity.png`` (a tornado chart per controller of
        the rank correlations of the primary metric with the draws, dimensionless).

    Returns
    -------
    Summary
        ``text`` (Markdown), ``tables`` (JSON-ready: metric values in their unit of
        :data:`~tandemarm.campaign.schema.METRICS`, the loss rate a fraction in [0, 1],
        rho in [−1, 1]; each estimate ``{"value", "low", "high"}``) and ``figures``.

    Raises
    ------
    SummaryError
        The directory holds no campaign or no rows (the path named).
    ValueError
        ``n_boot`` < 1 or ``seed`` < 0.
    """
    if isinstance(n_boot, bool) or not isinstance(n_boot, int | np.integer) or n_boot < 1:
        raise ValueError(f"n_boot = {n_boot!r}: an integer ≥ 1")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed = {seed!r}: a non-negative integer")
    directory = Path(directory)
    loaded = _load(directory)
    tables = {"directory": str(directory)} | _tables(loaded, int(n_boot), int(seed))
    paths: list[Path] = []
    if figures:
        paths.append(_plot_distributions(loaded.rows, tables,
                                         directory / "summary_distributions.png", int(seed)))
        tornado = directory / "summary_sensitivity.png"
        if tables["sensitivity"]["controllers"]:
            paths.append(_plot_sensitivity(tables, tornado))
        else:
            tornado.unlink(missing_ok=True)  # an earlier summary's: no longer what the rows say
    text = _text(tables, [p.name for p in paths])
    write_text(directory / "summary.md", text)
    write_json(directory / "summary.json", tables)
    return Summary(text=text, tables=tables, figures=paths)


def _controllers(camp: Mapping[str, Any], present: np.ndarray) -> list[str]:
    listed = camp.get("controllers", [])
    listed = [listed] if isinstance(listed, str) else [str(c) for c in listed]
    return listed + sorted(set(map(str, present)) - set(listed))


def _tables(loaded: _Loaded, n_boot: int, seed: int) -> dict[str, Any]:
    rows, meta = loaded.rows, loaded.meta
    source = meta["source"]
    camp = source["campaign"]
    mission = str(camp["mission"])
    uncertain = source.get("uncertain", {}) or {}
    n = len(rows["controller"])
    ctrl = rows["controller"].astype(str)
    error = rows.get("error", np.full(n, "", dtype=object)).astype(str)
    lost = rows.get("lost", np.zeros(n, dtype=bool)).astype(bool)
    diverged = rows.get("diverged", np.zeros(n, dtype=bool)).astype(bool)
    controllers = _controllers(camp, ctrl)
    runs = camp.get("runs")
    expected = int(runs) * len(controllers) if isinstance(runs, int) else None
    notes: list[str] = []
    complete = loaded.origin == "runs.parquet" and (expected is None or n == expected)
    if loaded.duplicates:
        notes.append(f"{loaded.duplicates} repeated row(s) (a (controller, index) read twice) "
                     "dropped")
    metrics = [m for m in mission_metrics(mission) if m.name in rows]
    missing = [m.name for m in mission_metrics(mission) if m.name not in rows]
    if missing:
        notes.append(f"metric column(s) not in the rows, left out: {', '.join(missing)}")
    zero = [m.name for m in metrics if m.name != PRIMARY.get(mission)
            and np.all(np.nan_to_num(np.asarray(rows[m.name], dtype=float)[error == ""]) == 0)]
    if zero:  # e.g. the gust across the heading in calm air: nothing to compare
        notes.append(f"zero in every flown run, left out: {', '.join(zero)}")
        metrics = [m for m in metrics if m.name not in zero]
    primary = PRIMARY.get(mission)

    per: dict[str, Any] = {}
    for c in controllers:
        mine = ctrl == c
        flown = mine & (error == "")
        errs = Counter(error[mine & (error != "")])
        per[c] = {
            "rows": int(mine.sum()), "flown": int(flown.sum()),
            "errored": int(mine.sum() - flown.sum()), "errors": dict(errs.most_common()),
            "lost": int((lost & flown).sum()), "diverged": int((diverged & mine).sum()),
            "loss_rate": _rate_stats(lost[flown], n_boot, _rng(seed, c, "lost")),
            "metrics": {m.name: {"unit": m.unit, "text": m.text}
                        | _metric_stats(np.asarray(rows[m.name], dtype=float)[flown], n_boot,
                                        _rng(seed, c, m.name))
                        for m in metrics},
        }

    sens: dict[str, Any] = {"metric": primary, "quantities": sorted(uncertain),
                            "controllers": {}, "skipped": {}, "notes": []}
    if primary is None or primary not in rows:
        sens["skipped"]["all"] = (f"mission {mission!r} has no primary metric in the rows")
    elif not uncertain:
        sens["skipped"]["all"] = "no uncertain quantities in the specification"
    else:
        encoded = {}
        for q in sorted(uncertain):
            col = draw_column(q)
            if col not in rows:
                sens["notes"].append(f"no column {col!r} in the rows: `{q}` left out")
                continue
            encoded[q], note = _encode(q, rows[col], uncertain[q])
            if note:
                sens["notes"].append(note)
        y_all = np.asarray(rows[primary], dtype=float)
        for c in controllers:
            flown = (ctrl == c) & (error == "") & ~np.isnan(y_all)
            if flown.sum() < MIN_SENSITIVITY_ROWS:
                sens["skipped"][c] = (f"{int(flown.sum())} flown row(s) with {primary}, "
                                      f"fewer than {MIN_SENSITIVITY_ROWS}")
                continue
            res = {}
            for q, x_all in encoded.items():
                ok = flown & np.isfinite(x_all) & np.isfinite(y_all)
                if ok.sum() < MIN_SENSITIVITY_ROWS:
                    res[q] = _est(math.nan, math.nan, math.nan) | {"n": int(ok.sum())}
                    continue
                res[q] = _spearman(x_all[ok], y_all[ok], n_boot, _rng(seed, c, "rho:" + q))
            if res:
                sens["controllers"][c] = dict(sorted(
                    res.items(), key=lambda kv: -abs(kv[1]["value"])
                    if not math.isnan(kv[1]["value"]) else 1.0))
        if not encoded:
            sens["skipped"]["all"] = "no draw column of an uncertain quantity in the rows"

    return {
        "mission": mission, "name": camp.get("name", ""), "digest": meta.get("digest"),
        "complete": bool(complete), "origin": loaded.origin, "files_read": loaded.files,
        "rows": int(n), "expected": expected, "runs": runs, "controllers_order": controllers,
        "n_boot": n_boot, "seed": seed, "confidence": CONFIDENCE, "primary": primary,
        "metrics": [m.name for m in metrics],
        "controllers": per, "sensitivity": sens, "notes": notes,
    }


# ---------------------------------------------------------------------------------------
# text


def brief_table(tables: Mapping[str, Any], names: list[str] | None = None) -> list[str]:
    """A compact Markdown table of a summary (``Summary.tables``): per controller the loss
    rate and, per metric of ``names`` (default the primary), the median [95 % CI] and the
    worst run (``tandemarm campaign summarize DIR --brief NAMES``; docs/simulation.md quotes
    these)."""
    names = list(names or [tables["primary"]])
    bad = [n for n in names if n not in tables["metrics"]]
    if bad:
        raise SummaryError(f"--brief {','.join(bad)}: not a metric of this summary; allowed "
                           f"{', '.join(tables['metrics'])}")
    first = tables["controllers"][tables["controllers_order"][0]]["metrics"]
    head = ["controller", "runs", "lost control"] + [
        f"{first[n]['text']} [{first[n]['unit']}]: median [95 % CI]; worst" for n in names]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for c in tables["controllers_order"]:
        ct = tables["controllers"][c]
        cells = [c, str(ct["flown"]), f"{ct['lost']} ({100 * ct['loss_rate']['value']:.0f} %)"]
        cells += [f"{_ci(ct['metrics'][n]['median'])}; {_f(ct['metrics'][n]['max']['value'])}"
                  for n in names]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _f(v: float) -> str:
    if v is None or math.isnan(v):
        return "–"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    return f"{v:.4g}"


def _ci(e: Mapping[str, float], fmt: Callable[[float], str] = _f) -> str:
    if math.isnan(e["value"]):
        return "–"
    return f"{fmt(e['value'])} [{fmt(e['low'])}, {fmt(e['high'])}]"


def _text(t: Mapping[str, Any], figure_files: list[str]) -> str:
    pct = round(100 * t["confidence"])
    title = f"Campaign summary: mission {t['mission']}"
    if t["name"]:
        title += f" — {t['name']}"
    cs = t["controllers_order"]
    out = [f"# {title}", ""]
    digest = t["digest"] or "?"
    out.append(f"Specification `{digest[:12]}`; {len(cs)} controller(s) ({', '.join(cs)}) × "
               f"{t['runs']} runs; {t['rows']} rows read from "
               + ("runs.parquet." if t["origin"] == "runs.parquet"
                  else f"{t['files_read']} part(s)."))
    if not t["complete"]:
        exp = t["expected"] if t["expected"] is not None else "?"
        out += ["", f"**Incomplete campaign**: {t['rows']} of {exp} rows (runs × controllers)"
                + ("; runs.parquet not written yet" if t["origin"] == "parts" else "")
                + ". The statistics are of the runs flown so far."]
    per = t["controllers"]
    n_lost = sum(per[c]["lost"] for c in cs)
    out += ["", f"Statistics over the flown runs (rows with an error are left out and counted); "
            f"{pct} % percentile bootstrap intervals from {t['n_boot']} resamples of the runs "
            f"(seed {t['seed']}). The interval of the worst run ends at the worst run seen.",
            ""]
    if n_lost:
        out += [f"The metrics of the {n_lost} run(s) that lost control are kept in the "
                "statistics: they are what those runs did.", ""]
    out += ["## Outcomes", "",
            f"| controller | rows | flown | errored | lost | loss rate [{pct} % CI] | diverged |",
            "|---|---:|---:|---:|---:|---|---:|"]
    for c in cs:
        p = per[c]
        out.append(f"| {c} | {p['rows']} | {p['flown']} | {p['errored']} | {p['lost']} | "
                   f"{_ci(p['loss_rate'], lambda v: f'{100 * v:.1f} %')} | {p['diverged']} |")
    zero = [c for c in cs if per[c]["flown"] and not per[c]["lost"]]
    if zero:
        out += ["", "No loss of control in " + ", ".join(
            f"{c} ({per[c]['flown']} runs: below {300 / per[c]['flown']:.2g} % at 95 %, "
            "rule of three)" for c in zero) + "."]
    errs = [(c, m, k) for c in cs for m, k in per[c]["errors"].items()]
    if errs:
        out += ["", "Errors (runs not flown):"]
        out += [f"- {c}: {k} × {m}" for c, m, k in errs[:10]]
        if len(errs) > 10:
            out.append(f"- … {len(errs) - 10} more kinds (summary.json)")
    for name in t["metrics"]:
        any_c = per[cs[0]]["metrics"][name] if cs else {}
        head = f"## `{name}` — {any_c.get('text', '')} [{any_c.get('unit', '')}]"
        if name == t["primary"]:
            head += " (primary)"
        out += ["", head, "",
                f"| controller | n | median [{pct} % CI] | p90 [{pct} % CI] | "
                f"worst [{pct} % CI] |", "|---|---:|---|---|---|"]
        for c in cs:
            m = per[c]["metrics"][name]
            n_txt = f"{m['n']}" + (f" (+{m['nan']} NaN)" if m["nan"] else "")
            out.append(f"| {c} | {n_txt} | {_ci(m['median'])} | {_ci(m['p90'])} | "
                       f"{_ci(m['max'])} |")
    s = t["sensitivity"]
    out += ["", f"## Sensitivity of `{s['metric']}`" if s["metric"] else "## Sensitivity", ""]
    if "all" in s["skipped"]:
        out.append(f"Skipped: {s['skipped']['all']}.")
    else:
        done = [c for c in cs if c in s["controllers"]]
        if done:
            out += [f"Spearman rank correlation of each draw with `{s['metric']}` "
                    f"[{pct} % CI], largest |rho| first (of the first controller).", "",
                    "| quantity | " + " | ".join(done) + " |",
                    "|---|" + "---|" * len(done)]
            for q in s["controllers"][done[0]]:
                cells = [_ci(s["controllers"][c].get(q, _NAN_EST),
                             lambda v: f"{v:+.2f}") for c in done]
                out.append(f"| `{q}` | " + " | ".join(cells) + " |")
        for c, why in s["skipped"].items():
            out.append(f"\n{c}: skipped ({why}).")
        for note in s["notes"]:
            out.append(f"\n{note}.")
    if t["notes"]:
        out += ["", "## Notes", ""] + [f"- {n}" for n in t["notes"]]
    if figure_files:
        out += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figure_files]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------
# figures


def _scale(values: list[np.ndarray]) -> tuple[str, float]:
    """Axis scale of a metric panel: "log" when the positive values span ≥ 2 decades and
    none is ≤ 0, "symlog" (linear below the smallest positive value) when zeros sit beside
    such a span, else "linear"."""
    v = np.concatenate(values) if values else np.array([])
    v = v[np.isfinite(v)]
    pos = v[v > 0]
    if pos.size < 2 or pos.max() < 100 * pos.min() or (v < 0).any():
        return "linear", 0.0
    return ("log", 0.0) if pos.size == v.size else ("symlog", float(pos.min()))


def _plot_distributions(rows: Mapping[str, np.ndarray], t: Mapping[str, Any], path: Path,
                        seed: int) -> Path:
    cs = t["controllers_order"]
    names = t["metrics"]
    ncol = min(4, max(1, len(names)))
    nrow = max(1, math.ceil(len(names) / ncol))
    fig = new_figure(3.2 * ncol, 2.9 * nrow + 0.6, layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False)).ravel()
    ctrl = rows["controller"].astype(str)
    n = len(ctrl)
    error = rows.get("error", np.full(n, "", dtype=object)).astype(str)
    lost = rows.get("lost", np.zeros(n, dtype=bool)).astype(bool)
    jitter = np.random.default_rng(seed)
    for ax, name in zip(axes, names, strict=False):
        m = t["controllers"][cs[0]]["metrics"][name]
        x_all = np.asarray(rows[name], dtype=float)
        data, lost_d, pos, labels = [], [], [], []
        for i, c in enumerate(cs):
            sel = (ctrl == c) & (error == "") & np.isfinite(x_all)
            labels.append(c)
            if sel.any():
                data.append(x_all[sel])
                lost_d.append(lost[sel])
                pos.append(i)
        if data:
            ax.boxplot(data, positions=pos, widths=0.55, showfliers=False,
                       medianprops={"color": "k"})
            for p, d, lo in zip(pos, data, lost_d, strict=True):
                xj = p + jitter.uniform(-0.18, 0.18, d.size)
                ax.scatter(xj[~lo], d[~lo], s=6, alpha=0.45, color="C0", lw=0,
                           rasterized=True)
                if lo.any():
                    first = not ax.get_legend_handles_labels()[0]
                    ax.scatter(xj[lo], d[lo], s=14, marker="x", color="C3", lw=0.8,
                               label="lost control" if first else None)
            scale, thresh = _scale(data)
            if scale == "symlog":
                ax.set_yscale("symlog", linthresh=thresh)
            elif scale == "log":
                ax.set_yscale("log")
        else:
            ax.text(0.5, 0.5, "no finite value", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
        ax.set_xticks(range(len(cs)), labels)
        ax.set_xlim(-0.6, len(cs) - 0.4)
        ax.set_title(f"{m['text']}" + (" (primary)" if name == t["primary"] else ""),
                     fontsize=9, wrap=True)
        ax.set_ylabel(f"{name} ({m['unit']})", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3, axis="y")
        if any(lo.any() for lo in lost_d):
            ax.legend(fontsize=7, loc="best")
    for ax in axes[len(names):]:
        ax.set_visible(False)
    state = "" if t["complete"] else f" — incomplete: {t['rows']} of {t['expected']} rows"
    fig.suptitle(f"Campaign, mission {t['mission']}: metric distributions per controller "
                 f"(flown runs){state}", fontsize=10)
    return save_figure(fig, path, _DPI)


def _plot_sensitivity(t: Mapping[str, Any], path: Path) -> Path:
    s = t["sensitivity"]
    done = [c for c in t["controllers_order"] if c in s["controllers"]]
    nq = max(len(s["controllers"][c]) for c in done)
    fig = new_figure(3.6 * len(done) + 1.2, 0.45 * nq + 1.6, layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(done), squeeze=False)).ravel()
    pct = round(100 * t["confidence"])
    for ax, c in zip(axes, done, strict=True):
        res = s["controllers"][c]
        qs = list(res)
        y = np.arange(len(qs))[::-1]  # largest |rho| on top
        rho = np.array([res[q]["value"] for q in qs])
        lo = np.array([res[q]["low"] for q in qs])
        hi = np.array([res[q]["high"] for q in qs])
        err = np.nan_to_num(np.vstack([rho - lo, hi - rho]), nan=0.0).clip(min=0.0)
        colors = ["C3" if r > 0 else "C0" for r in np.nan_to_num(rho)]
        ax.barh(y, np.nan_to_num(rho), xerr=err, color=colors, alpha=0.8,
                error_kw={"ecolor": "k", "capsize": 3, "lw": 1})
        ax.set_yticks(y, qs, fontsize=8)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlim(-1.05, 1.05)
        ax.set_xlabel(f"Spearman rho with {s['metric']} (–), {pct} % CI", fontsize=8)
        ax.set_title(c, fontsize=9)
        ax.grid(alpha=0.3, axis="x")
        ax.tick_params(labelsize=8)
    fig.suptitle(f"Campaign, mission {t['mission']}: sensitivity of {s['metric']} to the "
                 "draws", fontsize=10)
    return save_figure(fig, path, _DPI)
