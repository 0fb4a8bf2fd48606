"""jaxsph — a differentiable JAX SPH / SPH–DEM solver for fluid–particle–solid flows.

Public API (re-exports only)::

    cfg, params, state = jaxsph.scenes.build("dam_break", dx=0.02)
    result = jaxsph.run(cfg, params, state, n_frames=..., steps_per_frame=...)
"""
from . import diagnostics, eos, io, kernels, neighbors, params, plotting, scenes
from .config import FluidModel, Physics, SceneConfig, WallModel
from .integrate import (SimulationError, check_dt, make_step, prepare, rollout, run, stability_bounds, stable_dt,
                        trace_count)
from .params import FluidParams, Params
from .state import State, make_state

__version__ = "0.1.0"

__all__ = [
    "FluidModel", "FluidParams", "Params", "Physics", "SceneConfig", "SimulationError", "State", "WallModel",
    "check_dt", "diagnostics", "eos", "io", "kernels", "make_state", "make_step", "neighbors", "params",
    "plotting", "prepare", "rollout", "run", "scenes", "stability_bounds", "stable_dt", "trace_count",
]
