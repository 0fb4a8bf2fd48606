"""Evolving state: a pytree of arrays, SPH particles ordered by phase.

The SPH arrays hold every SPH particle, fluid first then wall (static ranges
in :class:`~jaxsph.config.SceneConfig`); there is no tag array. ``density`` is
the locally averaged density ρ̄ = ε ρ of eq. 4 (ε = 1 until a scene couples
DEM particles), so the equations never change when porosity arrives.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# error bits carried in State.error (decoded by diagnostics.decode_error)
ERR_NAN = 1  # a non-finite position, velocity or density
ERR_ESCAPED = 2  # a particle left the neighbour-search box
# (neighbour-list overflow is carried by the list itself, neighbors.overflowed(nbrs), since the
# driver must see it even when the state is otherwise fine: the chunk is then recomputed.)
ERROR_NAMES = {ERR_NAN: "non-finite value", ERR_ESCAPED: "particle left the box"}


class State(NamedTuple):
    """SPH state. N = cfg.n_sph, d = cfg.dim.

    position      [N, d]  m
    velocity      [N, d]  m/s
    density       [N]     kg/m³, locally averaged ρ̄ (eq. 4)
    mass          [N]     kg (per unit depth in 2D: kg/m)
    acceleration  [N, d]  m/s²   at the current position (leapfrog needs it at step start)
    density_rate  [N]     kg/(m³ s)
    time          []      s
    step          []      int32
    error         []      int32 bit set (ERR_*)
    error_step    []      int32, first step with an error (-1: none)
    error_particle []     int32, the particle that raised it (-1: none)
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    density: jnp.ndarray
    mass: jnp.ndarray
    acceleration: jnp.ndarray
    density_rate: jnp.ndarray
    time: jnp.ndarray
    step: jnp.ndarray
    error: jnp.ndarray
    error_step: jnp.ndarray
    error_particle: jnp.ndarray


def make_state(position, velocity, density, mass, dtype="float32") -> State:
    """State at t = 0 with zero rates (call :func:`jaxsph.integrate.prepare` to evaluate them)."""
    position = jnp.asarray(position, dtype)
    n, d = position.shape
    return State(
        position=position,
        velocity=jnp.broadcast_to(jnp.asarray(velocity, dtype), (n, d)),
        density=jnp.broadcast_to(jnp.asarray(density, dtype), (n,)),
        mass=jnp.broadcast_to(jnp.asarray(mass, dtype), (n,)),
        acceleration=jnp.zeros((n, d), dtype),
        density_rate=jnp.zeros((n,), dtype),
        time=jnp.zeros((), dtype),
        step=jnp.zeros((), jnp.int32),
        error=jnp.zeros((), jnp.int32),
        error_step=jnp.full((), -1, jnp.int32),
        error_particle=jnp.full((), -1, jnp.int32),
    )


def phase(cfg, array, name):
    """Rows of ``array`` that belong to phase ``name`` (static slice)."""
    start, stop = cfg.phases[name]
    return array[start:stop]
