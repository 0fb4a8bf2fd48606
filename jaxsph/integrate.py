"""Time stepping and the scan driver.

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
host loop in :func:`run` handles chunks: progress bar, overflow check and
recompute, NaN/escape decoding, HDF5 writes. It never syncs per step.
"""
from __future__ import annotations

import functools
import logging
import math
import time as _time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import boundaries, dem, diagnostics, neighbors, rigid, solid
from . import params as P
from .physics import make_rhs, row_mesh
from .state import ERR_ESCAPED, ERR_NAN, State, from_arrays, to_arrays

_log = logging.getLogger(__name__)

# ---- stability bounds -----------------------------------------------------------

ACOUSTIC_CFL = 0.4  # Δt <= 0.4 h / (c0 + v_max): stability bound for the acoustic waves
VISCOUS_NUMBER = 0.125  # Δt <= 0.125 h² ρ0/μ (Morris et al. 1997)
FORCE_NUMBER = 0.25  # Δt <= 0.25 sqrt(h/|g|) (Monaghan 1992)
DEFAULT_SAFETY = 0.6  # default Δt = 0.6 × bound, i.e. an acoustic Courant number of 0.24
# Solids: Δt <= 0.2 h/(c_L + v_max). Measured on an elastic copper block (dx = 0.06 mm, h = 1.25 dx,
# random velocities, α = 0.05): at Courant 0.4 the total energy grows exponentially (×1.6 per
# 0.3 µs), at 0.19 it drifts 3.5 % in 3 µs, at 0.13 (the paper's Δt = 2e-9 s) 0.7 %.
SOLID_CFL = 0.2
# Weakly damped fluids (issue #13 item 2). Measured on the hydrostatic tank (dx = 0.05 m, 200 fluid
# + 168 wall particles, c0 = 22.1 m/s, h = 1.25 dx, Tait, no density diffusion, μ = 1e-3), float32
# (float64 the same to 5 %), 40000 steps or until the run blew up (time of the blow-up) at
# dt = f × 0.4 h/c0:
#
#   α = 0:     f = 1: 0.93 s, 0.9: 1.4 s, 0.8: 2.5 s, 0.7: 4.6 s, 0.6: 8.7 s, 0.5: 17.5 s; at 0.4 and 0.3
#              it lasted 18 / 13.5 s, but max |v| was still growing (0.06 -> 0.58 / 0.12 m/s)
#   α = 0.001: f = 1: 0.92 s, 0.6: 10.5 s;   α = 0.003: f = 1: 0.99 s, 0.6: 18.6 s
#   α = 0.01:  f = 1: 1.0 s, 0.8: 5.8 s; 0.7 and 0.6 lasted 32 / 27 s (max |v| <= 1.5 / 0.7 m/s)
#   α = 0.03:  f = 1: 2.3 s; 0.8 lasted 36 s (max |v| <= 0.8 m/s), 0.6 27 s and came to rest
#              (max |v| 3e-4 m/s at the end);  α = 0 with μ = 5.2 Pa s (α_eff = 0.030): f = 1: 2.3 s
#   α = 0.05:  f = 1 and 0.8 lasted 45 / 36 s (max |v| <= 2.6 / 0.5 m/s);  α = 0.1: f = 1 lasted 45 s
#   α = 0 with the Molteni δ-term (δ = 0.1): f = 1 and 0.6 lasted 45 / 27 s (max |v| <= 0.17 m/s)
#
# With no dissipation the blow-up time grows like dt^-4 but no dt is stable for a long run: such a
# fluid is refused (check_dissipation). Below α_eff = 0.1 the leapfrog's acoustic bound is
# 0.24 h/(c0 + v_max) (0.6 x 0.4: α = 0.01 and 0.03 lasted there, both blew up at 0.4).
# α_eff = α + 8ν/(h c0) counts the laminar viscosity as the artificial viscosity of the same ν.
MIN_FLUID_DAMPING = 0.01  # α_eff below this without density diffusion: refused
FULL_CFL_DAMPING = 0.1  # α_eff from which ACOUSTIC_CFL applies without density diffusion
WEAK_DAMPING_CFL = 0.24


