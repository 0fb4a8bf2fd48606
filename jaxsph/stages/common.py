"""What the stages of the right-hand side share: the rates they accumulate (keyed by phase
name), the rates the step receives, and each phase's pressure."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from ..eos import get_eos

FLUID_PHASES = ("fluid", "wall")
SOLID_PHASES = ("solid", "support")


# ---- the rates the step receives ----------------------------------------------------------

class DemRates(NamedTuple):
    """DEM side of the right-hand side: accelerations, new spring histories and, for output, the
    coupling force and porosity at each disk (zeros / ones without coupling)."""

    acceleration: jnp.ndarray  # [M, 2]
    angular_acceleration: jnp.ndarray  # [M]
    wall_spring: jnp.ndarray
    pair_spring: jnp.ndarray
    coupling_force: jnp.ndarray  # [M, 2]
    porosity: jnp.ndarray  # [M]
    fluid_velocity: jnp.ndarray  # [M, 2]


class SolidRates(NamedTuple):
    """Solid side of the right-hand side, rows of ``cfg.solid_range``."""

    stress_rate: jnp.ndarray  # dτ/dt [S, 4] (eq. 11)
    heat_rate: jnp.ndarray  # artificial-viscosity heating ½ Σ_b m_b Π_ab v_ab·∇_a W_ab [S] (W/kg)
    friction_heat_rate: jnp.ndarray  # eq. 23's tangential work against the slip, Σ f_t v_t / m_a [S] (W/kg)
    # power delivered to the solid from outside it, per unit mass [S] (W/kg): the fluid's (stage
    # interface), the abrasive's (eq. 23) and gravity's forces at the solid particle's velocity, plus
    # the heat the interface's AV and eq. 23's friction leave in it (the first law's W + Q of the target)
    work_rate: jnp.ndarray


class RigidRates(NamedTuple):
    """Rigid bodies (Newton–Euler): accelerations, the eq. 23 and the fluid's force on each body."""

    acceleration: jnp.ndarray  # [B, 2]
    angular_acceleration: jnp.ndarray  # [B]
    contact_force: jnp.ndarray  # [B, 2]
    fluid_force: jnp.ndarray  # [B, 2]


class Rates(NamedTuple):
    acceleration: jnp.ndarray  # SPH [N, d] (rows of rigid particles: 0, their bodies move them)
    density_rate: jnp.ndarray  # SPH [N]
    dem: Optional[DemRates] = None
    solid: Optional[SolidRates] = None
    rigid: Optional[RigidRates] = None


# ---- what the stages accumulate ---------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class BodyLoads:
    """Force [B, 2] and torque [B] on rigid bodies (DEM disks or rigid SPH bodies), summed over
    the stages that act on them, then turned into accelerations (stage ``newton_euler``)."""

    force: jnp.ndarray
    torque: jnp.ndarray
    acceleration: Optional[jnp.ndarray] = None  # [B, 2], set by stage newton_euler
    angular_acceleration: Optional[jnp.ndarray] = None  # [B]

    def add(self, force=None, torque=None) -> "BodyLoads":
        return BodyLoads(self.force if force is None else self.force + force,
                         self.torque if torque is None else self.torque + torque)


