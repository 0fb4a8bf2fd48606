"""Stages ``dem_contacts`` (eqs. 16–22: disk–wall and disk–disk spring-dashpots with the Coulomb
limit, ``dem.contact_forces``) and ``penalty_contact`` (eq. 23 between the disks and the solid
SPH particles, free and supported, equal and opposite, ``dem.penalty_contacts``)."""
from __future__ import annotations

from .. import dem
from .common import SOLID_PHASES, BodyLoads
from .rigid import add_contact_work


def active(cfg) -> bool:
    return cfg.physics.dem is not None


def make(cfg):
    def stage(params, state, nbrs, rates):
        d = state.dem
        pair_idx = nbrs.dem.idx if cfg.dem_pair_contacts else None
        contact = dem.contact_forces(cfg, params, d, d.velocity, d.omega, pair_idx)
        return rates.replace(dem=BodyLoads(contact.force, contact.torque)).share(
            wall_spring=contact.wall_spring, pair_spring=contact.pair_spring)

    return stage


def penalty_active(cfg) -> bool:
    return cfg.physics.dem is not None and cfg.dem_solid_contact


def make_penalty(cfg):
    dm = cfg.physics.dem

    def stage(params, state, nbrs, rates):
        d = state.dem
        pen = dem.penalty_contacts(params.dt, params.dem.penetration, cfg.dx, d.position, d.velocity, d.omega,
                                   d.radius, state.position, state.velocity, state.mass, nbrs.points.idx,
                                   solid_range=cfg.solid_range,
                                   friction=params.dem.friction if dm.solid_friction_cap else None,
                                   contact_point=dm.solid_contact_point)
        rates = rates.replace(dem=rates.dem.add(pen.dem_force, pen.dem_torque))
        rates = rates.add_acc_rows(cfg, (0, cfg.n_sph), pen.sph_force / state.mass[:, None], phases=SOLID_PHASES)
        return add_contact_work(cfg, rates, pen, state)

    return stage