def _max_speed(velocity) -> float:
    """max |v| over the rows of ``velocity`` [n, dim] (0 for no rows), host side."""
    v = np.asarray(velocity)
    return float(np.max(np.linalg.norm(v, axis=1), initial=0.0)) if v.size else 0.0


def stability_bounds(cfg, params, v_max: float = 0.0, state=None) -> dict:
    """Named upper bounds on Δt [s] from the CFL, viscous and body-force conditions, and, for
    scenes with DEM (given ``state``), the contact-time bound (host side).

    The acoustic CFL bounds take v_max = max(``v_max``, the fastest particle of ``state``): pass
    ``v_max`` for a speed the state does not show yet (an inlet, an impact to come). Physical
    parameters out of range (negative or non-finite viscosity, sound speed, ...) raise a
    ValueError naming them before any bound is computed."""
    out = {}
    try:
        v_max = float(v_max)
    except (TypeError, ValueError):
        raise ValueError(f"v_max = {v_max!r}: must be a finite number >= 0 [m/s]") from None
    if not (math.isfinite(v_max) and v_max >= 0):
        raise ValueError(f"v_max = {v_max!r}: must be a finite number >= 0 [m/s]")
    gravity = np.asarray(params.gravity, dtype=float)
    if not np.all(np.isfinite(gravity)):
        raise ValueError(f"params.gravity = {gravity.tolist()}: must be finite [m/s^2]")
    h = cfg.h
    g = float(np.linalg.norm(gravity))
    if cfg.physics.solid is not None:
        sp = params.solid
        if sp is None:
            raise ValueError("params.solid: a scene with physics.solid needs SolidParams "
                             "(jaxsph.params.elastic_solid_params or copper_params)")
        if cfg.physics.solid.plasticity is not None and sp.johnson_cook is None:
            raise ValueError("params.solid.johnson_cook: None, but the scene declares Johnson–Cook plasticity")
        solid.check_params(sp)
        rho0, c0, g_mod = float(sp.eos.rho0), float(sp.eos.c0), float(sp.shear_modulus)
        # longitudinal (P-wave) speed: c_L² = (K + 4G/3)/ρ0, with K = ρ0 c0² (bulk sound speed c0)
        c_l = math.sqrt(c0 * c0 + 4.0 * g_mod / (3.0 * rho0))
        v = v_max
        if state is not None:
            a, b = cfg.solid_range
            v = max(v, float(np.max(np.linalg.norm(np.asarray(state.velocity[a:b]), axis=1))))
            if state.dem is not None:  # an abrasive's impact speed sets the solid's velocity scale
                v = max(v, float(np.max(np.linalg.norm(np.asarray(state.dem.velocity), axis=1))))
            if state.rigid is not None:  # the fastest point of a rigid body
                v_j = rigid.particle_kinematics(state.rigid)[1]
                v = max(v, float(np.max(np.linalg.norm(np.asarray(v_j), axis=1), initial=0.0)))
        out["solid acoustic CFL 0.2 h/(c_L+v_max)"] = SOLID_CFL * h / (c_l + v)
    if cfg.rigid_solid_contact and params.rigid is None:
        raise ValueError("params.rigid: a scene with rigid–solid contact needs RigidParams (jaxsph.params.rigid_params)")
    if cfg.n_fluid + cfg.n_wall:
        fp = params.fluid
        P.check_fluid_params(fp, cfg.physics.fluid.eos)
        if cfg.physics.coupling is not None:
            P.check_coupling_params(params.coupling, fp)
        check_dissipation(cfg, fp)
        c0 = float(fp.eos.c0)
        v = v_max
        if state is not None:  # the fastest SPH particle of the state (fluid, walls, solid, rigid rows)
            v = max(v, _max_speed(state.velocity[:cfg.n_sph]))
        alpha_eff, diffusion = fluid_damping(cfg, fp)
        if diffusion or alpha_eff >= FULL_CFL_DAMPING:
            out["acoustic CFL 0.4 h/(c0+v_max)"] = ACOUSTIC_CFL * h / (c0 + v)
        else:
            out[f"acoustic CFL {WEAK_DAMPING_CFL} h/(c0+v_max) (α_eff = {alpha_eff:.3g} < {FULL_CFL_DAMPING}, "
                "no density diffusion)"] = WEAK_DAMPING_CFL * h / (c0 + v)
        if cfg.physics.fluid.viscosity is not None and float(fp.mu) > 0:
            out["viscous 0.125 h² ρ0/μ"] = VISCOUS_NUMBER * h * h * float(fp.eos.rho0) / float(fp.mu)
        if cfg.physics.gravity and g > 0:
            out["body force 0.25 sqrt(h/|g|)"] = FORCE_NUMBER * math.sqrt(h / g)
    if cfg.physics.dem is not None and state is not None and state.dem is not None:
        dem.check_params(cfg, params)
        out.update(dem.stability_bounds(cfg, params, state.dem))
    return out


