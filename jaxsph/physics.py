"""Assemble the right-hand side of a scene from only the stages it declares.

``make_rhs(cfg)`` runs in plain Python at trace time: a stage whose sub-model is ``None``/off in
``cfg.physics`` is never traced, so it never reaches the compiled program (no ``lax.cond`` on
config flags, no multiply-by-zero). The stages run in the order of :data:`STAGES`, each under
``jax.named_call`` with its name (a profile attributes time to them), and pass their rates on
keyed by phase name (``stages.StageRates``); :func:`make_rhs` returns them as the step's
``Rates`` (SPH arrays in phase order).

Every SPH pair loop is a pass of the pair layer (``jaxsph.pairs``: padding, per-field gathers,
one fused reduction per block of 512 rows, the CPU row split); the performance notes are there
and in docs/design.md §4 and §7.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .pairs import map_rows, row_mesh, split_rows  # noqa: F401  (the row split lives in the pair layer)
from .stages import bodies as _bodies
from .stages import coupling as _coupling
from .stages import dem as _dem
from .stages import fluid as _fluid
from .stages import interface as _interface
from .stages import rigid as _rigid
from .stages import solid as _solid
from .stages.common import (FLUID_PHASES, SOLID_PHASES, BodyLoads, DemRates, Rates, RigidRates,  # noqa: F401
                            SolidRates, StageRates, assemble, make_pressure, make_solid_pressure)


class Stage(NamedTuple):
    """One contribution to the right-hand side: ``active(cfg)`` decides at trace time whether the
    scene has it, ``make(cfg)`` returns ``stage(params, state, nbrs, rates) -> rates``."""

    name: str
    active: Callable
    make: Callable


# The order matters where a stage reads what an earlier one left: the fluid's EOS reads the
# porosity; the coupling reads eq. 26's θ from the fluid pass; newton_euler turns the summed body
# loads into accelerations before gravity; supports last (they take whatever load acts on them).
STAGES = (
    Stage("porosity", _coupling.active, _coupling.make_porosity),
    Stage("fluid", _fluid.active, _fluid.make),
    Stage("solid", _solid.active, _solid.make),
    Stage("interface", _interface.active, _interface.make),
    Stage("rigid_loads", _rigid.active, _rigid.make),
    Stage("dem_contacts", _dem.active, _dem.make),
    Stage("penalty_contact", _dem.penalty_active, _dem.make_penalty),
    Stage("coupling", _coupling.active, _coupling.make),
    Stage("newton_euler", _bodies.newton_euler_active, _bodies.make_newton_euler),
    Stage("gravity", _bodies.gravity_active, _bodies.make_gravity),
    Stage("supports", _bodies.supports_active, _bodies.make_supports),
)


def active_stages(cfg) -> tuple:
    """Names of the stages the scene ``cfg`` declares, in evaluation order."""
    return tuple(s.name for s in STAGES if s.active(cfg))


def empty_rates(cfg, state) -> StageRates:
    """The rates before the first stage: no SPH entries; the solid's stress and heat rates at 0."""
    solid_rates = None
    if cfg.physics.solid is not None:
        s0, s1 = cfg.solid_range
        zero = jnp.zeros((s1 - s0,), state.density.dtype)
        solid_rates = SolidRates(jnp.zeros_like(state.solid.stress), zero, zero, zero)
    return StageRates(acc={}, drho={}, solid=solid_rates)


def make_stages(cfg, names=None) -> tuple:
    """``((name, stage), ...)`` of the active stages (or of ``names`` only, in STAGES order), each
    stage wrapped in ``jax.named_call``."""
    chosen = [s for s in STAGES if s.active(cfg) and (names is None or s.name in names)]
    if names is not None:
        unknown = set(names) - {s.name for s in chosen}
        if unknown:
            raise ValueError(f"stages {sorted(unknown)}: not active in scene {cfg.name!r} "
                             f"(active: {active_stages(cfg)})")
    return tuple((s.name, jax.named_call(s.make(cfg), name=s.name)) for s in chosen)


def make_stage_rates(cfg, names=None):
    """``fn(params, state, nbrs) -> StageRates``: the active stages (or only ``names``) run from
    :func:`empty_rates` — what those stages contribute, keyed by phase (tests, profiles)."""
    stages = make_stages(cfg, names)

    def fn(params, state, nbrs):
        rates = empty_rates(cfg, state)
        for _, stage in stages:
            rates = stage(params, state, nbrs, rates)
        return rates

    return fn


def _dem_rates(rates: StageRates, state) -> DemRates:
    d, loads, sh = state.dem, rates.dem, rates.shared
    force = loads.force
    return DemRates(loads.acceleration, loads.angular_acceleration, sh["wall_spring"], sh["pair_spring"],
                    sh.get("coupling_force", jnp.zeros_like(force)), sh.get("disk_porosity", jnp.ones_like(d.radius)),
                    sh.get("disk_fluid_velocity", jnp.zeros_like(force)))


def _rigid_rates(rates: StageRates) -> RigidRates:
    loads, sh = rates.rigid, rates.shared
    return RigidRates(loads.acceleration, loads.angular_acceleration, sh["rigid_contact_force"],
                      sh["rigid_fluid_force"])


def make_rhs(cfg):
    """Return ``rhs(params, state, nbrs) -> Rates`` for everything the scene declares.

    ``state`` carries the positions of the new step and the (predicted) velocities and densities
    at which the rates are evaluated; ``nbrs`` is what :func:`jaxsph.neighbors.allocate` built.
    The stages of :data:`STAGES` that the scene declares run in order (:func:`active_stages`).
    """
    stage_rates = make_stage_rates(cfg)

    def rhs(params, state, nbrs) -> Rates:
        rates = stage_rates(params, state, nbrs)
        if cfg.physics.dem is not None:
            rates = rates.share(dem_rates=_dem_rates(rates, state))
        if cfg.physics.rigid is not None:
            rates = rates.share(rigid_rates=_rigid_rates(rates))
        return assemble(cfg, rates, state)

    if row_mesh() is None:
        return rhs

    # Several CPU devices: the primal splits the pair loops' rows over them (map_rows under
    # split_rows); derivatives are those of the one-device right-hand side, the same numbers,
    # because this JAX cannot transpose the scan inside shard_map (jax.grad through a rollout
    # failed) and a custom JVP keeps reverse mode on the one-device code.
    @jax.custom_jvp
    def rhs_split(params, state, nbrs):
        with split_rows():
            return rhs(params, state, nbrs)

    @rhs_split.defjvp
    def rhs_split_jvp(primals, tangents):
        return jax.jvp(rhs, primals, tangents)

    return rhs_split


def make_interface_rhs(cfg):
    """``rhs(params, state, nbrs) -> (acc_fluid [F, d], density_rate_fluid [F], acc_solid [S, d],
    heat_rate_solid [S])``: what stage ``interface`` alone adds (the fluid–solid pair terms)."""
    fn = make_stage_rates(cfg, ("interface",))
    s0, s1 = cfg.solid_range

    def rhs(params, state, nbrs):
        r = fn(params, state, nbrs)
        acc_s = jnp.concatenate([r.acc[p] for p in SOLID_PHASES if p in cfg.phases])
        return r.acc["fluid"], r.drho["fluid"], acc_s, r.solid.heat_rate

    return rhs
