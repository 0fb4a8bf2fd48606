"""Wall treatments.

``dynamic``: the paper's boundary (sec. 4.1): three layers of fixed dummy
particles whose velocity and acceleration stay zero while their density (and
so pressure, by the fluid EOS) evolves by the continuity equation "as fluid
particles do" (the dynamic boundary condition of Crespo et al. 2007, as in
DualSPHysics; the pair loop of their density rate, eq. 6 with v_a = 0, is in
``physics.make_sph_rhs`` beside the fluid's). As in DualSPHysics, a dummy's density is not allowed below ρ0,
so an emptying wall never pulls fluid onto itself with negative pressure.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np


def clamp_wall_density(cfg, density, params):
    """Dummy particles keep ρ̄ >= ρ0 of the fluid EOS (DualSPHysics' guard against boundary
    absorption); scenes without dynamic walls (and so, maybe, without fluid params) pass through."""
    if cfg.n_wall == 0 or cfg.physics.walls is None:
        return density
    a, b = cfg.wall_range
    return density.at[a:b].set(jnp.maximum(density[a:b], params.fluid.eos.rho0))


# ---- the jet's inlet and outlets (config.InletModel, docs/design.md §10) ----------------------

def inlet_axes(model):
    """(c, e, t): the inlet centre [2], the unit inflow direction e [2] and the lateral unit vector
    t = (−e_y, e_x) [2], as numpy float64."""
    c = np.asarray(model.centre, np.float64)
    e = np.asarray(model.direction, np.float64)
    return c, e, np.array([-e[1], e[0]])


def lateral_offsets(model, dx):
    """[columns] lateral offsets of the buffer lattice's columns across the jet [m]."""
    return (np.arange(model.columns) + 0.5 - 0.5 * model.columns) * dx


def buffer_lattice(model, dx, rows=None):
    """Positions [rows × columns, 2] of a full buffer (row k at s = (k + ½) dx upstream of the
    inlet plane, row-major), numpy float64 (host; the scene's initial buffer)."""
    c, e, t = inlet_axes(model)
    rows = model.buffer_rows if rows is None else rows
    s = (np.arange(rows) + 0.5) * dx
    lat = lateral_offsets(model, dx)
    return (c[None, None, :] - s[:, None, None] * e + lat[None, :, None] * t).reshape(-1, 2)


