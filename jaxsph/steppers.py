"""What each sub-model does in a step: its part of the predictor and of the corrector.

:func:`jaxsph.integrate.make_step` runs one kick–drift–kick step as five stages::

    predict → neighbours → evaluate → correct → errors

*predict*: every sub-model half-kicks and drifts its part of the state (the state at which the
rates are evaluated); *neighbours*: the lists are updated at the new positions, and a sub-model
whose state is aligned with a list realigns it; *evaluate*: ``physics.make_rhs`` at the predicted
state; *correct*: every sub-model's second half kick with the new rates; *errors*: NaN and
escaped-particle bits over the rows each sub-model reports.

A sub-model is a small object built from the config (static) with four methods, all pure and
traced inside the step:

- ``predict(params, start, pred) -> (pred, memo)``: ``pred`` with this sub-model's predicted
  fields; ``memo``: the half-step values its ``correct`` needs (a pytree);
- ``after_update(pred, old_nbrs, new_nbrs) -> pred``: after the neighbour update (identity unless
  the sub-model carries state aligned with a list);
- ``correct(params, start, pred, rates, memo, new) -> new``: ``new`` with this sub-model's fields
  at the end of the step;
- ``checked_rows(state)``: ``(position, velocity, scalars)`` whose non-finite or out-of-box rows
  set the error bits, or None.

:func:`for_scene` lists only the sub-models the scene declares, in plain Python at trace time
(no ``lax.cond`` on the config): :class:`SphParticles` (always: the particle arrays exist in
every scene), :class:`InletPool`, :class:`RigidBodies`, :class:`DemDisks`, :class:`InletBodies`
(an inlet scene's bodies that leave through an outlet), :class:`SolidStress`. The order is the
order of both the predictor and the corrector: rigid bodies come after the SPH particles, so their
particle rows are placed on the moved bodies over the SPH drift and kick, and the solid stress
after the SPH particles, so its plastic work uses the corrected density. The error rows are
concatenated in the same order (SPH particles 0..N-1, then DEM disk i as N + i).

Why a module of its own: :mod:`jaxsph.integrate` keeps the scheme (the stages, the scans) and
this module the per-sub-model arithmetic, so a new sub-model (an inlet pool, docs/design.md §10)
adds a class here and one line in :func:`for_scene` instead of branches through ``make_step``.
"""
from __future__ import annotations

import jax.numpy as jnp

from . import boundaries, dem, rigid, solid
from .state import ERR_ESCAPED, ERR_NAN, ERR_POOL, State


def drift_bodies(bodies, dt):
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


def kick_bodies(pred, v_half, w_half, acceleration, angular_acceleration, half, **rates):
    """Second half kick of :func:`drift_bodies`' bodies with the new rates; ``rates``: other
    fields to store (spring histories, coupling forces)."""
    return pred._replace(velocity=v_half + half * acceleration, omega=w_half + half * angular_acceleration,
                         acceleration=acceleration, angular_acceleration=angular_acceleration, **rates)


class SubModel:
    """A sub-model's part of the step (module docstring); the defaults do nothing."""

    name = ""

    def __init__(self, cfg):
        self.cfg = cfg

    def predict(self, params, start: State, pred: State):
        return pred, None

    def after_update(self, pred: State, old_nbrs, new_nbrs) -> State:
        return pred

    def correct(self, params, start: State, pred: State, rates, memo, new: State) -> State:
        return new

    def checked_rows(self, state: State):
        return None


