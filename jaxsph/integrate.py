"""Time stepping: the step and the scans over steps and frames.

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

from . import boundaries, dem, neighbors, rigid, solid
from .compilation import CPU_COMPILER_OPTIONS, _replicated, jit_tuned  # noqa: F401 (re-exported)
from .physics import make_rhs
from .stability import (ACOUSTIC_CFL, DEFAULT_SAFETY, FORCE_NUMBER, FULL_CFL_DAMPING,  # noqa: F401 (re-exported)
                        MIN_FLUID_DAMPING, SOLID_CFL, VISCOUS_NUMBER, WEAK_DAMPING_CFL, _max_speed,
                        check_dissipation, check_dt, check_state, fluid_damping, stability_bounds, stable_dt)
from .state import ERR_ESCAPED, ERR_NAN, State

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


def _drift_bodies(bodies, dt):
    """First half kick and drift of the bodies of a :class:`DemState` or :class:`RigidState`
    (translation and rotation, eqs. 14–15): returns (v½, ω½, the bodies at the new position and
    angle with the predicted velocities v½ + ½Δt a, ω½ + ½Δt α at which the rates are evaluated)."""
    half = 0.5 * dt
    v_half = bodies.velocity + half * bodies.acceleration
    w_half = bodies.omega + half * bodies.angular_acceleration
    pred = bodies._replace(position=bodies.position + dt * v_half, angle=bodies.angle + dt * w_half,
                           velocity=v_half + half * bodies.acceleration,
                           omega=w_half + half * bodies.angular_acceleration)
    return v_half, w_half, pred


def _kick_bodies(pred, v_half, w_half, acceleration, angular_acceleration, half, **rates):
    """Second half kick of :func:`_drift_bodies`' bodies with the new rates; ``rates``: other
    fields to store (spring histories, coupling forces)."""
    return pred._replace(velocity=v_half + half * acceleration, omega=w_half + half * angular_acceleration,
                         acceleration=acceleration, angular_acceleration=angular_acceleration, **rates)


def make_step(cfg, member_axis=None):
    """``step(params, state, nbrs) -> (state, nbrs)``: one leapfrog step with error bits.
    ``member_axis``: name of an enclosing ensemble vmap axis (the neighbour-rebuild decision is
    then shared by all members, :func:`jaxsph.neighbors.update`).

    DEM disks follow the same kick–drift–kick (translation and rotation, eqs. 14–15); the rates of
    both phases are evaluated together at the new positions, so the coupling forces on disk and
    fluid are equal and opposite at the same instant."""
    rhs = make_rhs(cfg)
    box = jnp.asarray(cfg.box)
    has_dem = cfg.physics.dem is not None
    sm = cfg.physics.solid
    plastic = sm is not None and sm.plasticity is not None
    s0, s1 = cfg.solid_range
    has_rigid = cfg.physics.rigid is not None
    r0, r1 = cfg.phases.get("rigid", (0, 0))

    def step(params, state: State, nbrs):
        dt = params.dt
        half = 0.5 * dt
        v_half = state.velocity + half * state.acceleration
        rho_half = state.density + half * state.density_rate
        position = state.position + dt * v_half
        pred = state._replace(position=position, velocity=v_half + half * state.acceleration,
                              density=rho_half + half * state.density_rate)
        if has_rigid:
            # Rigid bodies: the same kick–drift–kick on (X, V) and (θ, ω); their particles are placed
            # exactly on the moved body (x_j = X + R(θ) o_j), not drifted one by one.
            rv_half, rw_half, rs_pred = _drift_bodies(state.rigid, dt)
            x_j, v_j = rigid.particle_kinematics(rs_pred)
            position = position.at[r0:r1].set(x_j)
            pred = pred._replace(position=position, velocity=pred.velocity.at[r0:r1].set(v_j), rigid=rs_pred)
        dem_position = None
        if has_dem:
            dv_half, w_half, d_pred = _drift_bodies(state.dem, dt)
            dem_position = d_pred.position
            pred = pred._replace(dem=d_pred)
        if sm is not None:
            # The stress is a density-like field of the same kick–drift–kick: τ½ = τⁿ + ½Δt τ̇ⁿ, the
            # rates are evaluated at the predictor τⁿ + Δt τ̇ⁿ (scaled back onto the current yield
            # surface), and the step ends with the radial return of τ½ + ½Δt τ̇ⁿ⁺¹ (eq. 12).
            so = state.solid
            tau_half = so.stress + half * so.stress_rate
            tau_pred = so.stress + dt * so.stress_rate
            if plastic:
                tau_pred = solid.scale_to_yield(tau_pred, so.plastic_strain, so.plastic_strain_rate,
                                                params.solid.johnson_cook)
            pred = pred._replace(solid=so._replace(stress=tau_pred))
        new_nbrs = neighbors.update(cfg, position, dem_position, nbrs, member_axis)
        if cfg.dem_pair_contacts:
            pred = pred._replace(dem=pred.dem._replace(pair_spring=dem.realign_springs(
                pred.dem.pair_spring, nbrs.dem.idx, new_nbrs.dem.idx)))
            d_pred = pred.dem
        nbrs = new_nbrs
        rates = rhs(params, pred, nbrs)
        velocity = v_half + half * rates.acceleration
        density = boundaries.clamp_wall_density(cfg, rho_half + half * rates.density_rate, params) \
            if cfg.n_sph else pred.density
        new_solid = None
        if sm is not None:
            tau_trial = tau_half + half * rates.solid.stress_rate
            if plastic:
                rm = solid.radial_return(tau_trial, so.plastic_strain, dt, params.solid.shear_modulus,
                                         params.solid.johnson_cook)
                work = so.plastic_work + solid.von_mises(rm.tau) * rm.delta_eps_p / density[s0:s1]
                new_solid = so._replace(stress=rm.tau, stress_rate=rates.solid.stress_rate,
                                        plastic_strain=rm.eps_p, plastic_strain_rate=rm.eps_p_rate,
                                        plastic_work=work)
            else:
                new_solid = so._replace(stress=tau_trial, stress_rate=rates.solid.stress_rate)
            new_solid = new_solid._replace(heat=so.heat + dt * rates.solid.heat_rate,
                                           friction_heat=so.friction_heat + dt * rates.solid.friction_heat_rate)
        new_dem = None
        if has_dem:
            r = rates.dem
            new_dem = _kick_bodies(d_pred, dv_half, w_half, r.acceleration, r.angular_acceleration, half,
                                   wall_spring=r.wall_spring, pair_spring=r.pair_spring,
                                   fluid_force=r.coupling_force, porosity=r.porosity,
                                   fluid_velocity=r.fluid_velocity)
        new_rigid = None
        if has_rigid:
            rr = rates.rigid
            new_rigid = _kick_bodies(rs_pred, rv_half, rw_half, rr.acceleration, rr.angular_acceleration, half,
                                     contact_force=rr.contact_force, fluid_force=rr.fluid_force)
            velocity = velocity.at[r0:r1].set(rigid.particle_kinematics(new_rigid)[1])
        state = state._replace(position=position, velocity=velocity, density=density,
                               acceleration=rates.acceleration, density_rate=rates.density_rate,
                               time=state.time + dt, step=state.step + 1, dem=new_dem, solid=new_solid,
                               rigid=new_rigid)
        return _flag_errors(state, box), nbrs

    return step


def _flag_errors(state: State, box) -> State:
    """Set error bits; remember the first step and particle that raised one (O(N) per step).
    DEM disk i is reported as particle N + i."""
    def bad_rows(position, velocity, scalars):
        finite = jnp.all(jnp.isfinite(position), axis=1) & jnp.all(jnp.isfinite(velocity), axis=1)
        for s in scalars:
            finite = finite & jnp.isfinite(s)
        inside = jnp.all((position >= 0.0) & (position < box), axis=1)
        return ~finite, finite & ~inside

    bad_nan, bad_out = bad_rows(state.position, state.velocity, (state.density,))
    if state.dem is not None:
        dn, do = bad_rows(state.dem.position, state.dem.velocity, (state.dem.omega,))
        bad_nan, bad_out = jnp.concatenate([bad_nan, dn]), jnp.concatenate([bad_out, do])
    code = jnp.where(jnp.any(bad_nan), ERR_NAN, 0) | jnp.where(jnp.any(bad_out), ERR_ESCAPED, 0)
    first = (state.error == 0) & (code != 0)
    particle = jnp.argmax(bad_nan | bad_out).astype(jnp.int32)
    return state._replace(
        error=state.error | code,
        error_step=jnp.where(first, state.step, state.error_step),
        error_particle=jnp.where(first, particle, state.error_particle))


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
