"""Shared helpers for scene validation runs and their metric records."""
from __future__ import annotations

import math

from .. import diagnostics, driver


def metric(case, name, value, reference, tolerance, *, particles, steps, wall_s, source, rel_error=None,
           passed=None, **extra):
    """One validation record with the keys `jaxsph validate --json` prints.

    rel_error defaults to |value - reference| / |reference| (absolute error when reference is 0);
    pass defaults to rel_error <= tolerance.
    """
    value = float(value)
    if rel_error is None:
        rel_error = abs(value - reference) / abs(reference) if reference else abs(value - reference)
    if passed is None:
        passed = bool(math.isfinite(rel_error) and rel_error <= tolerance)
    return {"case": case, "metric": name, "value": value, "reference": reference, "rel_error": float(rel_error),
            "tolerance": tolerance, "pass": bool(passed), "particles": int(particles), "steps": int(steps),
            "wall_s": round(float(wall_s), 3), "source": source, **extra}


def save_with_energy(cfg):
    nf = cfg.n_fluid

    def save(params, state):
        return {"position": state.position, "velocity": state.velocity, "density": state.density,
                "kinetic_energy": diagnostics.kinetic_energy(state, slice(0, nf))}

    return save


_SAVE_CACHE = {}


def run_scene(cfg, params, state, n_frames, steps_per_frame, progress=False, writer=None):
    """driver.run with a save_fn that also records the fluid kinetic energy per frame.
    The save_fn is cached per config so repeated runs of one scene reuse the compiled rollout."""
    save = _SAVE_CACHE.setdefault(cfg, save_with_energy(cfg))
    return driver.run(cfg, params, state, n_frames=n_frames, steps_per_frame=steps_per_frame,
                      save_fn=save, progress=progress, writer=writer)