class SphParticles(SubModel):
    """All SPH rows (fluid, wall, solid, rigid): v and ρ̄ kick–drift–kick,
    v½ = vⁿ + ½Δt aⁿ, ρ̄½ = ρ̄ⁿ + ½Δt Dⁿ, xⁿ⁺¹ = xⁿ + Δt v½, rates at (xⁿ⁺¹, v½ + ½Δt aⁿ, ρ̄½ + ½Δt Dⁿ),
    then vⁿ⁺¹ = v½ + ½Δt aⁿ⁺¹ and ρ̄ⁿ⁺¹ = ρ̄½ + ½Δt Dⁿ⁺¹ with the wall density clamp."""

    name = "sph"

    def predict(self, params, start, pred):
        dt = params.dt
        half = 0.5 * dt
        v_half = start.velocity + half * start.acceleration
        rho_half = start.density + half * start.density_rate
        pred = pred._replace(position=start.position + dt * v_half, velocity=v_half + half * start.acceleration,
                             density=rho_half + half * start.density_rate)
        return pred, (v_half, rho_half)

    def correct(self, params, start, pred, rates, memo, new):
        v_half, rho_half = memo
        half = 0.5 * params.dt
        density = boundaries.clamp_wall_density(self.cfg, rho_half + half * rates.density_rate, params) \
            if self.cfg.n_sph else pred.density
        return new._replace(position=pred.position, velocity=v_half + half * rates.acceleration, density=density,
                            acceleration=rates.acceleration, density_rate=rates.density_rate)

    def checked_rows(self, state):
        return state.position, state.velocity, (state.density,)


class RigidBodies(SubModel):
    """Rigid bodies: the same kick–drift–kick on (X, V) and (θ, ω); their particles (the rows of
    the rigid phase) are placed exactly on the moved body (x_j = X + R(θ) o_j, v_j likewise), not
    drifted one by one."""

    name = "rigid"

    def __init__(self, cfg):
        super().__init__(cfg)
        self.rows = cfg.phases.get("rigid", (0, 0))

    def predict(self, params, start, pred):
        r0, r1 = self.rows
        v_half, w_half, bodies = drift_bodies(start.rigid, params.dt)
        x_j, v_j = rigid.particle_kinematics(bodies)
        pred = pred._replace(position=pred.position.at[r0:r1].set(x_j), velocity=pred.velocity.at[r0:r1].set(v_j),
                             rigid=bodies)
        return pred, (v_half, w_half)

    def correct(self, params, start, pred, rates, memo, new):
        r0, r1 = self.rows
        v_half, w_half = memo
        rr = rates.rigid
        bodies = kick_bodies(pred.rigid, v_half, w_half, rr.acceleration, rr.angular_acceleration, 0.5 * params.dt,
                             contact_force=rr.contact_force, fluid_force=rr.fluid_force)
        return new._replace(rigid=bodies, velocity=new.velocity.at[r0:r1].set(rigid.particle_kinematics(bodies)[1]))


class DemDisks(SubModel):
    """DEM disks: kick–drift–kick of translation and rotation (eqs. 14–15), evaluated with the SPH
    rates at the same instant (the coupling forces on disk and fluid are equal and opposite); with
    DEM–DEM contacts the tangential spring histories follow their pairs onto an updated list."""

    name = "dem"

    def predict(self, params, start, pred):
        v_half, w_half, disks = drift_bodies(start.dem, params.dt)
        return pred._replace(dem=disks), (v_half, w_half)

    def after_update(self, pred, old_nbrs, new_nbrs):
        if not self.cfg.dem_pair_contacts:
            return pred
        return pred._replace(dem=pred.dem._replace(pair_spring=dem.realign_springs(
            pred.dem.pair_spring, old_nbrs.dem.idx, new_nbrs.dem.idx)))

    def correct(self, params, start, pred, rates, memo, new):
        v_half, w_half = memo
        r = rates.dem
        return new._replace(dem=kick_bodies(pred.dem, v_half, w_half, r.acceleration, r.angular_acceleration,
                                            0.5 * params.dt, wall_spring=r.wall_spring, pair_spring=r.pair_spring,
                                            fluid_force=r.coupling_force, porosity=r.porosity,
                                            fluid_velocity=r.fluid_velocity))

    def checked_rows(self, state):
        return state.dem.position, state.dem.velocity, (state.dem.omega,)


