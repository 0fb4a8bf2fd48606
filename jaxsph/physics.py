"""Assemble the right-hand side of a scene from only the terms it declares.

``make_rhs(cfg)`` runs in plain Python at trace time: a sub-model that is
``None``/off in ``cfg.physics`` is never traced, so it never reaches the
compiled program (no ``lax.cond`` on config flags, no multiply-by-zero).
"""
from __future__ import annotations

import jax.numpy as jnp

from . import boundaries, fluid
from .eos import get_eos
from .kernels import get_kernel


def make_pressure(cfg):
    """P(ρ̄) for all SPH particles [N] (fluid EOS for fluid and wall particles: the dynamic
    boundary's dummies are fluid-like; ε = 1 until coupling)."""
    fm = cfg.physics.fluid
    eos = get_eos(fm.eos)
    nf = cfg.n_fluid

    def pressure(params, density):
        if fm.eos == "mie_gruneisen":
            p = eos.pressure(density, 0.0, params.fluid.eos, s3_power=fm.mg_s3_power)
        else:
            p = eos.pressure(density, 0.0, params.fluid.eos)
        if fm.negative_pressure == "clamp":
            # Free-surface treatment: fluid particles carry no tension, P = max(P, 0).
            p = jnp.concatenate([jnp.maximum(p[:nf], 0.0), p[nf:]])
        return p

    return pressure


def make_rhs(cfg):
    """Return ``rhs(params, position, velocity, density, mass, idx) -> (acceleration [N,d], density_rate [N])``.

    idx: SPH–SPH Dense neighbour indices [N, K] padded with N.
    """
    fm = cfg.physics.fluid
    if fm is None:
        raise ValueError("physics.fluid: a scene without fluid has no SPH right-hand side yet")
    kernel = get_kernel(cfg.kernel)
    pressure_fn = make_pressure(cfg)
    h, dim, nf, n = cfg.h, cfg.dim, cfg.n_fluid, cfg.n_sph
    has_walls = cfg.n_wall > 0 and cfg.physics.walls is not None

    def rhs(params, position, velocity, density, mass, idx):
        fp = params.fluid
        c0 = fp.eos.c0
        p = pressure_fn(params, density)
        vol = mass / density  # m/ρ̄
        # One padded copy per scalar field; each is gathered into its own [R, K] array.
        pos_cols = [fluid.pad(position[:, d], fluid.GHOST_DISTANCE) for d in range(dim)]
        vel_cols = [fluid.pad(velocity[:, d]) for d in range(dim)]
        vol_pad = fluid.pad(vol)
        rho_pad = fluid.pad(density, 1.0)
        m_pad = fluid.pad(mass)
        p_rho2 = p / (density * density)
        mp_pad = fluid.pad(mass * p_rho2)

        # ---- fluid rows: continuity + momentum --------------------------------
        idx_f = idx[:nf]
        geom = fluid.pair_geometry(kernel, h, dim, position[:nf], pos_cols, idx_f)
        dv = fluid.relative_velocity(velocity[:nf], vel_cols, idx_f, dim)
        vol_b = vol_pad[idx_f]
        rho_a = density[:nf]
        drho_f, v_dot_x = fluid.continuity_rate(rho_a, vol_b, geom, dv)
        need_rho_b = fm.artificial_viscosity or fm.viscosity or fm.density_diffusion
        rho_b = rho_pad[idx_f] if need_rho_b else None
        if fm.density_diffusion == "molteni":
            drho_f = drho_f + fluid.density_diffusion_rate(rho_a, rho_b, vol_b, geom, h, c0, fp.delta)

        m_b = m_pad[idx_f]
        # −(P_a/ρ̄_a² + P_b/ρ̄_b²) m_b − m_b π_ab, multiplied by ∇W = x_ab F below (eq. 7)
        coef = m_b * p_rho2[:nf, None] + mp_pad[idx_f]
        if fm.artificial_viscosity:
            coef = coef + m_b * fluid.artificial_viscosity(v_dot_x, geom.r2, rho_a, rho_b, h, c0, fp.alpha, fp.beta)
        coef = -coef * geom.grad
        acc = [jnp.sum(coef * geom.dx[d], axis=1) for d in range(dim)]
        if fm.viscosity is not None:
            visc = m_b * fluid.laminar_viscosity_coefficient(fm.viscosity, geom.r2, geom.grad, rho_a, rho_b, h, fp.mu)
            acc = [acc[d] + jnp.sum(visc * dv[d], axis=1) for d in range(dim)]
        acc_f = jnp.stack(acc, axis=1)
        if cfg.physics.gravity:
            acc_f = acc_f + params.gravity

        if not has_walls:
            return acc_f, drho_f

        # ---- wall rows: continuity only, their velocity is fixed at zero ----------
        drho_w = boundaries.dynamic_wall_density_rate(cfg, kernel, position, density, pos_cols, vel_cols, vol_pad, idx)
        acc_w = jnp.zeros((n - nf, dim), acc_f.dtype)
        return jnp.concatenate([acc_f, acc_w]), jnp.concatenate([drho_f, drho_w])

    return rhs
