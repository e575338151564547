"""What an output directory holds, read for the HTML report.

Three layouts are recognised (several may be present at once):

* ``tandemarm reproduce``'s folder: ``manifest.json``, ``trim.json``, ``audit/audit.json``
  and ``audit.md``, ``controller_*.json`` and ``scenarios/`` (below);
* ``tandemarm scenario``'s folder: ``scenario_<name>.parquet`` (+ ``metrics_<name>.json``,
  ``scenarios.md``, ``figures/``), in the folder itself or in its ``scenarios/``;
* a campaign folder (``tandemarm campaign run``): ``campaign.json``, ``runs.parquet`` or
  ``parts/``, ``summary.json``/``summary.md`` and the kept trajectories ``traj/*.npz``.

Whatever is missing is left out of the report (and listed in :attr:`Contents.missing`); a
folder that holds none of them is a :class:`ReportError` naming what was looked for.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Contents", "ReportError", "load_contents", "scenario_sort_key"]


class ReportError(ValueError):
    """A directory the report cannot be made of (the message names the path and what is
    missing)."""


@dataclass
class Contents:
    """The files of an output directory, read (None / empty where absent)."""

    root: Path
    manifest: dict[str, Any] | None = None
    trims: list[dict[str, Any]] | None = None
    audit: dict[str, Any] | None = None
    audit_md: str | None = None
    controllers: dict[str, dict[str, Any]] = field(default_factory=dict)  # file stem → JSON
    scenario_dir: Path | None = None
    scenario_files: dict[str, Path] = field(default_factory=dict)  # name → parquet
    scenario_figures: list[Path] = field(default_factory=list)  # the PNG files
    campaign: dict[str, Any] | None = None  # campaign.json
    campaign_summary: dict[str, Any] | None = None  # summary.json
    campaign_md: str | None = None
    missing: list[str] = field(default_factory=list)  # what a full reproduction has, absent here
    notes: list[str] = field(default_factory=list)  # files present but unreadable


def scenario_sort_key(name: str) -> tuple[Any, ...]:
    """Scenario names in their natural order (1, 2, 3.1, …, 4, then the others)."""
    try:
        return (0, *[int(p) for p in name.split(".")])
    except ValueError:
        return (1, name)


def _json(path: Path, c: Contents) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        c.notes.append(f"{path.name}: not readable JSON ({err}); left out")
        return None


def _text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None


def load_contents(directory: str | os.PathLike[str]) -> Contents:
    """Read what ``directory`` holds (module docstring).

    Parameters
    ----------
    directory : path
        An output folder of ``tandemarm reproduce``, ``tandemarm scenario`` or a campaign.

    Returns
    -------
    Contents

    Raises
    ------
    ReportError
        The folder does not exist or holds none of the recognised files.
    """
    root = Path(directory)
    if not root.is_dir():
        raise ReportError(f"{root}: {'not a directory' if root.exists() else 'no such directory'}")
    c = Contents(root=root)
    if (root / "manifest.json").is_file():
        c.manifest = _json(root / "manifest.json", c)
    if (root / "trim.json").is_file():
        c.trims = _json(root / "trim.json", c)
    if (root / "audit" / "audit.json").is_file():
        c.audit = _json(root / "audit" / "audit.json", c)
        c.audit_md = _text(root / "audit" / "audit.md")
    for p in sorted(root.glob("controller_*.json")):
        d = _json(p, c)
        if isinstance(d, dict):
            c.controllers[p.stem.removeprefix("controller_")] = d
    for cand in (root, root / "scenarios"):
        files = {m.group(1): p for p in sorted(cand.glob("scenario_*.parquet"))
                 if (m := re.fullmatch(r"scenario_(.+)\.parquet", p.name))}
        if files:
            c.scenario_dir = cand
            c.scenario_files = dict(sorted(files.items(), key=lambda kv: scenario_sort_key(kv[0])))
            c.scenario_figures = sorted((cand / "figures").glob("*.png"))
            break
    if (root / "campaign.json").is_file():
        c.campaign = _json(root / "campaign.json", c)
        if (root / "summary.json").is_file():
            c.campaign_summary = _json(root / "summary.json", c)
        c.campaign_md = _text(root / "summary.md") if (root / "summary.md").is_file() else None
    found = any([c.manifest, c.trims, c.audit, c.controllers, c.scenario_files, c.campaign])
    if not found:
        raise ReportError(
            f"{root}: nothing to report: no manifest.json, trim.json, audit/audit.json, "
            "controller_*.json, scenario_*.parquet (here or in scenarios/) or campaign.json "
            "(give an output folder of `tandemarm reproduce`, `tandemarm scenario` or "
            "`tandemarm campaign run`)")
    if c.campaign is None:
        for what, have in (("trim.json", c.trims), ("audit/audit.json", c.audit),
                           ("controller_*.json", c.controllers),
                           ("scenario_*.parquet", c.scenario_files)):
            if not have:
                c.missing.append(what)
    return c
