"""The alternative SPH–SPH builder on jax-md's cell list (``cfg.sph_search = "jax_md"``, the design's
original one): cells of side >= 2h + skin, 3^d × cell capacity candidates per particle."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ..kernels import SUPPORT
from .capacity import GROWTH, SPH_HEADROOM, _round_up
from .cells import (_CellSearch, _allocate_cells, _build, _cell_search, _max_candidates, _self_list_need_at,
                    _self_list_needs)
from .groups import rebuild_groups
from .lists import SPH_CELLS, SPH_ROWS, SPH_WALL_ROWS, SphNeighbors, _flag
from .stale import _sph_list_stale
from .strips import _wall_need, _wall_range, _wall_overflow, _walls_moving_only, _walls_moving_only_jit


def _sph_search(cfg) -> _CellSearch:
    return _cell_search(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin)


def _allocate_sph_jax_md(cfg, position, capacity=None, headroom=SPH_HEADROOM, cell_capacity=None) -> SphNeighbors:
    search = _sph_search(cfg)
    cells = _allocate_cells(search, position, cell_capacity)
    idx_all, count = _build(search, cells, position, position, _max_candidates(cfg, cells), exclude_self=True)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = cfg.nbr_capacity or _round_up(int(math.ceil(headroom * occ)) + 2)
    capacity = max(int(capacity), occ, _wall_need(cfg, idx_all), 1)
    idx, _ = _build(search, cells, position, position, capacity, exclude_self=True)
    idx, _ = _walls_moving_only_jit(cfg, idx)
    return SphNeighbors(idx, cells, position, _flag(cells.did_buffer_overflow, SPH_CELLS), jnp.zeros((), jnp.int32))


def _reallocate_sph_jax_md(cfg, nbrs, position, seen_positions, growth=GROWTH) -> SphNeighbors:
    search = _sph_search(cfg)
    need_k, need_cell = _self_list_needs(cfg, search, nbrs, seen_positions)
    for pos in seen_positions:  # the wall rows' need (see wall_capacity)
        pos = jnp.asarray(pos)
        cells = _allocate_cells(search, pos, need_cell)
        need_k = max(need_k, _wall_need(cfg, _build(search, cells, pos, pos, _max_candidates(cfg, cells),
                                                     exclude_self=True)[0]))
    return _allocate_sph_jax_md(cfg, position, _round_up(int(math.ceil(growth * need_k))),
                                cell_capacity=int(math.ceil(growth * need_cell)))


def _jax_md_needs(cfg, cell_capacity: int, position) -> tuple:
    """What the jax-md SPH–SPH list needs at ``position`` (host side): ``(rows, wall_rows, cells)``,
    the largest neighbour count of a row, of a wall row (non-wall neighbours; 0 without walls), and
    the largest particle count of a cell."""
    rows, cell_occ, idx_all = _self_list_need_at(cfg, _sph_search(cfg), cell_capacity, position)
    _, wall_count = _walls_moving_only_jit(cfg, idx_all)
    wall_rows = int(jnp.max(wall_count)) if wall_count is not None and wall_count.shape[0] else 0
    return rows, wall_rows, cell_occ


def _update_sph_jax_md(cfg, position, nbrs, axis_name=None) -> SphNeighbors:
    search = _sph_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(position, nbrs.cells)
        idx, count = _build(search, cells, position, position, capacity, exclude_self=True)
        idx, wall_count = _walls_moving_only(cfg, idx)
        overflow = (nbrs.overflow | _flag(cells.did_buffer_overflow, SPH_CELLS)
                    | _flag(jnp.any(count > capacity), SPH_ROWS)
                    | _flag(_wall_overflow(cfg, wall_count, capacity), SPH_WALL_ROWS))
        groups, group_over = rebuild_groups(cfg, idx, nbrs.groups)
        return SphNeighbors(idx, cells, position, overflow | group_over, nbrs.rebuilds + 1, groups)

    # one radius for every pair: the wall pairs' skin is the one skin
    stale = _sph_list_stale(cfg, position, nbrs.reference, axis_name, static=_wall_range(cfg),
                            wall_skin=cfg.verlet_skin)
    return jax.lax.cond(stale, rebuild, lambda _: nbrs, None)
