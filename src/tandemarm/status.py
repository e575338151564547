"""Exit statuses of the ``tandemarm`` command (one owner; README "Exit status").

* :data:`OK` (0) — the job ran and every flown run stayed in control;
* :data:`FAILED` (1) — a stage of ``tandemarm reproduce`` failed (its log names why);
* :data:`BAD_INPUT` (2) — bad input: a parameter file, an argument, an impossible trim;
  one line on stderr names what and the allowed range, nothing was computed;
* :data:`LOST` (3) — the job ran to the end and wrote everything it computed, but a flown
  run diverged or lost control (:func:`tandemarm.sim.metrics.lost_control`; in
  ``identify`` a flight left the hover envelope); the runs are named on stderr;
* :data:`INTERRUPTED` (130) — stopped by Ctrl-C / SIGINT (128 + 2, the shell's
  convention); queued work was cancelled.
"""

from __future__ import annotations

__all__ = ["BAD_INPUT", "FAILED", "INTERRUPTED", "LOST", "OK"]

OK = 0
FAILED = 1
BAD_INPUT = 2
LOST = 3
INTERRUPTED = 130
