"""Stages that act on whole phases after the pair and contact loads: ``newton_euler`` (the
bodies' force and torque -> accelerations), ``gravity`` (on the free SPH phases and the bodies)
and ``supports`` (supported rows keep their prescribed velocity, whatever force acts on them)."""
from __future__ import annotations

from .. import dem
from .common import BodyLoads

GRAVITY_PHASES = ("fluid", "solid")  # walls and supports are held, rigid particles move with their body


def newton_euler_active(cfg) -> bool:
    return cfg.physics.dem is not None or cfg.physics.rigid is not None


def make_newton_euler(cfg):
    def stage(params, state, nbrs, rates):
        out = {}
        if cfg.physics.dem is not None:
            mass, inertia = dem.body_mass(params.dem, state.dem)  # from params.dem.density when set
            out["dem"] = _accelerations(rates.dem, mass, inertia)
        if cfg.physics.rigid is not None:
            rs = state.rigid
            out["rigid"] = _accelerations(rates.rigid, rs.mass, rs.inertia)
        return rates.replace(**out)

    return stage


def _accelerations(loads: BodyLoads, mass, inertia) -> BodyLoads:
    return BodyLoads(loads.force, loads.torque, loads.force / mass[:, None], loads.torque / inertia)


def gravity_active(cfg) -> bool:
    return bool(cfg.physics.gravity)


def make_gravity(cfg):
    sph_phases = tuple(p for p in GRAVITY_PHASES if p in cfg.phases and p in _phases_with_rates(cfg))

    def stage(params, state, nbrs, rates):
        g = params.gravity
        for p in sph_phases:
            rates = rates.add_acc(p, g)
        out = {}
        if "solid" in sph_phases:  # gravity's work on the free solid rows: part of the target's W (work_rate)
            a, b = cfg.phases["solid"]
            sr = rates.solid
            out["solid"] = sr._replace(work_rate=sr.work_rate.at[:b - a].add(state.velocity[a:b] @ g))
        for name in ("dem", "rigid"):
            loads = getattr(rates, name)
            if loads is not None:
                out[name] = BodyLoads(loads.force, loads.torque, loads.acceleration + g, loads.angular_acceleration)
        return rates.replace(**out)

    return stage


def _phases_with_rates(cfg):
    """The phases whose accelerations a stage computes (gravity is added to those only)."""
    out = []
    if cfg.physics.fluid is not None and cfg.n_fluid:
        out.append("fluid")
    if cfg.physics.solid is not None:
        out.append("solid")
    return out


def supports_active(cfg) -> bool:
    return cfg.n_support > 0


def make_supports(cfg):
    def stage(params, state, nbrs, rates):
        # a phase without an entry gets zero acceleration on assembly
        return rates.replace(acc={p: a for p, a in rates.acc.items() if p != "support"})

    return stage
