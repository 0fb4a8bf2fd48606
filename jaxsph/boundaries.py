"""Wall treatments.

``dynamic``: the paper's boundary (sec. 4.1): three layers of fixed dummy
particles whose velocity and acceleration stay zero while their density (and
so pressure, by the fluid EOS) evolves by the continuity equation "as fluid
particles do" (the dynamic boundary condition of Crespo et al. 2007, as in
DualSPHysics). As in DualSPHysics, a dummy's density is not allowed below ρ0,
so an emptying wall never pulls fluid onto itself with negative pressure.
"""
from __future__ import annotations

import jax.numpy as jnp

from . import fluid


def dynamic_wall_density_rate(kernel, h, dim, pos_a, rho_a, pos_cols, vel_cols, rho_pad, m_b, idx_rows):
    """Eq. 6 for a block of wall rows (v_a = 0): dρ̄_a/dt = ρ̄_a Σ_b (m_b/ρ̄_b) (0 - v_b)·∇_a W_ab.  [B]."""
    geom = fluid.pair_geometry(kernel, h, dim, pos_a, pos_cols, idx_rows)
    dv = fluid.relative_velocity(None, vel_cols, idx_rows, dim, wall_rows=True)
    rate, _ = fluid.continuity_rate(rho_a, m_b / fluid.take(rho_pad, idx_rows), geom, dv)
    return rate


def clamp_wall_density(cfg, density, params):
    """Dummy particles keep ρ̄ >= ρ0 of the fluid EOS (DualSPHysics' guard against boundary
    absorption); scenes without dynamic walls (and so, maybe, without fluid params) pass through."""
    if cfg.n_wall == 0 or cfg.physics.walls is None:
        return density
    a, b = cfg.wall_range
    return density.at[a:b].set(jnp.maximum(density[a:b], params.fluid.eos.rho0))
