"""Compare two output trees of ``tandemarm reproduce``, file by file, to a tolerance.

``python -m tandemarm.compare OLD NEW [--rtol 1e-9] [--atol 1e-12]`` shows that a change of
the code left every output unchanged: exit status 0 when the trees agree, 1 when they differ,
2 on bad input (a missing folder, a negative tolerance).

Every file below either folder is compared with its namesake in the other, by kind:

JSON (``.json``)
    structurally: the same keys (keys in :data:`DEFAULT_IGNORED_KEYS`, wall-clock durations,
    skipped on both sides), lists of the same length, numbers with
    ``|old - new| <= atol + rtol * |new|``, strings and booleans exactly. The encodings of
    non-finite numbers are normalised first: ``null``, the strings ``"nan"``, ``"NaN"``,
    ``"inf"``, ``"-inf"``, ``"Infinity"``, ``"-Infinity"`` and the bare tokens ``NaN``,
    ``Infinity``, ``-Infinity`` read as the float they mean (``null`` as NaN), and NaN equals
    NaN. Keys of a dict that match exactly are paired first; the ones left over are paired
    after replacing ``"/"`` by ``"|"`` (tuple keys joined with ``"/"`` by an older writer,
    with ``"|"`` by :func:`tandemarm.files.jsonable`).
text (``.md``, ``.txt``)
    line by line; the numbers in a line (:data:`NUMBER_RE`) are compared with the tolerance,
    the text around them exactly. Run-time fragments (:data:`DEFAULT_TEXT_TIMINGS`) are
    masked out of a line before comparing, so the rest of that line still counts. A path
    to one of the tree's own files (``/tmp/base_out/scenarios/figures/fig16_….png``, or
    ``out/scenarios/…`` as ``reproduce --out out`` wrote it into ``scenarios.md``) reads as
    ``<tree>/scenarios/figures/fig16_….png``: the output folder is the caller's choice, the
    file below it must agree.
Parquet (``.parquet``)
    the same columns (names, order, types, field metadata) and rows; numeric columns with the
    tolerance (null and NaN alike, NaN equals NaN), the others exactly; the schema metadata
    (``tandemarm``'s JSON) as JSON above.
NumPy (``.npz``, ``.npy``: the flight records of ``identify``)
    the same arrays by name, each of the same shape and type; floating and complex arrays
    with the tolerance (NaN equals NaN), the others exactly.
PNG (``.png``)
    decoded pixels (not bytes: the embedded metadata may differ): the same shape, every
    pixel equal; a difference reports the share of differing pixels and the largest
    absolute difference.
anything else
    bytes equal.

A file found in one tree only is a difference, unless it matches :data:`DEFAULT_IGNORE`. A
file that cannot be read as its kind (corrupt JSON, say) is compared by its bytes.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_IGNORE",
    "DEFAULT_IGNORED_KEYS",
    "DEFAULT_TEXT_TIMINGS",
    "Difference",
    "FileResult",
    "TreeComparison",
    "compare_trees",
    "main",
]

#: Paths (relative, ``/``-separated; ``*`` within a name, ``**`` across folders) that are not
#: compared and may be in one tree only.
DEFAULT_IGNORE: tuple[str, ...] = (
    "logs/**",  # the stages' console output and logs/times.json: wall-clock timings
    "manifest.json",  # SHA-256 of every file, start and finish times, versions
    "report.html",  # the HTML report: a view of the files compared here, with the versions
    "**/report.html",
    "**/.*",  # hidden files: the temporaries of tandemarm.files.atomic_write (.NAME.PID.HEX.tmp)
    "**/.*/**",  # and anything in a hidden folder
)

#: JSON keys whose values are wall-clock durations of the run that wrote them, skipped at any
#: depth. Not a pattern such as ``*_s``: most keys ending in ``_s`` are simulated or physical
#: times that must agree (``rise_time_s``, ``settling_time_s``, ``response_time_5pct_s``,
#: ``lost_control_at_s``, ``recovery_s``, ``ts_s``, ``duration_s``, ``tau_d_s``).
DEFAULT_IGNORED_KEYS: frozenset[str] = frozenset({
    # controller_published.json, controller_ours.json: HinfResult.time_s, perf_counter()
    # around the structured H-inf synthesis' starts (control/hinf/, written by
    # cli._cmd_design). (manifest.json's lost_control[].time_s is simulated time, but that
    # file is ignored as a whole.)
    "time_s",
    # audit/audit.json calibration.seconds: CalibrationResult.seconds, perf_counter() around
    # the grey-box calibration (calibrate.py); targets.json "seconds": perf_counter() around
    # run_targets (campaign/targets.py)
    "seconds",
    # `tandemarm identify`'s result: the dict of its stages' perf_counter() durations
    # (setup_s, flights_s, frf_s, fit_s, validation_s; ident/pipeline.py)
    "timings_s",
    # written by no code today: the conventional names of a run time, reserved so that a
    # timing added under them does not make two runs differ
    "elapsed_s",
    "wall_s",
})

#: Regular expressions of run-time fragments in text files. The named group ``t`` (else the
#: whole match) is replaced by ``<wall-clock>`` before the line is compared.
DEFAULT_TEXT_TIMINGS: tuple[str, ...] = (
    # audit/audit.md: "150 model evaluations (trim + linearisation each), 2.2 s; cost ..."
    # (audit.py: CalibrationResult.seconds); the evaluation count and costs still count
    r"model evaluations \(trim \+ linearisation each\), (?P<t>[0-9.]+ s);",
    # targets.md: "..., sensor noise on; 412 s on 16 cores." (cli._cmd_targets)
    r"(?P<t>[0-9.]+ s on [0-9]+ cores)",
    # any "wall-clock time 12.3 s" / "wall time: 12 s"
    r"wall(?:-clock)?(?: time)?:? (?P<t>[0-9.]+ ?s)\b",
)

#: A decimal number inside a line of text.
NUMBER_RE = re.compile(r"[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+|[0-9]+)(?:[eE][-+]?[0-9]+)?")

#: Differences kept per file (all are counted).
MAX_KEPT = 50

_KINDS = {".json": "json", ".md": "text", ".txt": "text", ".parquet": "parquet",
          ".png": "png", ".npz": "npz", ".npy": "npy"}
_NONFINITE = {"nan": math.nan, "NaN": math.nan, "inf": math.inf, "-inf": -math.inf,
              "Infinity": math.inf, "-Infinity": -math.inf}
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
EQUAL, DIFFERENT, ONLY_OLD, ONLY_NEW = "equal", "different", "only in old", "only in new"


@dataclass
class Difference:
    """One difference inside a file.

    Attributes
    ----------
    where : str
        JSON path (``runs["x step"].bc.rmse.x``), ``line N``, ``column NAME``, ``pixels``…
    old, new : Any
        The values in the old and the new tree.
    rel : float
        Relative difference ``|old - new| / max(|old|, |new|)`` (∞ where only one side is
        finite or the values are not numbers; for pixels, the largest absolute difference
        over full scale).
    note : str
        Extra context (how many rows or pixels differ, where first).
    count : int
        How many differences this entry stands for (the rows of a column, the pixels).
    """

    where: str
    old: Any
    new: Any
    rel: float = math.inf
    note: str = ""
    count: int = 1


@dataclass
class FileResult:
    """The comparison of one relative path.

    Attributes
    ----------
    path : str
        Relative, ``/``-separated.
    kind : str
        ``json``, ``text``, ``parquet``, ``png`` or ``bytes``.
    status : str
        ``equal``, ``different``, ``only in old`` or ``only in new``.
    differences : list of Difference
        The first :data:`MAX_KEPT`.
    n_differences : int
        All differences counted (leaves, numbers, rows of a column).
    max_rel : float
        The largest relative difference (0 when equal).
    """

    path: str
    kind: str
    status: str = EQUAL
    differences: list[Difference] = field(default_factory=list)
    n_differences: int = 0
    max_rel: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the file is in both trees and equal to the tolerance."""
        return self.status == EQUAL

    def add(self, where: str, old: Any, new: Any, rel: float = math.inf, note: str = "",
            count: int = 1) -> None:
        """Record a difference (``count`` of them, e.g. the rows of one column)."""
        self.status = DIFFERENT
        self.n_differences += count
        if not rel <= self.max_rel:  # NaN-safe
            self.max_rel = rel
        if len(self.differences) < MAX_KEPT:
            self.differences.append(Difference(where, old, new, rel, note, count))


