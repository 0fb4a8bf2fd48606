"""The SPH–SPH list: one entry point per operation, the builder chosen by ``cfg.sph_search``
(:mod:`.strips` or :mod:`.jax_md_sph`)."""
from __future__ import annotations

import jax.numpy as jnp

from .capacity import GROWTH, SPH_HEADROOM
from .jax_md_sph import _allocate_sph_jax_md, _reallocate_sph_jax_md, _update_sph_jax_md
from .lists import SphNeighbors
from .strips import _allocate_sph_strips, _reallocate_sph_strips, _update_sph_strips


def allocate_sph(cfg, position, capacity: int | None = None, headroom: float = SPH_HEADROOM,
                 cell_capacity: int | None = None) -> SphNeighbors:
    """Build the SPH–SPH list on the host.

    capacity: K; default ``cfg.nbr_capacity`` or ``ceil(headroom × current occupancy) + 2`` rounded
    up to a multiple of ``K_MULTIPLE``. cell_capacity: candidate slots per particle
    (:class:`StripCells`) or particles per cell of jax-md's cell list; default a headroom over the
    current maximum. Changing either recompiles the scene."""
    fn = _allocate_sph_jax_md if cfg.sph_search == "jax_md" else _allocate_sph_strips
    return fn(cfg, jnp.asarray(position), capacity, headroom, cell_capacity)


def reallocate_sph(cfg, nbrs: SphNeighbors, position, seen_positions, growth: float = GROWTH) -> SphNeighbors:
    """After an overflow: a fresh list at ``position`` whose neighbour and cell capacities cover
    every configuration in ``seen_positions`` (e.g. the chunk's start and its overflowed end) with
    ``growth`` headroom, and strictly exceed the capacities that overflowed."""
    fn = _reallocate_sph_jax_md if cfg.sph_search == "jax_md" else _reallocate_sph_strips
    return fn(cfg, nbrs, position, seen_positions, growth)


def update_sph(cfg, position, nbrs: SphNeighbors, axis_name=None) -> SphNeighbors:
    """Jit-safe Verlet update: rebuild at fixed capacities only when a pair within 2h could be
    missing: some particle moved more than skin/2 since the last build, and the relative moves of
    nearby particles are not bounded by the skin either (:func:`_sph_list_stale`)."""
    fn = _update_sph_jax_md if cfg.sph_search == "jax_md" else _update_sph_strips
    return fn(cfg, position, nbrs, axis_name)