def fluid_damping(cfg, fp) -> tuple:
    """(α_eff, density diffusion on) of a fluid: α_eff = α + 8 ν/(h c0), the artificial viscosity
    plus the laminar viscosity ν = μ/ρ0 in the same units (ν_AV = α h c0/8 in 2D); density
    diffusion counts when the scene declares it with δ > 0."""
    fm = cfg.physics.fluid
    alpha = float(fp.alpha) if fm.artificial_viscosity else 0.0
    nu = float(fp.mu) / float(fp.eos.rho0) if fm.viscosity is not None else 0.0
    diffusion = fm.density_diffusion is not None and float(fp.delta) > 0.0
    return alpha + 8.0 * nu / (cfg.h * float(fp.eos.c0)), diffusion


def check_dissipation(cfg, fp) -> None:
    """ValueError for a fluid with no dissipation: α_eff < MIN_FLUID_DAMPING and no density
    diffusion (measurements at WEAK_DAMPING_CFL)."""
    alpha_eff, diffusion = fluid_damping(cfg, fp)
    if not diffusion and alpha_eff < MIN_FLUID_DAMPING:
        raise ValueError(
            f"alpha = {P.value_text(fp.alpha)}, no density diffusion (density_diffusion = "
            f"{cfg.physics.fluid.density_diffusion!r}, delta = {P.value_text(fp.delta)}) and mu = {P.value_text(fp.mu)} "
            f"(α_eff = α + 8μ/(ρ0 h c0) = {alpha_eff:.3g}): the fluid has no dissipation and goes unstable at every "
            f"dt (hydrostatic tank, α = 0: blew up after 0.9 / 2.5 / 8.7 / 17.5 s at 1 / 0.8 / 0.6 / 0.5 x the "
            f"acoustic CFL bound); need α_eff >= {MIN_FLUID_DAMPING} or density_diffusion = 'molteni' with delta > 0")


def stable_dt(cfg, params, v_max: float = 0.0, safety: float = DEFAULT_SAFETY, state=None) -> float:
    """Default time step: ``safety`` × the tightest stability bound."""
    bounds = stability_bounds(cfg, params, v_max, state)
    if not bounds:
        raise ValueError("dt: no stability bound applies (a DEM scene must pass its state)")
    return safety * min(bounds.values())


def check_dt(cfg, params, v_max: float = 0.0, state=None) -> None:
    """ValueError naming the violated bound if ``params.dt`` exceeds a stability limit."""
    dt = float(params.dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt}: must be a finite number > 0")
    for name, bound in stability_bounds(cfg, params, v_max, state).items():
        if dt > bound * (1 + 1e-6):  # a float32 dt rounds by up to 6e-8
            raise ValueError(f"dt = {dt:.6g} s: above the stability bound {name} = {bound:.6g} s")


