"""Stage ``rigid_loads``: the loads on rigid bodies made of SPH particles (the Type 2 abrasive),
reduced to each body's force and torque about its centre.

* The fluid's pair forces on the body's particles: one pass of the pair layer over the rigid rows
  with their fluid neighbours, the mirror of the fluid rows' eq. 7 pair terms (pressure from the
  fluid EOS at the rigid particle's density, Monaghan Π and the laminar viscosity with the fluid's
  constants), so each pair's forces are equal and opposite: m_j × the acceleration is the fluid's
  force on particle j. The density follows eq. 6 over the fluid neighbours with the particle's
  rigid-body velocity (the dynamic boundary of a moving wall).
* Eq. 23 between every rigid particle j and the solid particles a within d_ini of it, equal and
  opposite. The contact point is the solid particle (``dem.penalty_contacts``' "particle" form
  with the body's ω), so the pair's moment about any origin vanishes and angular momentum is
  exact.
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import dem, fluid, neighbors, pairs, rigid
from ..kernels import get_kernel
from .common import SOLID_PHASES, BodyLoads, make_pressure


def active(cfg) -> bool:
    return cfg.physics.rigid is not None


def make(cfg):
    fm = cfg.physics.fluid
    kernel = get_kernel(cfg.kernel)
    h, dim = cfg.h, cfg.dim
    r0, r1 = cfg.phases["rigid"]
    with_fluid = fm is not None and cfg.n_fluid > 0
    pressure_fn = make_pressure(cfg) if with_fluid else None
    fluid_group = "rigid_fluid" if "rigid_fluid" in neighbors.group_names(cfg) else None

    def fluid_terms(fp):
        c0 = fp.eos.c0

        def terms(blk):
            geom, dv, m_b = blk.geom, blk.dv, blk.m_b
            rho_a = blk.rows["rho"]
            rho_b = blk.col("rho")
            cont, v_dot_x = fluid.continuity_terms(m_b / rho_b, geom, dv)
            factors = fluid.pair_factors(geom, rho_a, rho_b, h)
            coef = blk.row("prho") + blk.col("prho")
            if fm.artificial_viscosity:
                coef = coef + fluid.artificial_viscosity(v_dot_x, factors, h, c0, fp.alpha, fp.beta)
            coef = -m_b * coef * geom.grad
            acc = [coef * geom.dx[d] for d in range(dim)]
            if fm.viscosity is not None:
                visc = m_b * fluid.laminar_viscosity_coefficient(fm.viscosity, geom, factors, rho_a, rho_b, fp.mu)
                acc = [acc[d] + visc * dv[d] for d in range(dim)]
            return acc + [cont]

        return terms

    def finish(rows, sums):
        return tuple(sums[:dim]) + (rows["rho"] * sums[dim],)

    def stage(params, state, nbrs, rates):
        rs = state.rigid
        sph = neighbors.sph_part(nbrs)
        idx = sph.idx
        x_j, v_j = state.position[r0:r1], state.velocity[r0:r1]
        zero_j = jnp.zeros((cfg.n_rigid,), x_j.dtype)
        loads = BodyLoads(jnp.zeros_like(rs.velocity), jnp.zeros_like(rs.omega))
        fluid_force = contact_force = jnp.zeros_like(rs.velocity)
        if with_fluid:
            density = state.density
            p_rho2 = pressure_fn(params, density) / (density * density)
            cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)
            cols.add("rho", density, 1.0).add("prho", p_rho2)
            # the rigid rows' fluid neighbours from their phase-group sub-list (neighbors.pair_groups)
            rigid_pass = pairs.PairPass("rigid_fluid_rows", ("rigid",), ("fluid",), fluid_terms(params.fluid), finish,
                                        row_fields=("rho", "prho"), group=fluid_group)
            out = pairs.run_pass(cfg, kernel, rigid_pass, cols, {"rho": density[r0:r1], "prho": p_rho2[r0:r1]}, sph)
            acc_j = jnp.stack(out[:dim], axis=1)
            fluid_force, torque = rigid.body_loads(rs, x_j, state.mass[r0:r1, None] * acc_j, zero_j, cfg.n_bodies)
            loads = BodyLoads(loads.force + fluid_force, torque)
            rates = rates.add_drho("rigid", out[dim])
        if cfg.rigid_solid_contact:
            rm, rp = cfg.physics.rigid, params.rigid
            pen = dem.penalty_contacts(params.dt, rp.penetration, cfg.dx, x_j, v_j, rs.omega[rs.body], zero_j,
                                       state.position, state.velocity, state.mass, idx[r0:r1],
                                       solid_range=cfg.solid_range,
                                       friction=rp.friction if rm.solid_friction_cap else None,
                                       contact_point="particle")
            contact_force, t_c = rigid.body_loads(rs, x_j, pen.dem_force, pen.dem_torque, cfg.n_bodies)
            loads = loads.add(contact_force, t_c)
            rates = rates.add_acc_rows(cfg, (0, cfg.n_sph), pen.sph_force / state.mass[:, None], phases=SOLID_PHASES)
            rates = add_contact_work(cfg, rates, pen, state)
        return rates.replace(rigid=loads).share(rigid_contact_force=contact_force, rigid_fluid_force=fluid_force)

    return stage


def add_contact_work(cfg, rates, contact, state):
    """Eq. 23 on the solid rows of ``contact`` (a ``dem.PenaltyContacts``): the frictional heating
    Σ f_t v_t [N] (W/m) per unit mass, and the power delivered to the solid — the reaction's work at
    the solid particle's velocity plus that heat (``SolidRates.work_rate``, the target's balance)."""
    s0, s1 = cfg.solid_range
    sr = rates.solid
    m = state.mass[s0:s1]
    heat = contact.sph_friction_power[s0:s1] / m
    power = jnp.sum(contact.sph_force[s0:s1] * state.velocity[s0:s1], axis=1) / m + heat
    return rates.replace(solid=sr._replace(friction_heat_rate=sr.friction_heat_rate + heat,
                                           work_rate=sr.work_rate + power))
