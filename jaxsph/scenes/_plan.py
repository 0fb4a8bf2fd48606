"""The run plan every scene's ``run_plan`` ends in: (n_frames, steps_per_frame) from times [s].

A scene's ``run_plan(cfg, params, ...)`` keeps its own keywords and units (dam_break's
dimensionless T, the plate's theory periods), checks them, converts them to seconds and calls
:func:`frames_plan` with two of ``t_end``, ``frame_dt`` and ``n_frames``:

    t_end, n_frames     n_frames frames of ceil(t_end / n_frames / dt) steps: the run covers t_end
                        (hydrostatic, colliding_rings, abrasive_impact)
    t_end, frame_dt     frames of max(1, round(frame_dt / dt)) steps, as many as cover t_end
                        (dam_break, sedimentation)
    frame_dt, n_frames  n_frames frames of ceil(frame_dt / dt) steps, each at least frame_dt long
                        (oscillating_plate)

The ceilings are taken to a relative 1e-12 (:func:`ceil`): an end time that is a whole number of
steps or frames up to the round-off of the division (t_end = 1.3 s, frame_dt = 0.05 s at
dt = 2e-6 s in float64: 1.3 / (25000 × 2e-6) = 26.000000000000004) gives that number, not one
more. Before this helper the plans took plain ceilings, and hydrostatic divided in the order
t_end / dt / n_frames; both differ from the rule above only at such ties (float64 runs with a
round, given dt; a float32 dt is never that close to a round value), and there they ran one
step per frame, or one frame, more than asked.
"""
from __future__ import annotations

import math

from . import _checks as C

TIE_RTOL = 1e-12


def ceil(x: float) -> int:
    """ceil(x), except that x within TIE_RTOL (relative) of an integer is that integer."""
    k = round(x)
    return int(k) if abs(x - k) <= TIE_RTOL * abs(x) else int(math.ceil(x))


def frames_plan(params, t_end=None, frame_dt=None, n_frames=None) -> tuple[int, int]:
    """(n_frames, steps_per_frame) from exactly two of ``t_end`` [s], ``frame_dt`` [s] and
    ``n_frames`` (see the module docstring) at the time step ``params.dt`` (:func:`_checks.plan_dt`).
    The caller checks the values (with its own names and units)."""
    given = [k for k, v in (("t_end", t_end), ("frame_dt", frame_dt), ("n_frames", n_frames)) if v is not None]
    if len(given) != 2:
        raise TypeError(f"frames_plan: give exactly two of t_end, frame_dt, n_frames (got {given})")
    dt = C.plan_dt(params)
    if frame_dt is None:
        frame_dt = t_end / n_frames
    if n_frames is not None:
        return int(n_frames), ceil(frame_dt / dt)
    spf = max(1, int(round(frame_dt / dt)))
    return ceil(t_end / (spf * dt)), spf
