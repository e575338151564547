"""The rows of a campaign's results: one per finished run, their columns and units.

A campaign directory (``tandemarm campaign run SPEC --out DIR``) holds:

* ``campaign.json`` — the specification as read, its digest and the batch size (a directory
  belongs to one specification: another is refused);
* ``parts/<controller>-<first index>.parquet`` — the rows of one finished batch, written
  atomically (a temporary file renamed) as the batch finishes: a part is whole or absent, so
  a campaign killed at any point and started again flies only the runs no part holds;
* ``traj/<controller>-<index>.npz`` — the trajectories kept (a sample of runs and the worst
  ones, :data:`KEEP_SAMPLE`, :data:`KEEP_WORST`);
* ``runs.parquet`` — every row once, sorted by controller and index, written when the
  campaign is complete (its ``traj_file`` column filled).

Columns (:data:`METRICS` for the figures of merit):

``controller`` (str), ``index`` (int, the run), ``draw.<name>`` (each uncertain quantity as
drawn: a fraction for a relative parameter, an offset in the parameter's unit for an absolute
one, the value for a choice or for ``payload`` [kg]; ``gust`` a severity string),
``noise_seed``, ``gust_seed``, ``joint_seed`` (int), the metrics, ``lost`` (bool, the run
left the flight envelope :data:`tandemarm.sim.envelope.LOST_CONTROL`), ``lost_at_s``,
``diverged`` (bool, the state became non-finite), ``diverged_at_s``, ``error`` (str, why a
run could not be flown, e.g. a drawn vehicle without a hover trim; ``""`` if it flew) and
``traj_file`` (str, relative to the directory; ``""`` if not kept). A metric a mission does
not define (the gripper error of scenario 1) is NaN.

For missions of several runs (scenario 1's four steps, scenario 4's three pushes) a row is
the whole mission: errors and saturation times are the largest over its runs, ``lost`` is
any of them, ``lost_at_s`` the earliest.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BATCH_SIZE", "FLAGS", "KEEP_SAMPLE", "KEEP_WORST", "METRICS", "PRIMARY", "SEED_COLUMNS",
           "Metric", "draw_column", "metric"]


@dataclass(frozen=True)
class Metric:
    """One figure of merit of a row: column ``name``, unit, description, and the missions
    that define it (``()``: every mission). Lower is better for every metric."""

    name: str
    unit: str
    text: str
    missions: tuple[str, ...] = ()


METRICS = (
    Metric("rmse_x_m", "m", "position RMSE x"),
    Metric("rmse_y_m", "m", "position RMSE y"),
    Metric("rmse_z_m", "m", "position RMSE z"),
    Metric("rmse_psi_deg", "deg", "heading RMSE"),
    Metric("ee_max_m", "m", "gripper error, max", ("3.1", "3.2", "3.3", "4", "user")),
    Metric("ee_rms_m", "m", "gripper error, RMS", ("3.1", "3.2", "3.3", "4", "user")),
    Metric("t5_x_s", "s", "step x: time to within 5 %", ("1",)),
    Metric("t5_y_s", "s", "step y: time to within 5 %", ("1",)),
    Metric("t5_z_s", "s", "step z: time to within 5 %", ("1",)),
    Metric("t5_psi_s", "s", "step ψ: time to within 5 %", ("1",)),
    Metric("overshoot_pct", "%", "step overshoot, largest axis", ("1",)),
    Metric("steady_error_m", "m", "steady error after the step, largest axis (ψ: 1° counted "
           "as 1 cm)", ("1",)),
    Metric("push_max_m", "m", "gripper displaced by the push, largest", ("4",)),
    Metric("push_recovery_s", "s", "back within 5 mm after the push's onset, longest", ("4",)),
    Metric("sat_rotor_s", "s", "time with a rotor speed at its limit"),
    Metric("sat_vane_s", "s", "time with a vane at its travel limit"),
    Metric("sat_joint_s", "s", "time with a joint torque at its limit"),
    Metric("attitude_max_deg", "deg", "largest roll or pitch"),
    Metric("gust_side_max_m_s", "m/s", "largest gust across the heading (0 in calm air)"),
    Metric("gust_side_rms_m_s", "m/s", "RMS of the gust across the heading (0 in calm air)"),
    Metric("governor_share", "-", "share of samples whose joint reference the posture "
           "governor reshaped (0 for controllers without one)"),
)

#: The metric a mission's runs are ranked by (the worst runs' trajectories are kept, the
#: sensitivity is computed on it).
PRIMARY = {"1": "rmse_x_m", "2": "rmse_y_m", "3.1": "ee_max_m", "3.2": "ee_max_m",
           "3.3": "ee_max_m", "4": "push_max_m", "user": "ee_max_m"}

#: Per-run seeds drawn with the run (:class:`tandemarm.campaign.spec.RunDraw`).
SEED_COLUMNS = ("noise_seed", "gust_seed", "joint_seed")
#: Outcome columns of every row.
FLAGS = ("lost", "lost_at_s", "diverged", "diverged_at_s", "error", "traj_file")

#: Default runs per compiled batch (a resumed campaign keeps its directory's).
BATCH_SIZE = 16

#: Runs whose trajectories are kept regardless of their metrics: indices 0 … KEEP_SAMPLE − 1
#: of each controller (a sample of ordinary runs).
KEEP_SAMPLE = 3
#: Worst runs per controller (by :data:`PRIMARY`) whose trajectories are kept.
KEEP_WORST = 3


def metric(name: str) -> Metric:
    """The :class:`Metric` of column ``name``; KeyError naming the known ones otherwise."""
    for m in METRICS:
        if m.name == name:
            return m
    raise KeyError(f"metric {name!r}: known {[m.name for m in METRICS]}")


def draw_column(name: str) -> str:
    """Column of the uncertain quantity ``name`` (``draw.<name>``)."""
    return f"draw.{name}"
