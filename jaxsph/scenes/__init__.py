"""Scene registry: ``build(name, **overrides) -> (cfg, params, state)``.

Each scene module provides ``DEFAULTS`` (the keys ``--set`` accepts), ``build(**overrides)``,
``run_plan(cfg, params)`` -> (n_frames, steps_per_frame) (its plan keys in its own units, ending in
``_plan.frames_plan``) and ``validate(size)`` -> metric dicts. Tank scenes build on ``_tank.py``.
"""
from __future__ import annotations

from . import abrasive_impact, awj_impact, colliding_rings, dam_break, hydrostatic, oscillating_plate, sedimentation

SCENES = {"hydrostatic": hydrostatic, "dam_break": dam_break, "sedimentation": sedimentation,
          "oscillating_plate": oscillating_plate, "colliding_rings": colliding_rings,
          "abrasive_impact": abrasive_impact, "awj_impact": awj_impact}


def get(name: str):
    try:
        return SCENES[name]
    except KeyError:
        raise ValueError(f"scene: unknown name {name!r}; valid: {sorted(SCENES)}") from None


def build(name: str, **overrides):
    """(cfg, params, state) of scene ``name``; unknown override keys raise a ValueError listing the valid ones."""
    return get(name).build(**overrides)


def names() -> list:
    return sorted(SCENES)
