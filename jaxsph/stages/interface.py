"""Stage ``interface``: the fluid–solid SPH pairs, both ways, as two passes of the pair layer
(traced only when a scene has both water and a solid).

Formulation (the same pair bracket in both directions, so momentum is exact): for a fluid
particle a and a solid particle b, or the other way round,

    dv_a/dt = Σ_b m_b [ −(P_a/ρ_a² + P_b/ρ_b²) I + (τ_a + τ_b)/(ρ_a ρ_b) − Π_ab I ] · ∇_a W_ab,

eq. 10's bracket with τ = 0 on the fluid side: each phase's pressure from its own EOS (the fluid's
at ρ = ρ̄, eq. 8 or the low-Mach EOS; the solid's eq. 13), the solid's deviatoric stress acting
on the fluid (traction continuity), Π_ab Monaghan's with the fluid's α, β and c0 (the fluid is
the soft side; one Π for both directions). The fluid's density sees the solid's motion,
dρ_a/dt += ρ_a Σ_b (m_b/ρ_b) v_ab·∇_a W_ab over its solid neighbours (eq. 6), and the solid's
density and velocity gradient (eq. 9, eq. 11's rates; stage ``solid``) see the fluid's: each
side's pressure and stress then do work only through its own EOS and elastic energy, as in a
single-phase pair (with solid-only kinematics a water layer on an elastic slab gained energy
until it blew up). The artificial stress stays solid–solid. No laminar viscosity or δ-diffusion
across the interface (the densities differ ×9 between water and copper). The wall rows take no
part. AV work on the solid side is counted in its heat (half of each pair's).
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import fluid, neighbors, pairs
from ..kernels import get_kernel
from .common import SOLID_PHASES, make_pressure, make_solid_pressure


def active(cfg) -> bool:
    return cfg.physics.solid is not None and cfg.physics.fluid is not None and cfg.n_fluid > 0


def make(cfg):
    """``stage(params, state, nbrs, rates) -> rates``: adds the interface accelerations of both
    sides, the fluid rows' density rate over their solid neighbours and the solid's AV heat."""
    kernel = get_kernel(cfg.kernel)
    fluid_pressure = make_pressure(cfg)
    solid_pressure = make_solid_pressure(cfg)
    h, n = cfg.h, cfg.n_sph
    s0, s1 = cfg.solid_range
    solid_rows = tuple(p for p in SOLID_PHASES if p in cfg.phases)

    def bracket_terms(fp, fluid_side):
        c0, alpha, beta = fp.eos.c0, fp.alpha, fp.beta

        def terms(blk):
            geom, dv, m_b = blk.geom, blk.dv, blk.m_b
            rho_a, tau_a = blk.rows["rho"], blk.rows["tau"]
            rho_b = blk.col("rho")
            v_dot_x = pairs.dot(dv, geom.dx)
            inv_rr = 1.0 / (rho_a[:, None] * rho_b)
            iso = -(blk.row("prho") + blk.col("prho"))
            pi = fluid.artificial_viscosity(v_dot_x, fluid.pair_factors(geom, rho_a, rho_b, h), h, c0, alpha, beta)
            iso = iso - pi
            s_xx = iso + (tau_a[:, 0:1] + blk.col("tau_xx")) * inv_rr
            s_yy = iso + (tau_a[:, 1:2] + blk.col("tau_yy")) * inv_rr
            s_xy = (tau_a[:, 2:3] + blk.col("tau_xy")) * inv_rr
            gx, gy = geom.grad * geom.dx[0], geom.grad * geom.dx[1]
            out = [m_b * (s_xx * gx + s_xy * gy), m_b * (s_xy * gx + s_yy * gy)]
            if fluid_side:  # fluid rows: eq. 6 over the solid neighbours (× ρ_a after the sum)
                return out + [m_b / rho_b * v_dot_x * geom.grad]
            return out + [0.5 * m_b * pi * v_dot_x * geom.grad]  # solid rows: AV heat

        return terms

    def fluid_finish(rows, sums):
        return sums[0], sums[1], rows["rho"] * sums[2]

    groups = neighbors.group_names(cfg)
    fluid_group = "fluid_solid" if "fluid_solid" in groups else None
    solid_group = "solid_fluid" if "solid_fluid" in groups else None

    def stage(params, state, nbrs, rates):
        sph = neighbors.sph_part(nbrs)
        density = state.density
        # the fluid's pressure at its actual density ρ̄/ε near a coupled disk (eq. 4), as in stage fluid
        prho = (fluid_pressure(params, density, rates.shared.get("porosity")) / (density * density)).at[s0:s1].set(
            solid_pressure(params, density[s0:s1]) / (density[s0:s1] ** 2))
        tau = jnp.zeros((n, 3), density.dtype).at[s0:s1].set(state.solid.stress[:, :3])  # 0 in the fluid
        cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)
        cols.add("rho", density, 1.0).add("prho", prho)
        for k, name in enumerate(("tau_xx", "tau_yy", "tau_xy")):
            cols.add(name, tau[:, k])
        f0, f1 = cfg.phases["fluid"]
        # both passes read their phase-group sub-lists: the fluid rows' solid neighbours, the solid
        # rows' fluid neighbours (neighbors.pair_groups), K_g slots instead of K
        fluid_pass = pairs.PairPass("interface_fluid_rows", ("fluid",), SOLID_PHASES,
                                    bracket_terms(params.fluid, True), fluid_finish, row_fields=("rho", "prho", "tau"),
                                    group=fluid_group)
        solid_pass = pairs.PairPass("interface_solid_rows", solid_rows, ("fluid",),
                                    bracket_terms(params.fluid, False), row_fields=("rho", "prho", "tau"),
                                    group=solid_group)
        fx, fy, drho_f = pairs.run_pass(cfg, kernel, fluid_pass, cols,
                                        {"rho": density[f0:f1], "prho": prho[f0:f1], "tau": tau[f0:f1]}, sph)
        sx, sy, heat_s = pairs.run_pass(cfg, kernel, solid_pass, cols,
                                        {"rho": density[s0:s1], "prho": prho[s0:s1], "tau": tau[s0:s1]}, sph)
        rates = rates.add_acc("fluid", jnp.stack([fx, fy], axis=1)).add_drho("fluid", drho_f)
        rates = rates.add_acc_rows(cfg, (s0, s1), jnp.stack([sx, sy], axis=1))
        return rates.replace(solid=rates.solid._replace(heat_rate=rates.solid.heat_rate + heat_s))

    return stage
