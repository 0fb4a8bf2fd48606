"""Stability bounds on the time step and checks of a run's inputs (host side).

:func:`stability_bounds` names every upper bound on Δt that applies to a scene (acoustic CFL of the
fluid and of the solid, viscous and body-force conditions, the DEM contact time), with the
measurements behind the constants; :func:`stable_dt` is the default time step, :func:`check_dt`
and :func:`check_state` refuse a time step or an initial state that cannot run. Nothing here is
traced: these run once before a run (``jaxsph.driver.run``) or in a scene's builder.
"""
from __future__ import annotations

import math

import numpy as np

from . import dem, diagnostics, rigid, solid
from . import params as P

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
        c_l = solid.longitudinal_speed(sp)  # the P wave's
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
    if not cfg.per_particle_mass:
        # the pair passes then take one mass per phase (pairs.Columns): refuse a phase whose masses differ
        mass = np.asarray(state.mass)
        for name, (a, b) in cfg.phases.items():
            spread = np.ptp(mass[a:b]) if b > a else 0.0
            if spread > 1e-6 * np.abs(mass[a:b]).max(initial=0.0):
                raise ValueError(f"state.mass[{a}:{b}] ({name}): masses from {mass[a:b].min():.6g} to "
                                 f"{mass[a:b].max():.6g}; without coupling or an inlet every particle of a phase "
                                 "must have the same mass (the pair passes take one per phase)")
    if cfg.physics.inlet is not None:
        if state.pool is None or state.pool.role.shape[0] != cfg.n_fluid:
            raise ValueError(f"state.pool: the scene declares an inlet over its {cfg.n_fluid} fluid slots; got "
                             f"{None if state.pool is None else state.pool.role.shape[0]} roles")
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

