"""Stage ``interface``: the fluid–solid SPH pairs, both ways, as two passes of the pair layer
(traced only when a scene has both water and a solid).

Formulation (the same pair bracket in both directions, so momentum is exact): for a fluid
particle f and a solid particle s, the acceleration of either from the other is

    dv_a/dt = Σ_b m_b [ −P_f/(ρ_f ρ_s) I + τ_s/(ρ_f ρ_s) − Π_fs I ] · ∇_a W_ab,

the fluid's pressure (from its EOS at ρ = ρ̄, eq. 8 or the low-Mach EOS) pushing on the solid, the
solid's deviatoric stress acting on the fluid (traction continuity), Π_fs Monaghan's with the
fluid's α, β and c0 (the fluid is the soft side; one Π for both directions). Energy: the fluid's
density sees the solid's motion, dρ_f/dt += ρ_f Σ_s (m_s/ρ_s) v_fs·∇_f W over its solid neighbours
(eq. 6), so the work of the pressure term is exactly its EOS energy; the solid's velocity
gradient (eq. 11's rates, stage ``solid``) sees the fluid's motion, so the work of the τ term is
exactly its elastic energy. The solid's own pressure (eq. 13) does not act across: its density
(eq. 9) sees only solid neighbours. Measured in awj_impact (CI size, Type 1, 120 µs): with the
solid's continuity over the fluid too and the bracket −(P_f/ρ_f² + P_s/ρ_s²), the film's
particle noise advected past the copper at 200 m/s made ±100–500 MPa of pressure noise in its top
row (K = 139 GPa), which pushed every other surface particle up to 6 dx out of the surface and,
at the paper's dx, off it at ~75 µs; with this form the top row stays within 0.07 dx of its
initial height away from the crater. The artificial stress stays solid–solid. No laminar
viscosity or δ-diffusion across the interface. The wall rows take no part. AV work on the solid
side is counted in its heat (half of each pair's). The power these terms deliver to the solid (their
work at its velocity plus that heat) is its ``work_rate``: the target's energy balance.
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import fluid, neighbors, pairs
from ..kernels import get_kernel
from .common import SOLID_PHASES, make_pressure


def active(cfg) -> bool:
    return cfg.physics.solid is not None and cfg.physics.fluid is not None and cfg.n_fluid > 0


def make(cfg):
    """``stage(params, state, nbrs, rates) -> rates``: adds the interface accelerations of both
    sides, the fluid rows' density rate over their solid neighbours and the solid's AV heat."""
    kernel = get_kernel(cfg.kernel)
    fluid_pressure = make_pressure(cfg)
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
            # the fluid's pressure alone, P_f / (ρ_f ρ_s) (prho holds the fluid's P/ρ²)
            if fluid_side:
                iso = -blk.row("prho") * (rho_a[:, None] / rho_b)
            else:
                iso = -blk.col("prho") * (rho_b / rho_a[:, None])
            pi = fluid.artificial_viscosity(v_dot_x, fluid.pair_factors(geom, rho_a, rho_b, h), h, c0, alpha, beta)
            iso = iso - pi
            s_xx = iso + (tau_a[:, 0:1] + blk.col("tau_xx")) * inv_rr
            s_yy = iso + (tau_a[:, 1:2] + blk.col("tau_yy")) * inv_rr
            s_xy = (tau_a[:, 2:3] + blk.col("tau_xy")) * inv_rr
            gx, gy = geom.grad * geom.dx[0], geom.grad * geom.dx[1]
            out = [m_b * (s_xx * gx + s_xy * gy), m_b * (s_xy * gx + s_yy * gy)]
            if fluid_side:  # fluid rows: eq. 6 over the solid neighbours (× ρ_a after the sum)
                return out + [m_b / rho_b * v_dot_x * geom.grad]
            # solid rows: the AV heat, and the rate at which the fluid's motion relative to the solid
            # strains it, τ_a : (V_b v_ba ⊗ ∇_a W)/ρ_a — the deviatoric traction's part of the energy the
            # water delivers (with the solid's velocity gradient seeing the fluid, stage solid)
            tau_power = -(dv[0] * (tau_a[:, 0:1] * gx + tau_a[:, 2:3] * gy)
                          + dv[1] * (tau_a[:, 2:3] * gx + tau_a[:, 1:2] * gy)) * inv_rr
            return out + [0.5 * m_b * pi * v_dot_x * geom.grad, m_b * tau_power]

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
        # (only the fluid's entries are read: the solid's pressure does not act across)
        prho = (fluid_pressure(params, density, rates.shared.get("porosity")) / (density * density)).at[s0:s1].set(0.0)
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
        sx, sy, heat_s, tau_power = pairs.run_pass(cfg, kernel, solid_pass, cols,
                                        {"rho": density[s0:s1], "prho": prho[s0:s1], "tau": tau[s0:s1]}, sph)
        rates = rates.add_acc("fluid", jnp.stack([fx, fy], axis=1)).add_drho("fluid", drho_f)
        rates = rates.add_acc_rows(cfg, (s0, s1), jnp.stack([sx, sy], axis=1))
        # the energy the water delivers to the solid (SolidState.external_work), exactly what it loses
        # through these pairs less the half of their AV heat left on its side: the work of these forces
        # at the solid's velocity, the AV heat on the solid's side and the deviatoric traction's
        # straining (per pair, the fluid's KE + EOS energy rate plus both heats cancel this to round-off)
        v_s = state.velocity[s0:s1]
        power = sx * v_s[:, 0] + sy * v_s[:, 1] + heat_s + tau_power
        sr = rates.solid
        return rates.replace(solid=sr._replace(heat_rate=sr.heat_rate + heat_s, work_rate=sr.work_rate + power))

    return stage