@dataclass
class TreeComparison:
    """The comparison of two trees (:func:`compare_trees`).

    Attributes
    ----------
    old, new : Path
        The folders.
    rtol, atol : float
        The tolerances used.
    files : list of FileResult
        One per relative path in either tree, sorted, ignored ones left out.
    ignored : list of str
        The relative paths ignored (in either tree).
    """

    old: Path
    new: Path
    rtol: float
    atol: float
    files: list[FileResult] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when every compared file is in both trees and equal to the tolerance."""
        return all(f.ok for f in self.files)

    @property
    def differing(self) -> list[FileResult]:
        """The files that differ or are in one tree only."""
        return [f for f in self.files if not f.ok]

    def render(self, max_diffs: int = 5) -> str:
        """A short report: counts per kind, then each differing file with its first
        ``max_diffs`` differences."""
        lines = [f"compare {self.old} (old) with {self.new} (new), rtol {self.rtol:g}, "
                 f"atol {self.atol:g}"]
        kinds = sorted({f.kind for f in self.files})
        for kind in kinds:
            fs = [f for f in self.files if f.kind == kind]
            counts = {s: sum(f.status == s for f in fs) for s in (EQUAL, DIFFERENT, ONLY_OLD,
                                                                  ONLY_NEW)}
            lines.append(f"  {kind:<8}{len(fs):>4} files: "
                         + ", ".join(f"{n} {s}" for s, n in counts.items() if n))
        if self.ignored:
            lines.append(f"  ignored {len(self.ignored):>4} files (logs, manifest, hidden)")
        for f in self.differing:
            if f.status in (ONLY_OLD, ONLY_NEW):
                lines.append(f"{f.status.upper()}: {f.path}")
                continue
            lines.append(f"DIFFERENT: {f.path} ({f.kind}): {f.n_differences} "
                         f"difference{'s' if f.n_differences != 1 else ''}, largest relative "
                         f"{f.max_rel:.3g}")
            shown = f.differences[:max_diffs]
            for d in shown:
                rel = f" (rel {d.rel:.3g})" if math.isfinite(d.rel) else ""
                note = f"; {d.note}" if d.note else ""
                lines.append(f"    {d.where}: {_short(d.old)} -> {_short(d.new)}{rel}{note}")
            hidden = f.n_differences - sum(d.count for d in shown)
            if hidden > 0:
                lines.append(f"    ... and {hidden} more")
        bad = len(self.differing)
        lines.append(f"result: {'EQUAL' if self.ok else 'DIFFERENT'} ({bad} of "
                     f"{len(self.files)} files differ or are in one tree only)")
        return "\n".join(lines)


def _short(v: Any, n: int = 80) -> str:
    s = repr(v)
    return s if len(s) <= n else s[:n - 3] + "..."


# ---------------------------------------------------------------------------- paths


def _glob_regex(pattern: str) -> re.Pattern[str]:
    """``*`` within one name, ``?`` one character, ``**/`` any folders (none included)."""
    out, i = [], 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out.append("(?:.*/)?")
            i += 3
        elif pattern.startswith("**", i):
            out.append(".*")
            i += 2
        elif pattern[i] == "*":
            out.append("[^/]*")
            i += 1
        elif pattern[i] == "?":
            out.append("[^/]")
            i += 1
        else:
            out.append(re.escape(pattern[i]))
            i += 1
    return re.compile("".join(out))


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------- numbers


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _close(a: float, b: float, rtol: float, atol: float) -> bool:
    if a == b:
        return True
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return False
    return abs(a - b) <= atol + rtol * abs(b)


def _rel(a: float, b: float) -> float:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


# ---------------------------------------------------------------------------- JSON


def _leaf(v: Any) -> Any:
    """Non-finite encodings as floats (module docstring)."""
    if v is None:
        return math.nan
    if isinstance(v, str) and v in _NONFINITE:
        return _NONFINITE[v]
    return v


def _key_path(path: str, key: str) -> str:
    if _IDENT.fullmatch(key):
        return f"{path}.{key}" if path else key
    return f"{path}[{json.dumps(key, ensure_ascii=False)}]"


def _pair_keys(ka: list[str], kb: list[str]) -> list[tuple[str | None, str | None]]:
    """Pairs of (old key, new key): exact matches first, then the rest after "/" -> "|";
    a key without partner is paired with None."""
    sb = set(kb)
    pairs: list[tuple[str | None, str | None]] = [(k, k) for k in ka if k in sb]
    sa = set(ka)
    left_a = [k for k in ka if k not in sb]
    left_b = [k for k in kb if k not in sa]
    norm_b: dict[str, str] = {}
    for k in left_b:
        norm_b.setdefault(k.replace("/", "|"), k)
    used: set[str] = set()
    for k in left_a:
        m = norm_b.get(k.replace("/", "|"))
        if m is not None and m not in used:
            pairs.append((k, m))
            used.add(m)
        else:
            pairs.append((k, None))
    pairs += [(None, k) for k in left_b if k not in used]
    return pairs


def _cmp_json(a: Any, b: Any, path: str, res: FileResult, rtol: float, atol: float,
              ignore_keys: Collection[str]) -> None:
    a, b = _leaf(a), _leaf(b)
    where = path or "(root)"
    if isinstance(a, dict) and isinstance(b, dict):
        ka = [k for k in a if k not in ignore_keys]
        kb = [k for k in b if k not in ignore_keys]
        for k1, k2 in _pair_keys(ka, kb):
            if k2 is None:
                res.add(_key_path(path, k1), a[k1], "<missing>", note="key only in old")
            elif k1 is None:
                res.add(_key_path(path, k2), "<missing>", b[k2], note="key only in new")
            else:
                _cmp_json(a[k1], b[k2], _key_path(path, k1 if k1 == k2 else f"{k1}={k2}"),
                          res, rtol, atol, ignore_keys)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            res.add(where, f"<list of {len(a)}>", f"<list of {len(b)}>", note="lengths differ")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _cmp_json(x, y, f"{path}[{i}]", res, rtol, atol, ignore_keys)
    elif _is_num(a) and _is_num(b):
        if isinstance(a, int) and isinstance(b, int):
            if a != b:
                res.add(where, a, b, _rel(float(a), float(b)))
        elif not _close(float(a), float(b), rtol, atol):
            res.add(where, a, b, _rel(float(a), float(b)))
    elif type(a) is not type(b) or a != b:
        res.add(where, a, b)


def _compare_json(pa_: Path, pb: Path, res: FileResult, rtol: float, atol: float,
                  ignore_keys: Collection[str]) -> None:
    a = json.loads(pa_.read_text(encoding="utf-8"))
    b = json.loads(pb.read_text(encoding="utf-8"))
    _cmp_json(a, b, "", res, rtol, atol, ignore_keys)


# ---------------------------------------------------------------------------- text


def _blank(m: re.Match[str]) -> str:
    """The match with its group ``t`` (else all of it) replaced by ``<wall-clock>``."""
    if "t" not in m.re.groupindex or m.group("t") is None:
        return "<wall-clock>"
    s, e = m.span("t")
    return m.string[m.start():s] + "<wall-clock>" + m.string[e:m.end()]


def _mask(line: str, timings: Sequence[re.Pattern[str]]) -> str:
    for pat in timings:
        line = pat.sub(_blank, line)
    return line


#: A path-like token of a line of text (what `_tree_paths` looks at).
_TOKEN_RE = re.compile(r"[^\s`'\"()\[\]<>|,;]+/[^\s`'\"()\[\]<>|,;]+")


def _tree_paths(line: str, relpaths: Collection[str]) -> str:
    """Each token ``PREFIX/REL`` with ``REL`` a file of the tree as ``<tree>/REL``."""
    def repl(m: re.Match[str]) -> str:
        tok = m.group()
        core = tok.rstrip(".:")
        for i, ch in enumerate(core):
            if ch == "/" and core[i + 1:] in relpaths:
                return "<tree>" + tok[i:]
        return tok

    return _TOKEN_RE.sub(repl, line)


def _compare_text(pa_: Path, pb: Path, res: FileResult, rtol: float, atol: float,
                  timings: Sequence[re.Pattern[str]], relpaths: Collection[str]) -> None:
    la = pa_.read_text(encoding="utf-8").splitlines()
    lb = pb.read_text(encoding="utf-8").splitlines()
    for n, (x, y) in enumerate(zip(la, lb, strict=False), 1):
        if x == y:
            continue
        x = _tree_paths(_mask(x, timings), relpaths)
        y = _tree_paths(_mask(y, timings), relpaths)
        if x == y:
            continue
        if NUMBER_RE.sub("#", x) != NUMBER_RE.sub("#", y):
            res.add(f"line {n}", x, y, note="text differs")
            continue
        for k, (u, v) in enumerate(zip(NUMBER_RE.findall(x), NUMBER_RE.findall(y),
                                       strict=True), 1):
            fu, fv = float(u), float(v)
            if not _close(fu, fv, rtol, atol):
                res.add(f"line {n}, number {k}", u, v, _rel(fu, fv))
    for n in range(len(lb), len(la)):
        res.add(f"line {n + 1}", la[n], "<missing>", note="line only in old")
    for n in range(len(la), len(lb)):
        res.add(f"line {n + 1}", "<missing>", lb[n], note="line only in new")


# ---------------------------------------------------------------------------- Parquet


def _row_label(table: Any, i: int) -> str:
    parts = [f"row {i}"]
    for c in ("run", "controller", "sample"):
        if c in table.column_names:
            parts.append(f"{c} {table.column(c)[i].as_py()!r}")
    return ", ".join(parts)


def _float_mismatch(a: np.ndarray, b: np.ndarray, rtol: float, atol: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Where two float arrays of one shape disagree (``|a − b| > atol + rtol |b|``, NaN
    equal to NaN) and the relative difference there (∞ where one side is not finite)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        d = np.abs(a - b)
        close = (a == b) | (np.isnan(a) & np.isnan(b)) | (d <= atol + rtol * np.abs(b))
        bad = ~close
        rel = np.zeros(a.shape)
        rel[bad] = d[bad] / np.maximum(np.abs(a[bad]), np.abs(b[bad]))
    rel[bad & ~(np.isfinite(a) & np.isfinite(b))] = np.inf
    return bad, rel


def _cmp_column(name: str, ca: Any, cb: Any, ta: Any, res: FileResult, rtol: float,
                atol: float) -> None:
    import pyarrow as pa  # lazy (heavy): only for Parquet files, like pyarrow.parquet

    if ca.equals(cb):  # exactly equal (nulls alike; NaN not equal to NaN: the slow path)
        return
    t = ca.type
    numeric = pa.types.is_floating(t) or pa.types.is_integer(t)
    n = len(ca)
    if pa.types.is_integer(t) and ca.null_count == 0 and cb.null_count == 0:
        a, b = ca.to_numpy(), cb.to_numpy()
        bad = a != b
        rel = np.zeros(n)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.abs(a.astype(float) - b.astype(float))
            rel[bad] = d[bad] / np.maximum(np.abs(a[bad]), np.abs(b[bad]))
    elif numeric:
        # nulls become NaN: a null and a NaN are alike
        a = np.asarray(ca.to_numpy(zero_copy_only=False), dtype=float)
        b = np.asarray(cb.to_numpy(zero_copy_only=False), dtype=float)
        bad, rel = _float_mismatch(a, b, rtol, atol)
    else:
        la, lb = ca.to_pylist(), cb.to_pylist()
        bad = np.fromiter((x != y for x, y in zip(la, lb, strict=True)), bool, n)
        rel = np.where(bad, np.inf, 0.0)
        a, b = la, lb
    k = int(np.count_nonzero(bad))
    if k:
        i = int(np.argmax(bad))
        old, new = a[i], b[i]
        res.add(f"column {name}", old.item() if hasattr(old, "item") else old,
                new.item() if hasattr(new, "item") else new, float(np.max(rel)),
                note=f"{k} of {n} rows differ, first at {_row_label(ta, i)}", count=k)


def _compare_parquet(pa_: Path, pb: Path, res: FileResult, rtol: float, atol: float,
                     ignore_keys: Collection[str]) -> None:
    # lazy (heavy): pyarrow, not at the top: its import (~0.3 s) is paid only by a tree that
    # holds Parquet files (importing tandemarm itself brings JAX, ~1.3 s)
    import pyarrow.parquet as pq

    ta, tb = pq.read_table(pa_), pq.read_table(pb)
    na, nb = ta.column_names, tb.column_names
    if na != nb:
        only_a = [c for c in na if c not in nb]
        only_b = [c for c in nb if c not in na]
        if only_a:
            res.add("columns", only_a, "<missing>", note="columns only in old")
        if only_b:
            res.add("columns", "<missing>", only_b, note="columns only in new")
        if not only_a and not only_b:
            res.add("columns", na, nb, note="column order differs")
    if ta.num_rows != tb.num_rows:
        res.add("rows", ta.num_rows, tb.num_rows, _rel(ta.num_rows, tb.num_rows),
                note="row counts differ; values not compared")
    common = [c for c in na if c in nb]
    for c in common:
        fa, fb = ta.schema.field(c), tb.schema.field(c)
        if fa.type != fb.type:
            res.add(f"column {c}", str(fa.type), str(fb.type), note="types differ")
            continue
        if (fa.metadata or {}) != (fb.metadata or {}):
            res.add(f"column {c}", fa.metadata, fb.metadata, note="field metadata differs")
        if ta.num_rows == tb.num_rows:
            _cmp_column(c, ta.column(c), tb.column(c), ta, res, rtol, atol)
    ma, mb = ta.schema.metadata or {}, tb.schema.metadata or {}
    for key in sorted(set(ma) | set(mb)):
        label = f"metadata[{key.decode(errors='replace')}]"
        if key not in ma or key not in mb:
            res.add(label, ma.get(key, "<missing>"), mb.get(key, "<missing>"),
                    note="metadata key in one file only")
            continue
        if ma[key] == mb[key]:
            continue
        try:
            ja, jb = json.loads(ma[key]), json.loads(mb[key])
        except ValueError:
            res.add(label, ma[key], mb[key], note="bytes differ")
            continue
        _cmp_json(ja, jb, label, res, rtol, atol, ignore_keys)


# ---------------------------------------------------------------------------- NumPy


def _compare_npz(pa_: Path, pb: Path, res: FileResult, rtol: float, atol: float) -> None:
    with np.load(pa_, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
        na, nb = list(za.files), list(zb.files)
        for k in na:
            if k not in nb:
                res.add(f"array {k}", "<present>", "<missing>", note="array only in old")
        for k in nb:
            if k not in na:
                res.add(f"array {k}", "<missing>", "<present>", note="array only in new")
        for k in (k for k in na if k in nb):
            _cmp_array(k, za[k], zb[k], res, rtol, atol)


def _compare_npy(pa_: Path, pb: Path, res: FileResult, rtol: float, atol: float) -> None:
    _cmp_array("array", np.load(pa_, allow_pickle=False), np.load(pb, allow_pickle=False), res,
               rtol, atol)


def _cmp_array(name: str, a: np.ndarray, b: np.ndarray, res: FileResult, rtol: float,
               atol: float) -> None:
    label = f"array {name}"
    if a.shape != b.shape or a.dtype != b.dtype:
        res.add(label, f"{a.shape} {a.dtype}", f"{b.shape} {b.dtype}",
                note="shapes or types differ; values not compared")
        return
    if a.dtype.kind in "fc":
        if a.dtype.kind == "c":  # real and imaginary parts side by side
            a, b = np.stack([a.real, a.imag], -1), np.stack([b.real, b.imag], -1)
        bad, rel = _float_mismatch(a.astype(float), b.astype(float), rtol, atol)
    else:
        bad = a != b
        rel = np.where(bad, np.inf, 0.0)
    k = int(np.count_nonzero(bad))
    if k:
        i = np.unravel_index(int(np.argmax(bad)), bad.shape)
        res.add(f"{label}[{', '.join(map(str, i))}]", a[i].item(), b[i].item(),
                float(np.max(rel)), note=f"{k} of {bad.size} entries differ", count=k)


# ---------------------------------------------------------------------------- PNG


def _read_png(path: Path) -> np.ndarray:
    # lazy (heavy): Pillow (matplotlib depends on it; matplotlib.image as a fallback): only a
    # tree with images pays its import
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        import matplotlib.image

        return np.asarray(matplotlib.image.imread(path))
    with Image.open(path) as im:
        if im.mode not in ("RGBA", "I;16", "I", "F"):
            im = im.convert("RGBA")  # RGB, P, L: alike when they look alike
        return np.asarray(im).copy()


def _compare_png(pa_: Path, pb: Path, res: FileResult) -> None:
    a, b = _read_png(pa_), _read_png(pb)
    if a.shape != b.shape or a.dtype != b.dtype:
        res.add("image", f"{a.shape} {a.dtype}", f"{b.shape} {b.dtype}",
                note="shapes or pixel types differ")
        return
    if np.array_equal(a, b):
        return
    bad = a != b
    if bad.ndim == 3:
        bad = bad.any(axis=2)
    k = int(np.count_nonzero(bad))
    r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
    big = np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)))
    full = float(np.iinfo(a.dtype).max) if a.dtype.kind in "ui" else 1.0
    res.add("pixels", np.asarray(a[r, c]).tolist(), np.asarray(b[r, c]).tolist(),
            float(big / full),
            note=f"{k} of {bad.size} pixels ({100 * k / bad.size:.3g} %) differ, first at "
                 f"(row {r}, column {c}); largest absolute difference {big:g}", count=k)


# ---------------------------------------------------------------------------- bytes


def _compare_bytes(pa_: Path, pb: Path, res: FileResult, note: str = "") -> None:
    a, b = pa_.read_bytes(), pb.read_bytes()
    if a == b:
        return
    m = min(len(a), len(b))
    neq = np.frombuffer(a[:m], np.uint8) != np.frombuffer(b[:m], np.uint8)
    first = int(np.argmax(neq)) if neq.any() else m
    res.add("bytes", f"{len(a)} bytes", f"{len(b)} bytes",
            note=(note + "; " if note else "") + f"first difference at byte {first}")


# ---------------------------------------------------------------------------- the trees


def compare_trees(old: Path, new: Path, *, rtol: float = 1e-9, atol: float = 1e-12,
                  ignore: Sequence[str] = DEFAULT_IGNORE,
                  ignore_keys: Collection[str] = DEFAULT_IGNORED_KEYS,
                  text_timings: Iterable[str] = DEFAULT_TEXT_TIMINGS) -> TreeComparison:
    """Compare every file of two output trees (module docstring for the rules).

    Parameters
    ----------
    old, new : Path
        The folders (``old`` the reference: the relative tolerance scales with ``new``).
    rtol, atol : float
        Numbers agree when ``|old - new| <= atol + rtol * |new|``.
    ignore : sequence of str
        Relative paths not compared (globs: ``*`` within a name, ``**`` across folders).
    ignore_keys : collection of str
        JSON keys skipped at any depth (wall-clock durations).
    text_timings : iterable of str
        Regular expressions of run-time fragments masked in text files.

    Returns
    -------
    TreeComparison

    Raises
    ------
    NotADirectoryError
        ``old`` or ``new`` is not a folder.
    ValueError
        A negative tolerance.
    """
    old, new = Path(old), Path(new)
    for p in (old, new):
        if not p.is_dir():
            raise NotADirectoryError(f"{p}: {'not a folder' if p.exists() else 'no such folder'}")
    if not (rtol >= 0 and atol >= 0):
        raise ValueError(f"rtol = {rtol}, atol = {atol}: tolerances must be >= 0")
    pats = [_glob_regex(g) for g in ignore]
    timings = [re.compile(t) for t in text_timings]
    keys = frozenset(ignore_keys)
    fa, fb = _files(old), _files(new)
    every = fa | fb
    out = TreeComparison(old, new, rtol, atol)
    for rel in sorted(fa | fb):
        if any(p.fullmatch(rel) for p in pats):
            out.ignored.append(rel)
            continue
        kind = _KINDS.get(Path(rel).suffix.lower(), "bytes")
        res = FileResult(rel, kind)
        out.files.append(res)
        if rel not in fb:
            res.status = ONLY_OLD
            continue
        if rel not in fa:
            res.status = ONLY_NEW
            continue
        a, b = old / rel, new / rel
        try:
            if kind == "json":
                _compare_json(a, b, res, rtol, atol, keys)
            elif kind == "text":
                _compare_text(a, b, res, rtol, atol, timings, every)
            elif kind == "parquet":
                _compare_parquet(a, b, res, rtol, atol, keys)
            elif kind == "png":
                _compare_png(a, b, res)
            elif kind == "npz":
                _compare_npz(a, b, res, rtol, atol)
            elif kind == "npy":
                _compare_npy(a, b, res, rtol, atol)
            else:
                _compare_bytes(a, b, res)
        except (OSError, ValueError) as err:  # unreadable as its kind: compare the bytes
            res.status, res.differences, res.n_differences, res.max_rel = EQUAL, [], 0, 0.0
            _compare_bytes(a, b, res, note=f"not readable as {kind} "
                                           f"({type(err).__name__}: {err})")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tandemarm.compare OLD NEW [--rtol R] [--atol A]``: print the report;
    exit status 0 when the trees agree, 1 when they differ, 2 on bad input."""
    parser = argparse.ArgumentParser(
        prog="python -m tandemarm.compare",
        description="Compare two output trees of `tandemarm reproduce` to a tolerance "
                    "(numbers: |old - new| <= atol + rtol |new|).")
    parser.add_argument("old", type=Path, help="reference output folder")
    parser.add_argument("new", type=Path, help="output folder to check")
    parser.add_argument("--rtol", type=float, default=1e-9, help="relative tolerance (1e-9)")
    parser.add_argument("--atol", type=float, default=1e-12, help="absolute tolerance (1e-12)")
    parser.add_argument("--ignore", action="append", default=[], metavar="GLOB",
                        help="also ignore these relative paths (repeatable)")
    parser.add_argument("--max-diffs", type=int, default=5,
                        help="differences shown per file (5)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        res = compare_trees(args.old, args.new, rtol=args.rtol, atol=args.atol,
                            ignore=(*DEFAULT_IGNORE, *args.ignore))
    except (NotADirectoryError, ValueError) as err:
        print(f"tandemarm.compare: error: {err}", file=sys.stderr)
        return 2
    try:
        print(res.render(max_diffs=args.max_diffs))
    except BrokenPipeError:  # `... | head`: the reader has what it wanted
        sys.stderr.close()
    return 0 if res.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
