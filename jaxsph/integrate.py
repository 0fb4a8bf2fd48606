"""Time stepping: the step as stages, and the scans over steps and frames.

Scheme: kick–drift–kick leapfrog (velocity Verlet) with one right-hand-side
evaluation per step::

    v½ = vⁿ + ½Δt aⁿ,          ρ̄½ = ρ̄ⁿ + ½Δt Dⁿ
    xⁿ⁺¹ = xⁿ + Δt v½
    aⁿ⁺¹, Dⁿ⁺¹ = rhs(xⁿ⁺¹, vⁿ + Δt aⁿ, ρ̄ⁿ + Δt Dⁿ)
    vⁿ⁺¹ = v½ + ½Δt aⁿ⁺¹,      ρ̄ⁿ⁺¹ = ρ̄½ + ½Δt Dⁿ⁺¹

Why: it is symplectic and time-reversible for the conservative (pressure)
part, so energy does not drift over the 10⁵–10⁶ steps of a weakly
compressible run, it is second order, and it costs one force evaluation per
step (a predictor–corrector costs two). Velocity-dependent terms (viscosity)
see a first-order velocity predictor, as in Monaghan's (2005) leapfrog.

One step (:func:`make_step`) is five stages, each under ``jax.named_call`` so a profile
attributes its time: ``predict`` → ``neighbours`` → ``evaluate`` → ``correct`` → ``errors``.
Each sub-model the scene declares (SPH particles, rigid bodies, DEM disks, solid stress)
supplies its own part of the predictor and corrector (:mod:`jaxsph.steppers`).

``rollout`` = outer ``lax.scan`` over frames × inner ``lax.scan`` over steps,
jit-compiled once per (scene config, frame and step counts, capacities). The
host loop in :func:`jaxsph.driver.run` handles chunks: progress bar, overflow check and
recompute, NaN/escape decoding, HDF5 writes. It never syncs per step.

The stability bounds and input checks live in :mod:`jaxsph.stability`, the compiler options in
:mod:`jaxsph.compilation`, the host driver in :mod:`jaxsph.driver`; their names stay importable
from here (``integrate.run``, ``integrate.check_dt``, ``integrate.jit_tuned``, ...).
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors, steppers
from .compilation import CPU_COMPILER_OPTIONS, _replicated, jit_tuned  # noqa: F401 (re-exported)
from .physics import make_rhs
from .stability import (ACOUSTIC_CFL, DEFAULT_SAFETY, FORCE_NUMBER, FULL_CFL_DAMPING,  # noqa: F401 (re-exported)
                        MIN_FLUID_DAMPING, SOLID_CFL, VISCOUS_NUMBER, WEAK_DAMPING_CFL, _max_speed,
                        check_dissipation, check_dt, check_state, fluid_damping, stability_bounds, stable_dt)
from .state import State
from .steppers import drift_bodies as _drift_bodies, kick_bodies as _kick_bodies  # noqa: F401 (re-exported)

# The host driver imports this module, so its names are re-exported lazily (PEP 562).
_DRIVER_NAMES = ("MAX_RECOMPUTES", "RunResult", "SimulationError", "_frames_before", "_write_chunk",
                 "checkpoint_arrays", "restore", "run", "split_frames")


def __getattr__(name):
    if name in _DRIVER_NAMES:
        from . import driver

        return getattr(driver, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---- one step --------------------------------------------------------------------

_TRACES = {"rollout": 0}


def trace_count() -> int:
    """How many times :func:`rollout` has been traced (compiled) in this process."""
    return _TRACES["rollout"]


def make_step(cfg, member_axis=None):
    """``step(params, state, nbrs) -> (state, nbrs)``: one leapfrog step with error bits.
    ``member_axis``: name of an enclosing ensemble vmap axis (the neighbour-rebuild decision is
    then shared by all members, :func:`jaxsph.neighbors.update`).

    The stages (module docstring) over the sub-models of :func:`jaxsph.steppers.for_scene`,
    composed here at trace time from the static config. DEM disks follow the same kick–drift–kick
    (translation and rotation, eqs. 14–15); the rates of all sub-models are evaluated together at
    the predicted state, so the coupling forces on disk and fluid are equal and opposite at the
    same instant."""
    rhs = make_rhs(cfg)
    box = jnp.asarray(cfg.box)
    models = steppers.for_scene(cfg)
    has_dem = cfg.physics.dem is not None

    @jax.named_call
    def predict(params, state):
        pred, memos = state, []
        for m in models:
            pred, memo = m.predict(params, state, pred)
            memos.append(memo)
        return pred, memos

    @jax.named_call
    def neighbours(pred, nbrs):
        new_nbrs = neighbors.update(cfg, pred.position, pred.dem.position if has_dem else None, nbrs, member_axis)
        for m in models:
            pred = m.after_update(pred, nbrs, new_nbrs)
        return pred, new_nbrs

    @jax.named_call
    def evaluate(params, pred, nbrs):
        return rhs(params, pred, nbrs)

    @jax.named_call
    def correct(params, state, pred, rates, memos):
        # the clock; a sub-model the scene does not declare leaves its field None
        new = state._replace(time=state.time + params.dt, step=state.step + 1, dem=None, solid=None, rigid=None,
                             pool=state.pool)
        for m, memo in zip(models, memos):
            new = m.correct(params, state, pred, rates, memo, new)
        return new

    @jax.named_call
    def errors(state):
        return steppers.flag_errors(models, state, box)

    def step(params, state: State, nbrs):
        pred, memos = predict(params, state)
        pred, nbrs = neighbours(pred, nbrs)
        rates = evaluate(params, pred, nbrs)
        return errors(correct(params, state, pred, rates, memos)), nbrs

    return step


# ---- rollout ---------------------------------------------------------------------

def default_save(params, state: State) -> dict:
    """Per-frame output ``save_fn(params, state)``: positions, velocities and densities (and the
    DEM disks' position, velocity, angle and angular velocity, when the scene has them)."""
    out = {"position": state.position, "velocity": state.velocity, "density": state.density}
    if state.dem is not None:
        out.update(dem_position=state.dem.position, dem_velocity=state.dem.velocity,
                   dem_angle=state.dem.angle, dem_omega=state.dem.omega)
    if state.solid is not None:
        out.update(solid_stress=state.solid.stress, solid_plastic_strain=state.solid.plastic_strain)
    if state.pool is not None:
        from .boundaries import pool_counts

        out["role"] = jnp.full(state.density.shape, -1, jnp.int32).at[:state.pool.role.shape[0]].set(state.pool.role)
        out.update(pool_counts(state.pool, state.mass[:state.pool.role.shape[0]]))
    if state.rigid is not None:
        out.update(rigid_position=state.rigid.position, rigid_velocity=state.rigid.velocity,
                   rigid_angle=state.rigid.angle, rigid_omega=state.rigid.omega)
    return out


@jit_tuned(static_argnames=("cfg", "n_frames", "steps_per_frame", "save_fn", "checkpoint", "member_axis"))
def rollout(cfg, params, state, nbrs, n_frames: int, steps_per_frame: int,
            save_fn: Callable = default_save, checkpoint: bool = False, member_axis=None):
    """Advance ``n_frames × steps_per_frame`` steps; return ``(state, nbrs, frames)``.

    frames: pytree of ``save_fn(params, state)`` stacked over frames (leading axis n_frames), plus
    ``"time"``. ``checkpoint=True`` wraps the inner scan in ``jax.checkpoint`` so reverse-mode
    memory grows with the number of frames, not steps. ``member_axis``: set by
    :mod:`jaxsph.ensemble` when this runs inside its named vmap.
    """
    _TRACES["rollout"] += 1
    step = make_step(cfg, member_axis)

    def inner(carry, _):
        s, nb = carry
        return step(params, s, nb), None

    def frame(carry, _):
        (s, nb), _ = jax.lax.scan(inner, carry, None, length=steps_per_frame)
        out = dict(save_fn(params, s))
        out["time"] = s.time
        return (s, nb), out

    if checkpoint:
        frame = jax.checkpoint(frame)
    (state, nbrs), frames = jax.lax.scan(frame, (state, nbrs), None, length=n_frames)
    return state, nbrs, frames


@jit_tuned(static_argnames=("cfg",))
def evaluate_rates(cfg, params, state, nbrs):
    """State with the accelerations (and density rates) of its own positions and velocities."""
    rates = make_rhs(cfg)(params, state, nbrs)
    state = state._replace(acceleration=rates.acceleration, density_rate=rates.density_rate)
    if rates.solid is not None:
        state = state._replace(solid=state.solid._replace(stress_rate=rates.solid.stress_rate))
    if rates.rigid is not None:
        state = state._replace(rigid=state.rigid._replace(acceleration=rates.rigid.acceleration,
                                                          angular_acceleration=rates.rigid.angular_acceleration,
                                                          contact_force=rates.rigid.contact_force,
                                                          fluid_force=rates.rigid.fluid_force))
    if rates.dem is not None:
        # The spring histories stay as they are: evaluating rates is not a step.
        state = state._replace(dem=state.dem._replace(acceleration=rates.dem.acceleration,
                                                      angular_acceleration=rates.dem.angular_acceleration,
                                                      fluid_force=rates.dem.coupling_force,
                                                      porosity=rates.dem.porosity,
                                                      fluid_velocity=rates.dem.fluid_velocity))
    return state


def align_springs(cfg, state, nbrs):
    """State whose DEM spring histories have the shapes the scene needs: ``wall_spring [M, W]``
    for the W DEM walls, ``pair_spring`` as the DEM–DEM list in ``nbrs``. A mismatched history is
    replaced by zeros (a fresh start) if it is all zeros; one that carries contacts must come with
    the list it is aligned with (ValueError). Host side."""
    if cfg.physics.dem is None or state.dem is None:
        return state
    d = state.dem
    shapes = {"wall_spring": (cfg.n_dem, len(cfg.physics.dem.walls)),
              "pair_spring": nbrs.dem.idx.shape if cfg.dem_pair_contacts else (cfg.n_dem, 0)}
    changes = {}
    for name, shape in shapes.items():
        old = getattr(d, name)
        if old.shape == tuple(shape):
            continue
        if np.any(np.asarray(old) != 0):
            raise ValueError(f"state.dem.{name}: shape {old.shape} with contact history does not match the "
                             f"scene's {tuple(shape)}; pass the neighbour list it was aligned with (nbrs=...)")
        changes[name] = jnp.zeros(shape, d.position.dtype)
    return state._replace(dem=d._replace(**changes)) if changes else state


def prepare(cfg, params, state, capacity: int | None = None):
    """Allocate the neighbour lists (host) and evaluate the initial rates. Returns (state, nbrs)."""
    nbrs = neighbors.allocate(cfg, state, capacity)
    state = align_springs(cfg, state, nbrs)
    return evaluate_rates(cfg, params, state, nbrs), nbrs
