"""The one file policy of tandemarm: how values become JSON, and how every file is written.

JSON (:func:`jsonable`, :func:`dumps`, :func:`write_json`) is strict: a reader in any
language parses it.

* NumPy scalars and arrays become Python numbers and (nested) lists; tuples become lists.
* NaN becomes ``null``; ±∞ the strings ``"inf"`` and ``"-inf"``. :func:`number` reads
  them back.
* A complex number or array becomes ``{"real": …, "imag": …}``, with the same shape in
  each part.
* Mapping keys become strings; a tuple key joins its parts with ``"|"``, e.g.
  ``("u", "u_lat")`` → ``"u|u_lat"``.
* Anything else (a path, an enum) becomes its ``str``.

Every file (:func:`atomic_write`, :func:`write_text`, :func:`write_json`,
:func:`save_figure`) is written to a temporary name beside its target and renamed into
place, so a reader never sees a half-written file and two processes writing the same file
cannot tear it.

Figures (:func:`new_figure`) are matplotlib ``Figure`` objects on their own Agg canvas: no
``pyplot``, no global state, and no backend switched behind the caller's back.

This module imports nothing from tandemarm: every module that writes files sits above it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write", "dumps", "jsonable", "new_figure", "number", "save_figure",
           "write_json", "write_text"]


def jsonable(obj: Any) -> Any:
    """A strict-JSON copy of ``obj`` (the conventions of the module docstring)."""
    if isinstance(obj, Mapping):
        return {("|".join(map(str, k)) if isinstance(k, tuple) else str(k)): jsonable(v)
                for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if np.iscomplexobj(obj):
            return {"real": jsonable(obj.real.tolist()), "imag": jsonable(obj.imag.tolist())}
        return jsonable(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if isinstance(obj, complex | np.complexfloating):
        return {"real": jsonable(float(np.real(obj))), "imag": jsonable(float(np.imag(obj)))}
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def number(v: Any) -> float:
    """A number written by :func:`jsonable` read back as a float (``null`` → NaN,
    ``"inf"``/``"-inf"`` → ±∞)."""
    if v is None:
        return math.nan
    if isinstance(v, str) and v in ("inf", "-inf", "nan"):
        return float(v)
    return float(v)


def dumps(obj: Any, indent: int | None = 2) -> str:
    """``obj`` as strict JSON text (:func:`jsonable`; a bare NaN can never be written)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path`` and rename it into place
    (parents created); the temporary file is removed if ``write`` fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON (:func:`dumps`) to ``path`` atomically."""
    return write_text(path, dumps(obj, indent=indent))


def new_figure(width_in: float, height_in: float, **kwargs: Any) -> Any:
    """A matplotlib ``Figure`` of ``width_in`` × ``height_in`` inches on its own Agg canvas
    (``kwargs`` go to ``Figure``, e.g. ``layout="constrained"``)."""
    # lazy (heavy): matplotlib loads with the first figure, not with tandemarm (~1 s)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def fixed_margins(fig: Any, *, left: float = 0.85, right: float = 0.25, top: float = 0.65,
                  bottom: float = 0.6, wgap: float = 0.85, hgap: float = 0.3) -> None:
    """Place ``fig``'s subplot grid by fixed margins and gaps [inches] (figure edge to the
    axes; between columns, between rows), instead of a layout engine: ``constrained``
    draws every figure once more to measure its labels, 35-40 % of its time. The defaults
    leave room for tick labels and an axis label on the left and below, a suptitle and an
    axes title above."""
    w, h = fig.get_size_inches()
    gs = next((ax.get_subplotspec().get_gridspec() for ax in fig.axes
               if ax.get_subplotspec() is not None), None)
    nrows, ncols = gs.get_geometry() if gs is not None else (1, 1)
    aw = (w - left - right - (ncols - 1) * wgap) / ncols  # one axes' width [in]
    ah = (h - top - bottom - (nrows - 1) * hgap) / nrows
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h,
                        bottom=bottom / h, wspace=wgap / aw, hspace=hgap / ah)


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int) -> Path:
    """Write ``fig`` as a PNG of ``dpi`` dots per inch to ``path`` atomically."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
