"""The SPH–SPH list: one entry point per operation, the builder chosen by ``cfg.sph_search``
(:mod:`.strips` or :mod:`.jax_md_sph`); both carry the phase-group sub-lists (:mod:`.groups`)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .capacity import GROWTH, SPH_HEADROOM
from .cells import _self_list_need_at
from .groups import group_needs, grown_capacities, pair_groups, with_groups
from .jax_md_sph import _allocate_sph_jax_md, _reallocate_sph_jax_md, _sph_search, _update_sph_jax_md
from .lists import SPH_GROUP_ROWS, SphNeighbors
from .strips import _allocate_sph_strips, _build_sph, _reallocate_sph_strips, _sph_candidates, _sph_grid, \
    _update_sph_strips


def allocate_sph(cfg, position, capacity: int | None = None, headroom: float = SPH_HEADROOM,
                 cell_capacity: int | None = None, group_capacity: dict | None = None,
                 group_rows: dict | None = None) -> SphNeighbors:
    """Build the SPH–SPH list on the host.

    capacity: K; default ``cfg.nbr_capacity`` or ``ceil(headroom × current occupancy) + 2`` rounded
    up to a multiple of ``K_MULTIPLE``. cell_capacity: candidate slots per particle
    (:class:`StripCells`) or particles per cell of jax-md's cell list; default a headroom over the
    current maximum. group_capacity: name -> K_g of the phase-group sub-lists (:mod:`.groups`);
    default the same headroom rule as K over each group's current occupancy; each is raised to
    the current need; group_rows: name -> M_g, the rows each sub-list holds (default
    :func:`.groups.default_row_capacity`). Changing any recompiles the scene."""
    fn = _allocate_sph_jax_md if cfg.sph_search == "jax_md" else _allocate_sph_strips
    return with_groups(cfg, fn(cfg, jnp.asarray(position), capacity, headroom, cell_capacity), group_capacity,
                       headroom, group_rows)


def _all_pairs(cfg, position):
    """A list holding every SPH–SPH pair at ``position`` (host side; wall rows as the builder
    keeps them)."""
    pos = jnp.asarray(position)
    if cfg.sph_search == "jax_md":
        return _self_list_need_at(cfg, _sph_search(cfg), 1, pos)[2]
    grid = _sph_grid(cfg)
    cand = max(_sph_candidates(grid, pos), 1)
    return _build_sph(grid, pos, cand, cand)[0]


def group_needs_at(cfg, position) -> dict:
    """name -> (the largest group-neighbour count of a row, the rows with any) of each phase group
    at ``position`` (host side; empty without groups)."""
    return group_needs(cfg, _all_pairs(cfg, position)) if pair_groups(cfg) else {}


def reallocate_sph(cfg, nbrs: SphNeighbors, position, seen_positions, growth: float = GROWTH) -> SphNeighbors:
    """After an overflow: a fresh list at ``position`` whose neighbour and cell capacities cover
    every configuration in ``seen_positions`` (e.g. the chunk's start and its overflowed end) with
    ``growth`` headroom, and strictly exceed the capacities that overflowed; a phase group's K_g
    and M_g grow where a configuration seen needs more (:func:`.groups.grown_capacities`)."""
    seen_positions = list(seen_positions)
    code = int(np.bitwise_or.reduce(np.asarray(nbrs.overflow, np.int64).ravel(), initial=0))
    if code & ~SPH_GROUP_ROWS:
        fn = _reallocate_sph_jax_md if cfg.sph_search == "jax_md" else _reallocate_sph_strips
        new = fn(cfg, nbrs, position, seen_positions, growth)
    else:  # only a sub-list ran out: K and the cell capacity stay
        fn = _allocate_sph_jax_md if cfg.sph_search == "jax_md" else _allocate_sph_strips
        new = fn(cfg, jnp.asarray(position), nbrs.idx.shape[1], SPH_HEADROOM, nbrs.cells.cell_capacity)
    if not pair_groups(cfg):
        return new
    caps, row_caps = grown_capacities(nbrs, [group_needs_at(cfg, p) for p in seen_positions], growth)
    return with_groups(cfg, new, caps, row_caps=row_caps)


def update_sph(cfg, position, nbrs: SphNeighbors, axis_name=None) -> SphNeighbors:
    """Jit-safe Verlet update: rebuild at fixed capacities only when a pair within 2h could be
    missing: some particle moved more than skin/2 since the last build, and the relative moves of
    nearby particles are not bounded by the skin either (:func:`_sph_list_stale`). The phase-group
    sub-lists are rebuilt from the new list in the same branch."""
    fn = _update_sph_jax_md if cfg.sph_search == "jax_md" else _update_sph_strips
    return fn(cfg, position, nbrs, axis_name)
