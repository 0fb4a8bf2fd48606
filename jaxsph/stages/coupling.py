"""Stages ``porosity`` (eq. 5, first: the fluid's EOS reads ε) and ``coupling`` (eqs. 24–30: the
hydrodynamic force and drag on each disk, the equal and opposite reaction on the fluid), over the
SPH-to-disk list at 2h_c."""
from __future__ import annotations

import jax.numpy as jnp

from .. import coupling
from ..kernels import get_kernel


def active(cfg) -> bool:
    return cfg.physics.coupling is not None


def make_porosity(cfg):
    kernel = get_kernel(cfg.kernel)

    def stage(params, state, nbrs, rates):
        eps = coupling.fluid_porosity(kernel, cfg.h_c, cfg.n_fluid, state.position, state.dem.position,
                                      state.dem.radius, nbrs.points.idx)
        return rates.share(porosity=eps)

    return stage


def make(cfg):
    kernel = get_kernel(cfg.kernel)
    model = cfg.physics.coupling

    def stage(params, state, nbrs, rates):
        d, fp = state.dem, params.fluid
        theta = rates.shared.get("theta")
        if theta is None:
            theta = jnp.zeros((cfg.n_fluid, cfg.dim), state.position.dtype)
        cf = coupling.particle_forces(model, params.coupling, kernel, cfg.h_c, cfg.n_fluid, fp.eos.rho0, fp.mu,
                                      state.position, state.velocity, state.density, state.mass,
                                      rates.shared["porosity"], theta, d.position, d.velocity, d.radius,
                                      nbrs.points.idx)
        rates = rates.replace(dem=rates.dem.add(cf.force))
        # the reaction acts on the fluid rows only (0 on walls, coupling.CouplingForces)
        rates = rates.add_acc_rows(cfg, (0, cfg.n_sph), cf.reaction, phases=("fluid",))
        return rates.share(coupling_force=cf.force, disk_porosity=cf.porosity, disk_fluid_velocity=cf.fluid_velocity)

    return stage