@dataclasses.dataclass(frozen=True)
class StageRates:
    """The rates as the stages build them up (a trace-time value; each stage returns a new one).

    acc, drho: SPH acceleration [n_p, d] and density rate [n_p] per phase NAME (a phase with no
    entry has zero rates); solid: :class:`SolidRates` of the solid rows; dem / rigid: the bodies'
    loads and, once ``newton_euler`` ran, their accelerations; shared: values one stage leaves for a
    later one (``porosity`` ε [N] of eq. 5, ``theta`` θ of eq. 26 on the fluid rows, the disks'
    spring histories and coupling outputs)."""

    acc: dict
    drho: dict
    solid: Optional[SolidRates] = None
    dem: Optional[BodyLoads] = None
    rigid: Optional[BodyLoads] = None
    shared: dict = dataclasses.field(default_factory=dict)

    def replace(self, **kw) -> "StageRates":
        return dataclasses.replace(self, **kw)

    def share(self, **values) -> "StageRates":
        return self.replace(shared={**self.shared, **values})

    def _add(self, field: str, phase, value) -> "StageRates":
        """``value`` added to (or, for a phase without an entry, set as) the rate ``field``
        ("acc" or "drho") of ``phase``."""
        rates = dict(getattr(self, field))
        rates[phase] = value if phase not in rates else rates[phase] + value
        return self.replace(**{field: rates})

    def _add_rows(self, field: str, cfg, rows, value, phases=None) -> "StageRates":
        """:meth:`_add` of ``value`` [R, ...] of the SPH rows ``rows`` = (start, stop) to every
        phase inside them (or only to ``phases``); a phase only partly inside gets zeros elsewhere."""
        out = self
        start, _ = rows
        for name, (a, b) in cfg.phases.items():
            if phases is not None and name not in phases:
                continue
            lo, hi = max(a, rows[0]), min(b, rows[1])
            if lo < hi:
                part = value[lo - start:hi - start]
                out = out._add(field, name, part if (lo, hi) == (a, b) else
                               jnp.zeros((b - a,) + value.shape[1:], value.dtype).at[lo - a:hi - a].set(part))
        return out

    def add_acc(self, phase, value) -> "StageRates":
        return self._add("acc", phase, value)

    def add_drho(self, phase, value) -> "StageRates":
        return self._add("drho", phase, value)

    def add_acc_rows(self, cfg, rows, value, phases=None) -> "StageRates":
        """Add ``value`` [R, d] of the SPH rows ``rows`` = (start, stop) to every phase inside
        them (or only to ``phases``); a whole-array value uses rows = (0, N)."""
        return self._add_rows("acc", cfg, rows, value, phases)

    def add_drho_rows(self, cfg, rows, value, phases=None) -> "StageRates":
        """As :meth:`add_acc_rows` for the density rate [R]."""
        return self._add_rows("drho", cfg, rows, value, phases)


# pytrees, so a jitted function may return them (stage profiles, tests)
jax.tree_util.register_dataclass(BodyLoads, data_fields=["force", "torque", "acceleration", "angular_acceleration"],
                                 meta_fields=[])
jax.tree_util.register_dataclass(StageRates, data_fields=["acc", "drho", "solid", "dem", "rigid", "shared"],
                                 meta_fields=[])


def assemble(cfg, rates: StageRates, state) -> Rates:
    """The step's :class:`Rates`: the per-phase SPH rates concatenated in phase order (a phase
    without an entry gets zeros)."""
    acc, drho = [], []
    for name, (a, b) in cfg.phases.items():
        acc.append(rates.acc.get(name, jnp.zeros((b - a, cfg.dim), state.position.dtype)))
        drho.append(rates.drho.get(name, jnp.zeros((b - a,), state.density.dtype)))
    if acc:
        acc = acc[0] if len(acc) == 1 else jnp.concatenate(acc)
        drho = drho[0] if len(drho) == 1 else jnp.concatenate(drho)
    else:
        acc, drho = jnp.zeros_like(state.position), jnp.zeros_like(state.density)
    return Rates(acc, drho, rates.shared.get("dem_rates"), rates.solid, rates.shared.get("rigid_rates"))


# ---- pressures ------------------------------------------------------------------------------

def make_pressure(cfg):
    """``pressure(params, density, porosity=None)``: P [N] of all SPH particles from the EOS at the
    actual density ρ = ρ̄/ε (eq. 4; ε = 1 where no porosity is given). Fluid and wall particles use
    the fluid EOS (the dynamic boundary's dummies are fluid-like)."""
    fm = cfg.physics.fluid
    eos = get_eos(fm.eos)
    f0, f1 = cfg.fluid_range

    def pressure(params, density, porosity=None):
        if porosity is not None:
            density = density / porosity
        if fm.eos == "mie_gruneisen":
            p = eos.pressure(density, 0.0, params.fluid.eos, s3_power=fm.mg_s3_power)
        else:
            p = eos.pressure(density, 0.0, params.fluid.eos)
        if fm.negative_pressure == "clamp":
            # Free-surface treatment: fluid particles carry no tension, P = max(P, 0).
            p = jnp.concatenate([p[:f0], jnp.maximum(p[f0:f1], 0.0), p[f1:]])
        return p

    return pressure


def make_solid_pressure(cfg):
    """``pressure(params, density [S]) -> P [S]`` of the solid rows: linear EOS or eq. 13 with
    e = 0 (the paper gives no energy equation for the solid; see solid.py)."""
    sm = cfg.physics.solid
    eos = get_eos(sm.eos)

    def pressure(params, density):
        return eos.pressure(density, 0.0, params.solid.eos)

    return pressure