def check_state(cfg, state) -> None:
    """ValueError naming the field and particle if the initial state is non-finite or a particle
    lies outside the neighbour-search box [0, box) (host side)."""
    for name in ("position", "velocity", "density", "mass"):
        v = np.asarray(getattr(state, name))
        bad = ~np.isfinite(v) if v.ndim == 1 else ~np.all(np.isfinite(v), axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"state.{name}[{i}] = {v[i].tolist()}: must be finite "
                             f"({diagnostics.phase_of(cfg, i)[0]} particle)")
    pos = np.asarray(state.position)
    out = ~np.all((pos >= 0.0) & (pos < np.asarray(cfg.box)), axis=1)
    if out.any():
        i = int(np.argmax(out))
        raise ValueError(f"state.position[{i}] = {pos[i].tolist()}: outside the box [0, {list(cfg.box)})")
    if cfg.physics.dem is not None:
        if state.dem is None or state.dem.position.shape[0] != cfg.n_dem:
            raise ValueError(f"state.dem: the scene declares {cfg.n_dem} DEM disks (cfg.n_points); "
                             f"got {None if state.dem is None else state.dem.position.shape[0]}")
        dem.check_state(cfg, state.dem)
    if cfg.physics.rigid is not None:
        rigid.check_state(cfg, state.rigid)
        a, b = cfg.phases["rigid"]
        x_j, v_j = (np.asarray(x) for x in rigid.particle_kinematics(state.rigid))
        for name, want, got in (("position", x_j, state.position), ("velocity", v_j, state.velocity)):
            err = np.abs(np.asarray(got)[a:b] - want).max(initial=0.0)
            if err > 1e-6 * max(1.0, np.abs(want).max(initial=0.0)):
                raise ValueError(f"state.{name}[{a}:{b}]: the rigid phase's rows must follow their bodies "
                                 f"(rigid.particle_kinematics; off by {err:.3g})")
    if cfg.physics.solid is not None:
        want = (cfg.n_solid_all, 4)
        if state.solid is None or tuple(state.solid.stress.shape) != want:
            raise ValueError(f"state.solid: the scene declares {cfg.n_solid_all} solid particles; need stress "
                             f"of shape {want}, got {None if state.solid is None else state.solid.stress.shape}")


# ---- compilation ------------------------------------------------------------------

# XLA:CPU code generation for the compiled programs (docs/design.md §4). The pair loops of
# physics.make_sph_rhs end in row reductions over the K neighbours. The legacy loop emitters
# vectorise such a reduction across 8 rows at a time; the default (MLIR) fusion emitters emit it as
# scalar code. And a plain jnp.sum is by default handed to a YNNPACK reduce, which cannot fuse the
# work that produces its [R, K] input, so the input is materialised first. With both off the
# dam-break right-hand side ran 0.49× the default's time (20k fluid particles, 2-core CPU; 0.65×
# from the emitters, 0.76× of the rest from YNNPACK). Results differ only by the order of float
# additions. Other backends compile without options.
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_cpu_experimental_ynn_fusion_type": ""}


