"""DEM–DEM: the disks within ``dem.pair_cutoff`` + skin of each disk, on a jax-md cell list of the disks."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .capacity import DEM_GROWTH, DEM_HEADROOM
from .cells import _CellSearch, _allocate_cells, _build, _cell_search, _max_candidates, _self_list_needs
from .lists import DEM_CELLS, DEM_ROWS, DemNeighbors, _flag
from .stale import _across_members


def _dem_search(cfg) -> _CellSearch:
    return _cell_search(tuple(float(b) for b in cfg.box), float(cfg.physics.dem.pair_cutoff), cfg.dem_skin)


def allocate_dem(cfg, position, capacity: int | None = None, cell_capacity: int | None = None,
                 headroom: float = DEM_HEADROOM) -> DemNeighbors:
    """Host-side build of the DEM–DEM list; default K = ``ceil(headroom × occupancy) + 4``
    (disks gather into contacts as a pile forms: more headroom than for the fluid)."""
    search = _dem_search(cfg)
    position = jnp.asarray(position)
    cells = _allocate_cells(search, position, cell_capacity)
    _, count = _build(search, cells, position, position, _max_candidates(cfg, cells), exclude_self=True)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = int(math.ceil(headroom * occ)) + 4
    capacity = max(int(capacity), occ, 1)
    idx, _ = _build(search, cells, position, position, capacity, exclude_self=True)
    return DemNeighbors(idx, cells, position, _flag(cells.did_buffer_overflow, DEM_CELLS))


def update_dem(cfg, position, nbrs: DemNeighbors, axis_name=None) -> DemNeighbors:
    """Jit-safe Verlet update of the DEM–DEM list (rebuild when a disk moved > skin/2)."""
    search = _dem_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(position, nbrs.cells)
        idx, count = _build(search, cells, position, position, capacity, exclude_self=True)
        overflow = (nbrs.overflow | _flag(cells.did_buffer_overflow, DEM_CELLS)
                    | _flag(jnp.any(count > capacity), DEM_ROWS))
        return DemNeighbors(idx, cells, position, overflow)

    moved2 = _across_members(jnp.max(jnp.sum((position - nbrs.reference) ** 2, axis=1)), axis_name)
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)


def reallocate_dem(cfg, nbrs: DemNeighbors, position, seen_positions, growth: float = DEM_GROWTH) -> DemNeighbors:
    search = _dem_search(cfg)
    need_k, need_cell = _self_list_needs(cfg, search, nbrs, seen_positions)
    return allocate_dem(cfg, position, int(math.ceil(growth * need_k)), int(math.ceil(growth * need_cell)))