class SolidStress(SubModel):
    """The deviatoric stress of the solid rows, a density-like field of the same kick–drift–kick:
    τ½ = τⁿ + ½Δt τ̇ⁿ; the rates are evaluated at the predictor τⁿ + Δt τ̇ⁿ (scaled back onto the
    current yield surface with plasticity); the step ends with the radial return of τ½ + ½Δt τ̇ⁿ⁺¹
    (eq. 12), the plastic work of its increment, the heat of the step and the energy delivered to the
    solid from outside (``external_work``, rates at the predictor's velocity: first order in Δt)."""

    name = "solid"

    def __init__(self, cfg):
        super().__init__(cfg)
        self.plastic = cfg.physics.solid.plasticity is not None
        self.rows = cfg.solid_range

    def predict(self, params, start, pred):
        dt = params.dt
        so = start.solid
        tau_half = so.stress + (0.5 * dt) * so.stress_rate
        tau_pred = so.stress + dt * so.stress_rate
        if self.plastic:
            tau_pred = solid.scale_to_yield(tau_pred, so.plastic_strain, so.plastic_strain_rate,
                                            params.solid.johnson_cook)
        return pred._replace(solid=so._replace(stress=tau_pred)), tau_half

    def correct(self, params, start, pred, rates, memo, new):
        s0, s1 = self.rows
        dt = params.dt
        so, rs = start.solid, rates.solid
        tau_trial = memo + (0.5 * dt) * rs.stress_rate
        if self.plastic:
            rm = solid.radial_return(tau_trial, so.plastic_strain, dt, params.solid.shear_modulus,
                                     params.solid.johnson_cook)
            work = so.plastic_work + solid.von_mises(rm.tau) * rm.delta_eps_p / new.density[s0:s1]
            out = so._replace(stress=rm.tau, stress_rate=rs.stress_rate, plastic_strain=rm.eps_p,
                              plastic_strain_rate=rm.eps_p_rate, plastic_work=work)
        else:
            out = so._replace(stress=tau_trial, stress_rate=rs.stress_rate)
        return new._replace(solid=out._replace(heat=so.heat + dt * rs.heat_rate,
                                               friction_heat=so.friction_heat + dt * rs.friction_heat_rate,
                                               external_work=so.external_work + dt * rs.work_rate))


class InletPool(SubModel):
    """The jet's pool of fluid slots (``config.InletModel``): after the SPH corrector, the buffer
    keeps its prescribed inflow state, slots cross the inlet plane and leave through outlets, and
    the buffer is refilled from the parked slots (:func:`jaxsph.boundaries.pool_step`). A refill
    that finds too few parked slots sets ERR_POOL: the driver grows the pool and recomputes the
    chunk (``boundaries.grow_pool``), or stops and names the shortfall where it cannot."""

    name = "inlet"

    def correct(self, params, start, pred, rates, memo, new):
        f0, f1 = self.cfg.phases["fluid"]
        pool, *rows, ok = boundaries.pool_step(
            self.cfg, params, start.pool, new.position[f0:f1], new.velocity[f0:f1], new.density[f0:f1],
            new.mass[f0:f1], new.acceleration[f0:f1], new.density_rate[f0:f1])
        names = ("position", "velocity", "density", "mass", "acceleration", "density_rate")
        new = new._replace(pool=pool, **{k: getattr(new, k).at[f0:f1].set(v) for k, v in zip(names, rows)})
        return record_error(new, jnp.where(ok, 0, ERR_POOL), f0)