def jit_tuned(**jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` compiled with :data:`CPU_COMPILER_OPTIONS` when the default
    backend is the CPU (decided at the first call, so importing jaxsph initialises no backend).
    Called under a trace (inside another jit, grad or vmap) it is a plain nested jit: JAX takes
    compiler options only at the top level, where the outer program's apply."""
    def wrap(fun):
        jitted = {}

        @functools.wraps(fun)
        def call(*args, **kwargs):
            nested = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))
            key = "nested" if nested else "top"
            f = jitted.get(key)
            if f is None:
                opts = CPU_COMPILER_OPTIONS if not nested and jax.default_backend() == "cpu" else None
                f = jitted[key] = jax.jit(fun, compiler_options=opts, **jit_kwargs)
            if not nested:
                args, kwargs = _replicated((args, kwargs))
            return f(*args, **kwargs)

        return call

    return wrap


def _replicated(tree):
    """With several CPU devices (physics.row_mesh) every array of ``tree`` replicated over them, as
    the compiled programs return their results: a chunk that starts from the previous chunk's
    output then has the same input placement as the first and is not compiled again (a second
    compile of the 20k dam break's rollout cost ~2.5 s inside the timed chunk). No-op otherwise."""
    mesh = row_mesh()
    if mesh is None:
        return tree
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, rep) if isinstance(x, (jax.Array, np.ndarray)) else x, tree)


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


# ---- host driver -------------------------------------------------------------------

class SimulationError(RuntimeError):
    """A run went unstable or left its domain; the message names step, particle and field."""


class RunResult(NamedTuple):
    state: State
    nbrs: object
    frames: dict  # numpy arrays stacked over all frames
    wall_s: float  # wall time of the chunks that ran on an already compiled rollout
    compile_s: float  # wall time of the chunks that compiled (the first, and the first after a reallocation)
    recomputed_chunks: int  # chunks redone after a neighbour-list overflow
    timed_steps: int  # steps inside wall_s (throughput = particles × timed_steps / wall_s)


MAX_RECOMPUTES = 20  # per run: each one recompiles, so more means the scene is ill-posed


def split_frames(cfg, frames: dict) -> tuple:
    """(fields, series): entries over all N SPH particles ([F, N, ...]) and every other per-frame
    entry except "time" (scalars, small vectors) — what a FrameWriter takes as frames / series."""
    fields = {k: v for k, v in frames.items()
              if np.ndim(v) >= 2 and np.shape(v)[1] == cfg.n_sph and not k.startswith("dem_")}
    series = {k: v for k, v in frames.items() if k != "time" and k not in fields}
    return fields, series


def checkpoint_arrays(cfg, state, nbrs) -> dict:
    """Everything a run needs to continue exactly from ``state`` (host numpy): every leaf of the
    state (:func:`jaxsph.state.to_arrays`: the rates the leapfrog carries, stresses, spring
    histories) and, with DEM pair contacts, the DEM–DEM list the spring slots are aligned with
    (``nbrs/dem_idx``). The other neighbour lists are rebuilt on restore."""
    arrays = to_arrays(state)
    if cfg.dem_pair_contacts:
        arrays["nbrs/dem_idx"] = np.asarray(nbrs.dem.idx)
    return arrays


def restore(cfg, template, arrays: dict):
    """``(state, nbrs)`` to continue a run from :func:`checkpoint_arrays`' ``arrays``: the state of
    ``template``'s structure (a freshly built scene's state) with the stored leaves, and neighbour
    lists built at its positions (DEM spring slots realigned onto the new DEM–DEM list). No rates
    are re-evaluated: the stored ones are those the next step needs (host side)."""
    arrays = dict(arrays)
    dem_idx = arrays.pop("nbrs/dem_idx", None)
    state = from_arrays(template, arrays)
    nbrs = neighbors.allocate(cfg, state)
    if cfg.dem_pair_contacts:
        if dem_idx is None:
            raise ValueError("checkpoint: nbrs/dem_idx missing (the DEM spring histories cannot be realigned)")
        state = state._replace(dem=state.dem._replace(pair_spring=dem.realign_springs(
            state.dem.pair_spring, jnp.asarray(dem_idx), nbrs.dem.idx)))
    return align_springs(cfg, state, nbrs), nbrs


def _frames_before(start_step: int, steps_per_frame: int, n: int, error_step: int) -> int:
    """How many of a chunk's ``n`` frames (frame i at step start_step + (i + 1) steps_per_frame)
    come before ``error_step``, the first step whose state is bad."""
    return max(0, min(n, (error_step - start_step - 1) // steps_per_frame))


def _write_chunk(writer, cfg, frames, diagnostics_fn, checkpoint):
    fields, series = split_frames(cfg, frames)
    if diagnostics_fn is not None:
        series.update(diagnostics_fn(frames))
    writer.write_frames(frames["time"], fields, series=series, checkpoint=checkpoint)


def run(cfg, params, state, *, n_frames: int, steps_per_frame: int, frames_per_chunk: int = 10,
        writer=None, save_fn: Callable = default_save, progress: bool = True, nbrs=None,
        diagnostics_fn: Callable | None = None) -> RunResult:
    """Run ``n_frames`` frames in chunks of ``frames_per_chunk`` frames.

    After each chunk the host checks the neighbour-list overflow flag (on overflow the list
    is reallocated with more capacity from the chunk's start positions and the chunk is
    recomputed, so no pair is ever dropped), decodes error bits (raising
    :class:`SimulationError` naming the step, the particle and the field, after writing the
    chunk's frames from before the failing step), and commits the chunk to ``writer`` (a
    :class:`jaxsph.io.FrameWriter`): entries of ``save_fn`` over all N particles ([F, N, ...])
    become frames, every other per-frame entry (and ``diagnostics_fn(frames)``, if given) a time
    series, and the state at the chunk's end a checkpoint (:func:`checkpoint_arrays`) to resume
    from. Chunks that compile are timed apart (``compile_s``) from those on compiled code
    (``wall_s``, ``timed_steps``). To continue a run, pass the state and lists of
    :func:`restore` as ``state`` and ``nbrs``.
    """
    for name, value in (("n_frames", n_frames), ("steps_per_frame", steps_per_frame),
                        ("frames_per_chunk", frames_per_chunk)):
        if not (isinstance(value, (int, np.integer)) and value >= 1):
            raise ValueError(f"{name} = {value!r}: must be an integer >= 1")
    check_state(cfg, state)
    check_dt(cfg, params, state=state)
    if nbrs is None:
        state, nbrs = prepare(cfg, params, state)
    else:
        state = align_springs(cfg, state, nbrs)
    from tqdm.auto import tqdm

    bar = tqdm(total=n_frames, desc=cfg.name, unit="frame", disable=not progress)
    chunks, done, recomputed = [], 0, 0
    wall = compile_s = 0.0
    timed_steps = 0
    compiled = set()  # (chunk length, capacities) already compiled
    while done < n_frames:
        n = min(frames_per_chunk, n_frames - done)
        start_state, start_nbrs = state, nbrs
        key = (n,) + neighbors.capacity_key(start_nbrs)
        t0 = _time.perf_counter()
        new_state, new_nbrs, frames = rollout(cfg, params, start_state, start_nbrs, n, steps_per_frame, save_fn)
        overflow = bool(neighbors.overflowed(new_nbrs))
        elapsed = _time.perf_counter() - t0
        if overflow:
            # Recompute the chunk from its saved start with capacities that cover both ends of it.
            recomputed += 1
            if recomputed > MAX_RECOMPUTES:
                raise SimulationError(f"{cfg.name}: neighbour list still overflowing after {MAX_RECOMPUTES} "
                                      f"reallocations at step {int(start_state.step)}: "
                                      f"{neighbors.describe_overflow(cfg, new_nbrs, [start_state, new_state])}")
            if _log.isEnabledFor(logging.INFO):
                _log.info("%s: recomputing the chunk from step %d: %s", cfg.name, int(start_state.step),
                          neighbors.describe_overflow(cfg, new_nbrs, [start_state, new_state]))
            nbrs = neighbors.reallocate(cfg, new_nbrs, start_state, [start_state, new_state])
            state = start_state
            if cfg.dem_pair_contacts:  # carry the contact history onto the new list's slots
                state = state._replace(dem=state.dem._replace(pair_spring=dem.realign_springs(
                    state.dem.pair_spring, start_nbrs.dem.idx, nbrs.dem.idx)))
            continue
        if key in compiled:
            wall += elapsed
            timed_steps += n * steps_per_frame
        else:
            compile_s += elapsed
            compiled.add(key)
        frames = jax.tree_util.tree_map(np.asarray, frames)
        if int(new_state.error):
            # Keep what was valid: the frames before the failing step, then stop with its message.
            message = diagnostics.describe_error(cfg, new_state)
            keep = _frames_before(int(start_state.step), steps_per_frame, n, int(new_state.error_step))
            if keep and writer is not None:
                valid = jax.tree_util.tree_map(lambda a: a[:keep], frames)
                _write_chunk(writer, cfg, valid, diagnostics_fn, None)
            bar.close()
            raise SimulationError(f"{message}; {done + keep} frame(s) before it "
                                  f"{'were written' if writer is not None else 'were computed'}")
        state, nbrs = new_state, new_nbrs
        if writer is not None:
            _write_chunk(writer, cfg, frames, diagnostics_fn, checkpoint_arrays(cfg, state, nbrs))
        chunks.append(frames)
        done += n
        bar.update(n)
    bar.close()
    all_frames = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]} if chunks else {}
    return RunResult(state, nbrs, all_frames, wall, compile_s, recomputed, timed_steps)