def _lot(origin, per_row, dx, i):
    """Sites [len(i), 2] of lattice indices ``i`` on a lot: ``origin`` + dx (i mod per_row, i div per_row)."""
    x0, y0 = origin
    return np.stack([x0 + dx * (i % per_row), y0 + dx * (i // per_row)], axis=1).astype(np.float64)


def parking_sites(model, dx, n):
    """Parking site [n, 2] of each of the pool's n slots (host, numpy): slot i on the scene's lot
    ``model.parking``, or, from slot ``first`` of ``model.growth_lot`` on (the slots a pool growth
    added, :func:`grow_pool`), on that lot at index i − first."""
    origin, per_row = model.parking
    i = np.arange(n)
    sites = _lot(origin, per_row, dx, i)
    if model.growth_lot:
        first, origin, per_row = model.growth_lot
        sites = np.where((i >= first)[:, None], _lot(origin, per_row, dx, np.maximum(i - first, 0)), sites)
    return sites


# ---- growing a pool that ran dry (docs/design.md §12) ------------------------------------------

POOL_GROWTH = 1.5  # a growth multiplies the pool's size by this (and adds at least one full buffer)


def grown_size(cfg) -> int:
    """The pool size one growth gives: ``POOL_GROWTH`` × n_fluid, and at least a full buffer
    (buffer_rows × columns) more. A function of the config alone, so a resumed run that replays a
    growth (``runner.resume``) rebuilds the same config."""
    inl = cfg.physics.inlet
    return cfg.n_fluid + max(int(math.ceil((POOL_GROWTH - 1.0) * cfg.n_fluid)), inl.buffer_rows * inl.columns)


def growth_geometry(cfg, n_fluid: int) -> tuple:
    """``(inlet, box)`` of ``cfg`` grown to ``n_fluid`` slots: the new slots park on
    ``inlet.growth_lot``, and the box's upper corner is raised to hold it.

    The rule: the first growth puts the lot one search cutoff 2h + skin above the box's top edge
    (so no particle of the scene, which all lie in the old box, is within reach of a new slot),
    its rows from x = dx on, as many sites per row as fit a dx inside the box's right edge; every
    later growth continues the same lot upward. The box's lower corner is the origin, so raising
    its top moves no particle; the lot's last row stays a dx below the new top (parked slots are
    held inside the box, ``pool_step``). The geometry depends on the first growth's config and on
    ``n_fluid`` only: growing twice gives the config that growing once to the final size gives."""
    inl = cfg.physics.inlet
    dx = cfg.dx
    if inl.growth_lot:
        first, (x0, y0), per_row = inl.growth_lot
    else:
        first, x0, y0 = cfg.n_fluid, dx, cfg.box[1] + cfg.cutoff
        per_row = max(1, int(math.floor((cfg.box[0] - 2.0 * dx) / dx + 1e-9)) + 1)
    rows = -(-(n_fluid - first) // per_row)
    inlet = dataclasses.replace(inl, growth_lot=(int(first), (float(x0), float(y0)), int(per_row)))
    top = y0 + rows * dx
    return inlet, (cfg.box[0], max(cfg.box[1], top)) + tuple(cfg.box[2:])


def grow_pool(cfg, params, state, n_fluid: int) -> tuple:
    """``(cfg, state)`` with the inlet pool grown to ``n_fluid`` slots (host side).

    The new slots are inserted at the end of the fluid block (fluid rows are first in every
    [N, ...] SPH array, so the other phases' rows shift by the number added and every range
    derives from the new count), all PARKED: position their parking site (:func:`growth_geometry`),
    velocity, acceleration and density rate 0, density ρ0 (``params.fluid.eos.rho0``) and mass 0 —
    exactly what a parked slot holds at the end of every step (``pool_step``), so a run whose
    pool is grown at a chunk start goes on as one built with the larger pool from t = 0 would.
    Every other leaf (the solid, DEM, rigid states, the pool's counters) is kept. The config is
    ``dataclasses.replace(cfg, n_fluid=n_fluid)`` with the growth lot and the raised box. ValueError
    if the scene has no inlet or ``n_fluid`` is below the pool's size."""
    from .state import PARKED

    inl = cfg.physics.inlet
    if inl is None:
        raise ValueError("grow_pool: the scene declares no inlet (cfg.physics.inlet is None)")
    if not (isinstance(n_fluid, (int, np.integer)) and not isinstance(n_fluid, bool) and n_fluid >= cfg.n_fluid):
        raise ValueError(f"n_fluid = {n_fluid!r}: must be an integer >= the pool's size cfg.n_fluid = {cfg.n_fluid}")
    if state.pool is None or state.pool.role.shape[0] != cfg.n_fluid:
        raise ValueError(f"state.pool: {None if state.pool is None else state.pool.role.shape[0]} roles for a pool "
                         f"of cfg.n_fluid = {cfg.n_fluid} slots (is the state of another config?)")
    n_fluid = int(n_fluid)
    if n_fluid == cfg.n_fluid:
        return cfg, state
    inlet, box = growth_geometry(cfg, n_fluid)
    new_cfg = dataclasses.replace(cfg, n_fluid=n_fluid, box=box,
                                  physics=dataclasses.replace(cfg.physics, inlet=inlet))
    n_add = n_fluid - cfg.n_fluid
    f1 = cfg.phases["fluid"][1]
    sites = parking_sites(inlet, cfg.dx, n_fluid)[cfg.n_fluid:]

    def insert(a, rows):
        return jnp.concatenate([a[:f1], jnp.asarray(rows, a.dtype), a[f1:]])

    d = state.position.shape[1]
    zeros = np.zeros((n_add, d))
    state = state._replace(
        position=insert(state.position, sites), velocity=insert(state.velocity, zeros),
        density=insert(state.density, np.full(n_add, float(params.fluid.eos.rho0))),
        mass=insert(state.mass, np.zeros(n_add)), acceleration=insert(state.acceleration, zeros),
        density_rate=insert(state.density_rate, np.zeros(n_add)),
        pool=state.pool._replace(role=jnp.concatenate([state.pool.role, jnp.full((n_add,), PARKED, jnp.int32)])))
    return new_cfg, state


def pool_step(cfg, params, pool, position, velocity, density, mass, acceleration, density_rate):
    """The pool's role changes at the end of a step, over the fluid rows (all arrays [P, ...]).

    1. Buffer slots keep the prescribed inflow state: v = V e, a = 0, ρ̄ = ρ0, Dρ̄/Dt = 0 (their
       rates are computed as neighbours need them, never integrated).
    2. A buffer slot at or past the inlet plane (s = (c − x)·e <= 0) becomes free (inflow).
    3. A free slot past an outlet ((x − p)·n > 0) is parked (outflow): mass 0, a = 0, ρ̄ = ρ0; it
       keeps its velocity (ballistic, so outflowing slots do not pile up at the plane) and is held
       inside the search box.
    4. Refill: once the buffer has advanced ``refill_rows`` rows, the parked slots (in slot order)
       fill the lattice rows upstream of its last row, continuing its spacing; the other parked
       slots go to their parking sites at rest. Too few parked slots: the rows are filled as far as
       they go and ``pool_ok`` is False (ERR_POOL: ``driver.run`` grows the pool, :func:`grow_pool`,
       and recomputes the chunk).

    Returns (pool, position, velocity, density, mass, acceleration, density_rate, pool_ok)."""
    from .state import BUFFER, FREE, PARKED

    model = cfg.physics.inlet
    dx = cfg.dx
    dtype = position.dtype
    c_np, e_np, t_np = inlet_axes(model)
    c, e, t = (jnp.asarray(a, dtype) for a in (c_np, e_np, t_np))
    speed = jnp.asarray(params.inlet.speed, dtype)
    rho0 = jnp.asarray(params.fluid.eos.rho0, dtype)
    role = pool.role
    mass_in, velocity_in = mass, velocity
    s = (c - position) @ e  # upstream distance from the inlet plane [P]

    crossed = (role == BUFFER) & (s <= 0.0)
    role = jnp.where(crossed, FREE, role)
    outflow = (role == FREE) & past_outlets(model, position)
    role = jnp.where(outflow, PARKED, role)

    # 4. refill (a select over the pool, no branch: O(P) per step)
    buffer = role == BUFFER
    s_top = jnp.max(jnp.where(buffer, s, -0.5 * dx))  # an empty buffer restarts from the plane
    top = (model.buffer_rows - 0.5) * dx
    rows_free = jnp.floor((top - s_top) / dx + 1e-3).astype(jnp.int32)
    refill = rows_free >= model.refill_rows
    n_need = jnp.where(refill, rows_free, 0) * model.columns
    parked = role == PARKED
    rank = jnp.cumsum(parked, dtype=jnp.int32) - 1
    fill = parked & (rank < n_need)
    pool_ok = jnp.sum(parked, dtype=jnp.int32) >= n_need
    row = (rank // model.columns + 1).astype(dtype)
    lat = jnp.asarray(lateral_offsets(model, dx), dtype)[jnp.clip(rank, 0) % model.columns]
    new_pos = c - (s_top + row * dx)[:, None] * e + lat[:, None] * t
    role = jnp.where(fill, BUFFER, role)
    go_home = refill & parked & ~fill
    home = jnp.asarray(parking_sites(model, dx, role.shape[0]), dtype)
    position = jnp.where(fill[:, None], new_pos, jnp.where(go_home[:, None], home, position))

    buffer = role == BUFFER
    parked = role == PARKED
    jet = speed * e
    box = jnp.asarray(cfg.box, dtype)
    position = jnp.where(parked[:, None], jnp.clip(position, 0.0, box * (1.0 - 1e-6)), position)
    velocity = jnp.where(buffer[:, None], jet, jnp.where(go_home[:, None], 0.0, velocity))
    acceleration = jnp.where((buffer | parked)[:, None], 0.0, acceleration)
    density = jnp.where(buffer | parked, rho0, density)
    density_rate = jnp.where(buffer | parked, 0.0, density_rate)
    mass = jnp.where(parked, 0.0, jnp.where(fill, pool.slot_mass, mass))
    pool = pool._replace(role=role, inflow=pool.inflow + jnp.sum(crossed, dtype=jnp.int32),
                         outflow=pool.outflow + jnp.sum(outflow, dtype=jnp.int32),
                         inflow_mass=pool.inflow_mass + jnp.sum(jnp.where(crossed, mass_in, 0.0)),
                         outflow_mass=pool.outflow_mass + jnp.sum(jnp.where(outflow, mass_in, 0.0)),
                         inflow_momentum=pool.inflow_momentum + jnp.sum(
                             jnp.where(crossed[:, None], mass_in[:, None] * velocity_in, 0.0), axis=0),
                         outflow_momentum=pool.outflow_momentum + jnp.sum(
                             jnp.where(outflow[:, None], mass_in[:, None] * velocity_in, 0.0), axis=0))
    return pool, position, velocity, density, mass, acceleration, density_rate, pool_ok



# ---- abrasive bodies that leave through an outlet (issue #12 item 2) --------------------------

def past_outlets(model, position):
    """[B] bool: ``position`` [B, 2] past any of ``model``'s outlets ((x − p)·n > 0)."""
    out = jnp.zeros(position.shape[:1], bool)
    for p, n in model.outlets:
        out = out | ((position - jnp.asarray(p, position.dtype)) @ jnp.asarray(n, position.dtype) > 0.0)
    return out


def park_bodies(cfg, pool, time, centre):
    """The outlet rule for the abrasive bodies, at the end of a step: a body in the domain whose
    centre (``centre`` [B, 2]: the DEM disks, then the rigid bodies) is past an outlet leaves the
    physics: it is counted (``pool.bodies_out``, ``pool.body_exit_time`` = ``time``) and from now on
    held at its site ``inlet.body_parking[k]``. Returns (pool, parked [B] bool: parked now or
    before, sites [B, 2]). The site is beyond the reach of every live particle (the scene's
    geometry: ``awj_impact`` puts it past the left outlet by more than the body's interaction
    range), so every pair term between the parked body and a live particle is exactly zero (compact
    kernels, eq. 23's finite range); :func:`hold_disks` / :func:`hold_rigid` keep it there at rest."""
    model = cfg.physics.inlet
    was = pool.body_exit_time >= 0.0
    leaving = past_outlets(model, centre) & ~was
    pool = pool._replace(bodies_out=pool.bodies_out + jnp.sum(leaving, dtype=jnp.int32),
                         body_exit_time=jnp.where(leaving, time, pool.body_exit_time))
    return pool, was | leaving, jnp.asarray(model.body_parking, centre.dtype).reshape(-1, 2)


def _held(bodies, parked, site, zeroed, ones=()):
    """``bodies`` (a DemState or RigidState) with the ``parked`` [B] ones at ``site`` [B, 2] and
    their fields ``zeroed`` at 0 (``ones`` at 1), each field masked along its leading body axis."""
    def put(x, value):
        return jnp.where(parked.reshape(parked.shape + (1,) * (x.ndim - 1)), value, x)

    fields = {"position": put(bodies.position, site)}
    fields.update({name: put(getattr(bodies, name), 0.0) for name in zeroed})
    fields.update({name: put(getattr(bodies, name), 1.0) for name in ones})
    return bodies._replace(**fields)


def hold_disks(disks, parked, site):
    """DEM disks ``parked`` [M] moved to ``site`` [M, 2] at rest, their loads and contact histories
    cleared and the coupling's disk fields at their no-fluid values (ε_i = 1, u_f = 0, F = 0): the
    forces of the next evaluation are ignored (the step's kick is undone here)."""
    return _held(disks, parked, site, ("velocity", "omega", "acceleration", "angular_acceleration", "wall_spring",
                                       "pair_spring", "fluid_force", "fluid_velocity"), ones=("porosity",))


def hold_rigid(bodies, parked, site):
    """Rigid bodies ``parked`` [B] moved to ``site`` [B, 2] at rest (their angle kept), loads
    cleared; the caller places their particles with ``rigid.particle_kinematics``."""
    return _held(bodies, parked, site, ("velocity", "omega", "acceleration", "angular_acceleration", "contact_force",
                                        "fluid_force"))

def pool_counts(pool, fluid_mass) -> dict:
    """Per-frame accounting of a pool (jit-safe; ``fluid_mass`` [P] the fluid rows' State.mass):
    slots in each role, the inflow and outflow counts and masses since t = 0, the in-domain
    mass Σ m over the free slots, and the abrasive bodies parked at an outlet (``bodies_out``; with
    bodies, ``body_exit_time`` [B], −1 for a body in the domain). inflow − outflow − Δ(in-domain) = 0: exactly in the counts, to
    round-off in the masses."""
    from .state import BUFFER, FREE, PARKED

    free = pool.role == FREE
    return {"pool_free": jnp.sum(free, dtype=jnp.int32),
            "pool_buffer": jnp.sum(pool.role == BUFFER, dtype=jnp.int32),
            "pool_parked": jnp.sum(pool.role == PARKED, dtype=jnp.int32),
            "pool_inflow": pool.inflow, "pool_outflow": pool.outflow,
            "domain_mass": jnp.sum(jnp.where(free, fluid_mass, 0.0)), "inflow_mass": pool.inflow_mass,
            "outflow_mass": pool.outflow_mass, "inflow_momentum": pool.inflow_momentum,
            "outflow_momentum": pool.outflow_momentum, "bodies_out": pool.bodies_out,
            **({"body_exit_time": pool.body_exit_time} if pool.body_exit_time.shape[0] else {})}
