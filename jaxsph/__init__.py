"""jaxsph — a differentiable JAX SPH / SPH–DEM solver for fluid–particle–solid flows.

Public API (re-exports only)::

    cfg, params, state = jaxsph.scenes.build("dam_break", dx=0.02)
    result = jaxsph.run(cfg, params, state, n_frames=..., steps_per_frame=...)
"""
from . import (calibrate, coupling, dem, diagnostics, ensemble, eos, io, kernels, neighbors, params, plotting, rigid,
               scenes, solid)
from .config import CouplingModel, DemModel, FluidModel, Physics, RigidModel, SceneConfig, SolidModel, WallModel
from .driver import SimulationError, run
from .integrate import evaluate_rates, make_step, prepare, rollout, trace_count
from .stability import check_dt, stability_bounds, stable_dt
from .params import CouplingParams, DemParams, FluidParams, Params, RigidParams, SolidParams
from .rigid import RigidState
from .state import DemState, SolidState, State, make_dem_state, make_solid_state, make_state

__version__ = "0.1.0"

__all__ = [
    "CouplingModel", "CouplingParams", "DemModel", "DemParams", "DemState", "FluidModel", "FluidParams", "Params",
    "Physics", "RigidModel", "RigidParams", "RigidState", "SceneConfig", "SimulationError", "SolidModel", "SolidParams", "SolidState", "State", "WallModel",
    "calibrate", "check_dt", "coupling", "dem", "diagnostics", "ensemble", "eos", "evaluate_rates", "io", "kernels", "rigid",
    "make_dem_state", "make_solid_state", "make_state", "make_step", "neighbors", "params", "plotting", "prepare", "rollout", "run",
    "scenes", "solid", "stability_bounds", "stable_dt", "trace_count",
]
