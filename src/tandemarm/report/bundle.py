"""The JavaScript libraries the HTML report inlines: plotly.js and three.js.

A report opens from disk with no network, so every library is in the file:

* plotly.js from the ``plotly`` Python package (:func:`plotly.offline.get_plotlyjs`), once
  per page;
* three.js 0.187 (``vendor/three/``: ``three.core.js``, ``three.module.js`` and the
  ``OrbitControls`` add-on, MIT licence, from the npm package ``three``; ``vendor/README.md``
  says how to refresh them). three.js ships only as ES modules, and a module script inside
  an HTML file cannot import another inline one. :func:`classic_script` turns each module
  into a function called in dependency order: its ``import {…} from`` becomes a
  destructuring of the module it names, its ``export {…}`` the returned object. The result
  defines the globals ``THREE`` (every export of ``three``, ``OrbitControls`` included).
"""

from __future__ import annotations

import functools
import json
import re
from importlib import resources

__all__ = ["THREE_VERSION", "classic_script", "plotly_js", "three_js"]

#: The vendored three.js release.
THREE_VERSION = "0.187.0"

_IMPORT = re.compile(r"^import\s*\{([^}]*)\}\s*from\s*['\"]([^'\"]+)['\"]\s*;?", re.M)
_EXPORT = re.compile(r"^export\s*\{([^}]*)\}\s*(?:from\s*['\"]([^'\"]+)['\"])?\s*;?", re.M)
_OTHER = re.compile(r"^(?:import|export)\b", re.M)


def _names(spec: str) -> list[tuple[str, str]]:
    """``a, b as c`` → [(a, a), (b, c)]: (name in the source module, local/exported name)."""
    out = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        bits = part.split()
        if len(bits) == 1:
            out.append((bits[0], bits[0]))
        elif len(bits) == 3 and bits[1] == "as":
            out.append((bits[0], bits[2]))
        else:
            raise ValueError(f"cannot read the import/export specifier {part!r}")
    return out


def classic_script(source: str, name: str, aliases: dict[str, str]) -> str:
    """One ES module as a classic script that stores its exports in ``__tmods[name]``.

    Parameters
    ----------
    source : str
        The module's text: only ``import {…} from '…'``, ``export {…}`` and
        ``export {…} from '…'`` statements (Rollup's output, as three.js ships).
    name : str
        Key of this module in the ``__tmods`` registry.
    aliases : dict
        Import specifier (``'./three.core.js'``, ``'three'``) → registry key of a module
        converted before this one.

    Raises
    ------
    ValueError
        Another kind of import or export statement, or an import of a module not in
        ``aliases``.
    """
    def key(spec: str) -> str:
        if spec not in aliases:
            raise ValueError(f"{name}: imports {spec!r}, which is not bundled")
        return aliases[spec]

    head: list[str] = []
    exports: list[str] = []

    def imp(m: re.Match[str]) -> str:
        pairs = _names(m.group(1))
        head.append("const {" + ", ".join(f"{a}: {b}" for a, b in pairs) + "} = __tmods["
                    + json.dumps(key(m.group(2))) + "];")
        return ""

    def exp(m: re.Match[str]) -> str:
        pairs = _names(m.group(1))
        if m.group(2):
            src = "__tmods[" + json.dumps(key(m.group(2))) + "]"
            exports.extend(f"{b}: {src}.{a}" for a, b in pairs)
        else:
            exports.extend(f"{b}: {a}" for a, b in pairs)
        return ""

    body = _IMPORT.sub(imp, source)
    body = _EXPORT.sub(exp, body)
    left = _OTHER.search(body)
    if left:
        line = body[left.start():body.find("\n", left.start())]
        raise ValueError(f"{name}: an import/export this converter does not read: {line[:80]!r}")
    return ("__tmods[" + json.dumps(name) + "] = (function () {\n'use strict';\n"
            + "\n".join(head) + "\n" + body + "\nreturn {" + ", ".join(exports) + "};\n})();\n")


def _vendor(name: str) -> str:
    return (resources.files("tandemarm.report") / "vendor" / "three" / name).read_text(
        encoding="utf-8")


@functools.cache
def three_js() -> str:
    """three.js and its OrbitControls as one classic script defining ``window.THREE``."""
    core = classic_script(_vendor("three.core.js"), "core", {})
    module = classic_script(_vendor("three.module.js"), "three", {"./three.core.js": "core"})
    orbit = classic_script(_vendor("OrbitControls.js"), "orbit", {"three": "three"})
    lic = _vendor("LICENSE").strip().replace("*/", "* /")
    return ("/* three.js " + THREE_VERSION + " (npm package three), bundled for an offline "
            "page by tandemarm.report.bundle.\n" + lic + "\n*/\n"
            "var __tmods = {};\n" + core + module + orbit
            + "window.THREE = Object.assign({}, __tmods.core, __tmods.three, __tmods.orbit);\n")


@functools.cache
def plotly_js() -> str:
    """plotly.js, minified, as the ``plotly`` package ships it (with its licence header)."""
    from plotly.offline import get_plotlyjs  # lazy (heavy): only where a report is written

    return get_plotlyjs()
