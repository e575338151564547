"""The controllers the scenarios fly, by name: each a loop structure, its block parameters and
its design.

A controller is a :class:`Controller`: a closed-loop structure (a function returning a
:class:`~tandemarm.sim.closed_loop.Loop` whose exogenous signals are
:data:`~tandemarm.sim.closed_loop.SCENARIO_EXOGENOUS`, so that every scenario is the same
data for every controller), a function giving that loop's block parameters from the
controller's design, and a function making (or loading from the cache) the design.
:func:`tandemarm.sim.scenarios.run_scenarios`, the metrics, the figures, the report and the
command line take any registered controller by name; runs of controllers that share a loop
(the same ``group``) are simulated in one batch, one compiled program. docs/wbc.md, "Adding a
controller", walks through registering a new one.

Registered here:

``bc``
    the paper's basic controller: structured H∞ inner loop and outer PD (eqs 21–28);
``ac``
    the paper's adaptive controller: BC plus the L1 auxiliary loop (eqs 29–56), as the
    project reproduces it (docs/simulation.md);
``ac-rt``
    the AC with its outer PD retuned for the L1 filter that sits in its reference path
    (docs/paper-audit.md C3), :func:`tandemarm.control.composite.retune_for_l1`;
``wbc``
    tandemarm's whole-body controller (:mod:`tandemarm.control.wbc`, docs/wbc.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from tandemarm.control.composite import design_composite, retune_for_l1
from tandemarm.control.wbc import design_wbc
from tandemarm.sim.composite_loop import composite_block_params, composite_loop
from tandemarm.sim.wbc_loop import wbc_block_params, wbc_loop

__all__ = ["CONTROLLERS", "Controller", "controller", "designs_for", "names", "register"]


@dataclass(frozen=True)
class Controller:
    """One controller the scenarios can fly (module docstring).

    Attributes
    ----------
    name, label, title : str
        Registry name (``--controller NAME``), the short label of tables and legends, and a
        one-line description.
    group : str
        Controllers of one group share a loop structure and batch together.
    loop : callable(ts, delay, n_sub) -> Loop
    block_params : callable(design) -> dict
        The loop's block parameters for one run.
    design : callable(params, gains, progress) -> design
        The controller's design for a parameter set (cached on disk by the callee);
        ``gains`` is ``"ours"`` or ``"paper"`` for the paper's controllers and ignored by
        controllers that have one design.
    color : str
        Matplotlib colour of its traces.
    """

    name: str
    label: str
    title: str
    group: str
    loop: Callable[..., Any]
    block_params: Callable[[Any], dict[str, Any]]
    design: Callable[..., Any]
    color: str = "tab:gray"


CONTROLLERS: dict[str, Controller] = {}


def register(c: Controller) -> Controller:
    """Add (or replace) a controller in the registry; returns it."""
    if not c.name or any(ch.isspace() or ch == "," for ch in c.name):
        raise ValueError(f"controller name {c.name!r}: must be non-empty, without spaces "
                         "or commas")
    CONTROLLERS[c.name] = c
    return c


def controller(name: str) -> Controller:
    """The registered controller ``name``; a clear error listing the others otherwise."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"controller {name!r}: allowed {names()}") from None


def names() -> tuple[str, ...]:
    """Registered controller names, in registration order."""
    return tuple(CONTROLLERS)


# ------------------------------------------------------------------------ the paper's ones


def _composite_params(adaptive: bool) -> Callable[[Any], dict[str, Any]]:
    def bp(design) -> dict[str, Any]:
        return composite_block_params(design, adaptive=adaptive)

    return bp


def _composite_design(params, gains: str = "ours", progress=None):
    return design_composite(params, gains, progress=progress)


def _retuned_design(params, gains: str = "ours", progress=None):
    return retune_for_l1(_composite_design(params, gains, progress), progress=progress)


def _wbc_design(params, gains: str = "ours", progress=None):
    return design_wbc(params, progress=progress)


register(Controller("bc", "BC", "basic controller: H∞ inner loop + outer PD (eqs 21-28)",
                    "composite", composite_loop, _composite_params(False), _composite_design,
                    "tab:blue"))
register(Controller("ac", "AC", "adaptive controller: BC + L1 loop (eqs 29-56)", "composite",
                    composite_loop, _composite_params(True), _composite_design, "tab:red"))
register(Controller("ac-rt", "AC-rt", "AC with the outer PD retuned for the L1 filter "
                    "(audit C3)", "composite", composite_loop, _composite_params(True),
                    _retuned_design, "tab:orange"))
register(Controller("wbc", "WBC", "tandemarm's whole-body controller (docs/wbc.md)", "wbc",
                    wbc_loop, wbc_block_params, _wbc_design, "tab:green"))


def designs_for(names_: tuple[str, ...], params, gains: str, designs: Mapping[str, Any] | None,
                progress=None) -> dict[str, Any]:
    """The design of every controller in ``names_``: taken from ``designs`` where given
    (by controller name), designed (or loaded from the cache) otherwise."""
    out = dict(designs or {})
    for n in names_:
        if n not in out:
            out[n] = controller(n).design(params, gains, progress)
    return out