class InletBodies(SubModel):
    """The outlet rule for the abrasive bodies of an inlet scene (``inlet.body_parking``), after
    the rigid bodies' and DEM disks' correctors: a body whose centre is past an outlet is counted
    and parked at its site at rest (:func:`jaxsph.boundaries.park_bodies`), and held there: each
    later step's kick is undone (v = ω = a = 0, the site's position reset exactly), a rigid body's
    particles placed on it. Not an error: the run goes on without it."""

    name = "inlet_bodies"

    def __init__(self, cfg):
        super().__init__(cfg)
        self.n_dem = cfg.n_dem
        self.rows = cfg.phases.get("rigid", (0, 0))

    def correct(self, params, start, pred, rates, memo, new):
        centres = [c for c, on in ((new.dem, self.n_dem), (new.rigid, self.cfg.n_bodies)) if on]
        centre = jnp.concatenate([c.position for c in centres]) if len(centres) > 1 else centres[0].position
        pool, parked, site = boundaries.park_bodies(self.cfg, new.pool, new.time, centre)
        new = new._replace(pool=pool)
        m = self.n_dem
        if m:
            new = new._replace(dem=boundaries.hold_disks(new.dem, parked[:m], site[:m]))
        if self.cfg.n_bodies:
            r0, r1 = self.rows
            bodies = boundaries.hold_rigid(new.rigid, parked[m:], site[m:])
            x_j, v_j = rigid.particle_kinematics(bodies)
            held = parked[m:][bodies.body][:, None]
            new = new._replace(
                rigid=bodies,
                position=new.position.at[r0:r1].set(jnp.where(held, x_j, new.position[r0:r1])),
                velocity=new.velocity.at[r0:r1].set(jnp.where(held, v_j, new.velocity[r0:r1])),
                acceleration=new.acceleration.at[r0:r1].set(jnp.where(held, 0.0, new.acceleration[r0:r1])))
        return new


def for_scene(cfg) -> tuple:
    """The sub-models of ``cfg``'s scene, in stage order (module docstring)."""
    models = [SphParticles(cfg)]
    if cfg.physics.inlet is not None:
        models.append(InletPool(cfg))
    if cfg.physics.rigid is not None:
        models.append(RigidBodies(cfg))
    if cfg.physics.dem is not None:
        models.append(DemDisks(cfg))
    if cfg.physics.inlet is not None and cfg.n_abrasive_bodies:
        models.append(InletBodies(cfg))
    if cfg.physics.solid is not None:
        models.append(SolidStress(cfg))
    return tuple(models)


def flag_errors(models, state: State, box) -> State:
    """Set error bits; remember the first step and particle that raised one (O(N) per step). The
    rows are the ``checked_rows`` of ``models`` in order: with DEM, disk i is reported as
    particle N + i."""
    bad_nan, bad_out = [], []
    for m in models:
        rows = m.checked_rows(state)
        if rows is None:
            continue
        position, velocity, scalars = rows
        finite = jnp.all(jnp.isfinite(position), axis=1) & jnp.all(jnp.isfinite(velocity), axis=1)
        for s in scalars:
            finite = finite & jnp.isfinite(s)
        inside = jnp.all((position >= 0.0) & (position < box), axis=1)
        bad_nan.append(~finite)
        bad_out.append(finite & ~inside)
    bad_nan = bad_nan[0] if len(bad_nan) == 1 else jnp.concatenate(bad_nan)
    bad_out = bad_out[0] if len(bad_out) == 1 else jnp.concatenate(bad_out)
    code = jnp.where(jnp.any(bad_nan), ERR_NAN, 0) | jnp.where(jnp.any(bad_out), ERR_ESCAPED, 0)
    return record_error(state, code, jnp.argmax(bad_nan | bad_out).astype(jnp.int32))


def record_error(state: State, code, particle) -> State:
    """``state`` with the error bits ``code`` ([] int32, 0: none) added; the first error of a run
    also records its step and ``particle``."""
    first = (state.error == 0) & (code != 0)
    return state._replace(
        error=state.error | code,
        error_step=jnp.where(first, state.step, state.error_step),
        error_particle=jnp.where(first, particle, state.error_particle))
