"""Evolving state: a pytree of arrays, SPH particles ordered by phase.

The SPH arrays hold every SPH particle, fluid first then wall (static ranges
in :class:`~jaxsph.config.SceneConfig`); there is no tag array. ``density`` is
the locally averaged density ρ̄ = ε ρ of eq. 4 (ε = 1 until a scene couples
DEM particles), so the equations never change when porosity arrives.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from .rigid import RigidState

# error bits carried in State.error (decoded by diagnostics.decode_error)
ERR_NAN = 1  # a non-finite position, velocity or density
ERR_ESCAPED = 2  # a particle left the neighbour-search box
ERR_POOL = 4  # the inlet's pool had too few parked slots to refill its buffer (boundaries.pool_step)
# (neighbour-list overflow is carried by the list itself, neighbors.overflowed(nbrs), since the
# driver must see it even when the state is otherwise fine: the chunk is then recomputed.)
ERROR_NAMES = {ERR_NAN: "non-finite value", ERR_ESCAPED: "particle left the box",
               ERR_POOL: "inlet pool ran dry"}

# roles of the inlet pool's slots, State.pool.role (config.InletModel, docs/design.md §10)
FREE, BUFFER, PARKED = 0, 1, 2


class PoolState(NamedTuple):
    """The inlet's pool: the fluid phase's slots and their roles (``config.InletModel``,
    ``boundaries.pool_step``). P = cfg.n_fluid.

    role       [P] int32  FREE 0 | BUFFER 1 | PARKED 2
    inflow     []  int32  slots that crossed the inlet plane (buffer -> free) since t = 0
    outflow    []  int32  slots that left through an outlet (free -> parked) since t = 0
    inflow_mass  [] kg/m  the mass they brought in (Σ of their masses at the crossing)
    outflow_mass [] kg/m  the mass they took out
    inflow_momentum  [2] kg/s  Σ m v they brought in (a control-volume balance gives the force on
    outflow_momentum [2] kg/s  Σ m v they took out     the water: F = ΔP_domain − ΔP_in + ΔP_out per Δt)
    slot_mass  []  kg/m   the mass of a buffer slot (ρ0 dx² of the inflow lattice); a parked slot's
                          State.mass is 0, so it takes part in no pair sum
    bodies_out     []  int32  abrasive bodies (DEM disks, rigid bodies) that left through an outlet
                              and were parked (``boundaries.park_bodies``) since t = 0
    body_exit_time [B] s      the time each body was parked, −1 while it is in the domain
                              (B = cfg.n_abrasive_bodies: the DEM disks, then the rigid bodies)
    """

    role: jnp.ndarray
    inflow: jnp.ndarray
    outflow: jnp.ndarray
    inflow_mass: jnp.ndarray
    outflow_mass: jnp.ndarray
    inflow_momentum: jnp.ndarray
    outflow_momentum: jnp.ndarray
    slot_mass: jnp.ndarray
    bodies_out: jnp.ndarray
    body_exit_time: jnp.ndarray


def make_pool_state(role, slot_mass, dtype="float32", n_bodies: int = 0) -> PoolState:
    """A pool with roles ``role`` [P] (FREE/BUFFER/PARKED), ``n_bodies`` abrasive bodies in the
    domain and nothing counted yet."""
    zero = jnp.zeros((), dtype)
    return PoolState(jnp.asarray(role, jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), zero, zero,
                     jnp.zeros((2,), dtype), jnp.zeros((2,), dtype), jnp.asarray(slot_mass, dtype),
                     jnp.zeros((), jnp.int32), jnp.full((n_bodies,), -1.0, dtype))



class DemState(NamedTuple):
    """DEM disks (eqs. 14–15). M = cfg.n_dem, W = number of DEM line walls; 2D only.

    position             [M, 2]  m
    velocity             [M, 2]  m/s
    angle                [M]     rad (rotation about z, for output)
    omega                [M]     rad/s (about z)
    acceleration         [M, 2]  m/s²      at the current position
    angular_acceleration [M]     rad/s²
    radius               [M]     m
    mass                 [M]     kg (per unit depth: ρ_p π R²)
    inertia              [M]     kg m² (per unit depth: ½ m R²)
    wall_spring          [M, W]  m  tangential spring history δ_t of each disk–wall contact (eq. 20)
    pair_spring          [M, K]  m  tangential spring history of each disk–disk contact, aligned with
                                    the slots of the DEM–DEM list (``integrate.prepare`` sizes it;
                                    [M, 0] without pair contacts)
    fluid_force          [M, 2]  N/m  coupling force F_fa (eq. 24) at the last evaluation (0 uncoupled)
    porosity             [M]     ε_i at the disk at the last evaluation (1 uncoupled)
    fluid_velocity       [M, 2]  m/s  Shepard fluid velocity u_f at the disk (eq. 27's u = u_f − v)
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    angle: jnp.ndarray
    omega: jnp.ndarray
    acceleration: jnp.ndarray
    angular_acceleration: jnp.ndarray
    radius: jnp.ndarray
    mass: jnp.ndarray
    inertia: jnp.ndarray
    wall_spring: jnp.ndarray
    pair_spring: jnp.ndarray
    fluid_force: jnp.ndarray
    porosity: jnp.ndarray
    fluid_velocity: jnp.ndarray


def disk_mass(density, radius):
    """(mass, inertia) of 2D disks per unit depth: m = ρ π R², I = ½ m R² (``radius`` sets the
    dtype). The one formula for the state's copies and for ``dem.body_mass``."""
    mass = jnp.asarray(density, radius.dtype) * jnp.pi * radius ** 2
    return mass, 0.5 * mass * radius ** 2


def make_dem_state(position, radius, density, *, velocity=0.0, omega=0.0, n_walls=0,
                   dtype="float32") -> DemState:
    """Disks at rest (unless velocity/omega given) of ``radius`` [M] and material ``density`` [kg/m³]."""
    position = jnp.asarray(position, dtype).reshape(-1, 2)
    m = position.shape[0]
    radius = jnp.broadcast_to(jnp.asarray(radius, dtype), (m,))
    mass, inertia = disk_mass(density, radius)
    return DemState(
        position=position,
        velocity=jnp.broadcast_to(jnp.asarray(velocity, dtype), (m, 2)),
        angle=jnp.zeros((m,), dtype),
        omega=jnp.broadcast_to(jnp.asarray(omega, dtype), (m,)),
        acceleration=jnp.zeros((m, 2), dtype),
        angular_acceleration=jnp.zeros((m,), dtype),
        radius=radius, mass=mass, inertia=inertia,
        wall_spring=jnp.zeros((m, n_walls), dtype),
        pair_spring=jnp.zeros((m, 0), dtype),
        fluid_force=jnp.zeros((m, 2), dtype), porosity=jnp.ones((m,), dtype),
        fluid_velocity=jnp.zeros((m, 2), dtype))


class SolidState(NamedTuple):
    """Stress state of the solid SPH particles (free and supported), S = cfg.n_solid_all, in the
    order of ``cfg.solid_range``. 2D plane strain: the deviatoric stress keeps τ_zz.

    stress               [S, 4]  Pa     deviatoric stress τ, components (xx, yy, xy, zz)
    stress_rate          [S, 4]  Pa/s   Jaumann-based rate dτ/dt (eq. 11) at the last evaluation
    plastic_strain       [S]     -      equivalent plastic strain ε_p (eq. 12)
    plastic_strain_rate  [S]     1/s    its rate over the last step
    plastic_work         [S]     J/kg   Σ σ_y Δε_p / ρ, plastic work per unit mass
    heat                 [S]     J/kg   work of the artificial viscosity, ∫ ½ Σ_b m_b Π_ab v_ab·∇_a W_ab dt
                                        (the energy it takes out of the motion; for energy balances)
    friction_heat        [S]     J/kg   work of eq. 23's tangential force against the slip at the
                                        particle's contacts, ∫ Σ f_t v_t dt ≥ 0 (frictional heating)
    external_work        [S]     J/kg   energy delivered from outside the solid, ∫ work_rate dt: the work
                                        of the fluid's, the abrasive's (eq. 23) and gravity's forces at the
                                        particle's velocity plus the heat the interface's AV and eq. 23's
                                        friction leave in it. The target's first law: Σ m (this) equals the
                                        change of its kinetic + elastic energy + plastic work + heat +
                                        friction heat (``awj_impact``'s energy balance)
    """

    stress: jnp.ndarray
    stress_rate: jnp.ndarray
    plastic_strain: jnp.ndarray
    plastic_strain_rate: jnp.ndarray
    plastic_work: jnp.ndarray
    heat: jnp.ndarray
    friction_heat: jnp.ndarray
    external_work: jnp.ndarray


def make_solid_state(n, dtype="float32", stress=None) -> SolidState:
    """Unstressed (unless ``stress`` [n, 4] given), virgin solid of ``n`` particles."""
    z = jnp.zeros((n,), dtype)
    stress = jnp.zeros((n, 4), dtype) if stress is None else jnp.asarray(stress, dtype).reshape(n, 4)
    return SolidState(stress, jnp.zeros((n, 4), dtype), z, z, z, z, z, z)


class State(NamedTuple):
    """SPH state. N = cfg.n_sph, d = cfg.dim.

    position      [N, d]  m
    velocity      [N, d]  m/s
    density       [N]     kg/m³, locally averaged ρ̄ (eq. 4)
    mass          [N]     kg (per unit depth in 2D: kg/m)
    acceleration  [N, d]  m/s²   at the current position (leapfrog needs it at step start)
    density_rate  [N]     kg/(m³ s)
    time          []      s
    step          []      int32
    error         []      int32 bit set (ERR_*)
    error_step    []      int32, first step with an error (-1: none)
    error_particle []     int32, the particle that raised it (-1: none; N + i for DEM disk i)
    dem            DemState | None  the DEM disks of scenes that declare physics.dem
    solid          SolidState | None  stresses of the solid particles of scenes with physics.solid
    rigid          RigidState | None  the rigid bodies of scenes with physics.rigid (their SPH
                                      particles are the rows of phase "rigid")
    pool           PoolState | None   the inlet pool of scenes with physics.inlet (roles of the
                                      fluid rows, inflow / outflow counts)
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    density: jnp.ndarray
    mass: jnp.ndarray
    acceleration: jnp.ndarray
    density_rate: jnp.ndarray
    time: jnp.ndarray
    step: jnp.ndarray
    error: jnp.ndarray
    error_step: jnp.ndarray
    error_particle: jnp.ndarray
    dem: Optional[DemState] = None
    solid: Optional[SolidState] = None
    rigid: Optional[RigidState] = None
    pool: Optional[PoolState] = None


def make_state(position, velocity, density, mass, dtype="float32", dem=None, solid=None, rigid=None,
               pool=None) -> State:
    """State at t = 0 with zero rates (call :func:`jaxsph.integrate.prepare` to evaluate them)."""
    position = jnp.asarray(position, dtype).reshape(-1, 2 if dem is not None else np.shape(position)[-1])
    n, d = position.shape
    return State(
        position=position,
        velocity=jnp.broadcast_to(jnp.asarray(velocity, dtype), (n, d)),
        density=jnp.broadcast_to(jnp.asarray(density, dtype), (n,)),
        mass=jnp.broadcast_to(jnp.asarray(mass, dtype), (n,)),
        acceleration=jnp.zeros((n, d), dtype),
        density_rate=jnp.zeros((n,), dtype),
        time=jnp.zeros((), dtype),
        step=jnp.zeros((), jnp.int32),
        error=jnp.zeros((), jnp.int32),
        error_step=jnp.full((), -1, jnp.int32),
        error_particle=jnp.full((), -1, jnp.int32),
        dem=dem,
        solid=solid,
        rigid=rigid,
        pool=pool,
    )


def phase(cfg, array, name):
    """Rows of ``array`` that belong to phase ``name`` (static slice)."""
    start, stop = cfg.phases[name]
    return array[start:stop]


def to_arrays(state) -> dict:
    """Every leaf of a state pytree as a numpy array, keyed by its field path ('position',
    'dem/pair_spring', 'solid/stress', ...): what a checkpoint stores so that a run continues
    exactly (the rates the leapfrog carries, spring histories, stresses, error bits)."""
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(state)
    return {"/".join(str(getattr(k, "name", k)) for k in path): np.asarray(leaf) for path, leaf in leaves}


# leaves added to the state after checkpoints were first written: a checkpoint without one keeps the
# template's value (a freshly built scene's: nothing counted yet)
ADDED_LEAVES = ("pool/bodies_out", "pool/body_exit_time", "solid/external_work")


def from_arrays(template, arrays: dict, resizable=("dem/pair_spring",), added=ADDED_LEAVES):
    """The state of ``template``'s structure and dtypes with the leaves of ``arrays`` (as from
    :func:`to_arrays`). A missing or extra leaf (except a missing one of ``added``, which keeps the
    template's value), another dtype, or another shape (except for the leaves in ``resizable``,
    whose slot count follows a neighbour list) is a ValueError."""
    import jax

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    names = ["/".join(str(getattr(k, "name", k)) for k in path) for path, _ in leaves]
    arrays = dict(arrays)
    for name, (_, leaf) in zip(names, leaves):
        if name in added and name not in arrays:
            arrays[name] = np.asarray(leaf)
    if set(names) != set(arrays):
        raise ValueError(f"checkpoint leaves {sorted(set(arrays) ^ set(names))} do not match the scene's state")
    out = []
    for name, (_, leaf) in zip(names, leaves):
        a = np.asarray(arrays[name])
        if a.dtype != leaf.dtype:
            raise ValueError(f"checkpoint {name}: dtype {a.dtype}, the scene's state has {leaf.dtype}")
        if a.shape != leaf.shape and name not in resizable:
            raise ValueError(f"checkpoint {name}: shape {a.shape}, the scene's state has {leaf.shape}")
        out.append(jnp.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, out)
