"""Stage ``fluid``: the fluid rows' continuity and momentum (eqs. 6–7) and the dynamic walls'
continuity, as two passes of the pair layer.

The fluid rows see fluid, wall and rigid-body neighbours (a rigid body's particles are a moving
dynamic boundary; their reaction is stage ``rigid_loads``); solid neighbours act through stage
``interface``. Coupled scenes give each fluid particle its share of the mixture's mass,
m_a = ε_a ρ_a dx² (so that m_a/ρ̄_a is its lattice volume): masses are gathered, not selected by
phase.
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import fluid, neighbors, pairs
from ..kernels import get_kernel
from .common import FLUID_PHASES, make_pressure


def active(cfg) -> bool:
    return cfg.physics.fluid is not None and cfg.n_fluid + cfg.n_wall > 0


def make(cfg):
    """``stage(params, state, nbrs, rates) -> rates``: adds the fluid and wall rows' acc and
    dρ̄/dt; with the hydrodynamic coupling also shares eq. 26's θ [n_fluid, d] (the pressure and
    laminar-viscous acceleration of the fluid rows)."""
    fm = cfg.physics.fluid
    kernel = get_kernel(cfg.kernel)
    pressure_fn = make_pressure(cfg)
    h, dim = cfg.h, cfg.dim
    coupled = cfg.physics.coupling is not None
    with_theta = coupled and cfg.physics.coupling.hydrodynamic
    has_walls = cfg.n_wall > 0 and cfg.physics.walls is not None
    # the fluid rows' neighbours: fluid, walls and rigid-body particles (a solid acts through stage
    # interface); in scene order, so that a scene of only these phases reads every slot unselected
    neighbours = tuple(p for p in cfg.phases if p in FLUID_PHASES + ("rigid",))

    def fluid_terms(fp, with_porosity):
        c0 = fp.eos.c0

        def terms(blk):
            """Eqs. 6–7 per pair: (acc_0, ..., acc_{d-1}, dρ̄/dt[, θ_0, ...]) terms, each [B, K]."""
            geom, dv, m_b = blk.geom, blk.dv, blk.m_b
            rho_a = blk.rows["rho"]
            rho_b = blk.col("rho")
            # V_b = m_b/ρ̄_b as m_b × a gathered per-particle 1/ρ̄: a division per pair is an
            # "expensive" op with several users, which XLA:CPU will not fuse into the block's
            # reduction, so ρ̄_b and V_b were materialised as [B, K] arrays; with the gather the
            # whole block is one loop (0.89× the fluid rows' time, 20k dam break).
            vol_b = m_b * blk.col("inv_rho")
            cont, v_dot_x = fluid.continuity_terms(vol_b, geom, dv)
            factors = fluid.pair_factors(geom, rho_a, rho_b, h)
            drho_term = rho_a[:, None] * cont  # eq. 6
            if fm.density_diffusion == "molteni":
                kd = fp.delta * h * c0
                if not with_porosity:
                    drho_term = drho_term + kd * fluid.density_diffusion_terms(rho_a, rho_b, vol_b, geom, factors)
                else:
                    # Diffuse the actual density ρ = ρ̄/ε, not ρ̄: ρ̄ varies with the porosity field
                    # of a still fluid, and smoothing it would create pressure where there is none.
                    eps_a = blk.rows["eps"]
                    drho_term = drho_term + (eps_a * kd)[:, None] * fluid.density_diffusion_terms(
                        rho_a / eps_a, rho_b / blk.col("eps"), vol_b, geom, factors)
            # Eq. 7: −Σ_b m_b (P_a/ρ̄_a² + P_b/ρ̄_b² + π_ab) ∇_a W_ab (+ viscous term)
            coef = blk.row("prho") + blk.col("prho")
            visc = None
            if fm.viscosity is not None:
                visc = m_b * fluid.laminar_viscosity_coefficient(fm.viscosity, geom, factors, rho_a, rho_b, fp.mu)

            def momentum(c):  # Σ_b c_ab x_ab (+ Σ_b visc_ab v_ab) per dimension, as pair terms
                t = [c * geom.dx[d] for d in range(dim)]
                return t if visc is None else [t[d] + visc * dv[d] for d in range(dim)]

            # eq. 26: pressure and laminar viscous parts only
            theta = momentum(-m_b * coef * geom.grad) if with_theta else []
            if fm.artificial_viscosity:
                coef = coef + fluid.artificial_viscosity(v_dot_x, factors, h, c0, fp.alpha, fp.beta)
            # one output per rate (each costs an accumulator in the fused loop), in output order
            return momentum(-m_b * coef * geom.grad) + [drho_term] + theta

        return terms

    def wall_terms(blk):
        """Eq. 6 per pair of a dynamic-wall row (v_a = 0; see boundaries.py)."""
        term, _ = fluid.continuity_terms(blk.m_b * blk.col("inv_rho"), blk.geom, blk.dv)
        return [term]

    def wall_finish(rows, sums):
        return (rows["rho"] * sums[0],)

    def stage(params, state, nbrs, rates):
        porosity = rates.shared.get("porosity")
        density = state.density
        idx = neighbors.sph_part(nbrs).idx
        p_rho2 = pressure_fn(params, density, porosity) / (density * density)
        cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)
        cols.add("rho", density, 1.0).add("prho", p_rho2).add("inv_rho", 1.0 / density, 1.0)
        f0, f1 = cfg.phases["fluid"] if cfg.n_fluid else (0, 0)
        row_values = {"rho": density[f0:f1], "prho": p_rho2[f0:f1]}
        if porosity is not None:
            cols.add("eps", porosity, 1.0)
            row_values["eps"] = porosity[f0:f1]
        if cfg.n_fluid:
            fluid_pass = pairs.PairPass("fluid_rows", ("fluid",), neighbours,
                                        fluid_terms(params.fluid, porosity is not None),
                                        row_fields=tuple(row_values))
            out = pairs.run_pass(cfg, kernel, fluid_pass, cols, row_values, idx)
            rates = rates.add_acc("fluid", jnp.stack(out[:dim], axis=1)).add_drho("fluid", out[dim])
            if with_theta:
                rates = rates.share(theta=jnp.stack(out[dim + 1:], axis=1))
        if has_walls:
            w0, w1 = cfg.phases["wall"]
            # wall rows list only their non-wall neighbours, in the first slots (neighbors.wall_capacity)
            wall_pass = pairs.PairPass("wall_rows", ("wall",), neighbours, wall_terms, wall_finish,
                                       row_fields=("rho",), row_velocity=False,
                                       width=neighbors.wall_capacity(idx.shape[1]))
            (drho_w,) = pairs.run_pass(cfg, kernel, wall_pass, cols, {"rho": density[w0:w1]}, idx)
            rates = rates.add_drho("wall", drho_w)
        return rates

    return stage
