"""SPH-to-points: for a point set (DEM disk centres) the SPH particles within 2h_c + skin. jax-md has
no cross list, so the points query a jax-md cell list of the SPH positions with their cells and
their 3^d neighbours (:mod:`.cells`)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ..kernels import SUPPORT
from .capacity import GROWTH, POINT_HEADROOM
from .cells import _CellSearch, _allocate_cells, _build, _cell_occupancy, _cell_search, _max_candidates
from .lists import POINT_CELLS, POINT_ROWS, PointNeighbors, _flag
from .stale import _across_members


def _point_search(cfg) -> _CellSearch:
    if cfg.h_c is None:
        raise ValueError("h_c: the SPH-to-points search needs a coupling smoothing length h_c > 0")
    return _cell_search(tuple(float(b) for b in cfg.box), SUPPORT * float(cfg.h_c), cfg.verlet_skin)


def allocate_points(cfg, sph_position, points, capacity: int | None = None, headroom: float = POINT_HEADROOM,
                    cell_capacity: int | None = None) -> PointNeighbors:
    """Host-side build of the SPH-to-points list; default Kc = ``cfg.point_capacity`` or
    ``ceil(headroom × occupancy) + 2``."""
    search = _point_search(cfg)
    sph_position = jnp.asarray(sph_position)
    points = jnp.asarray(points, sph_position.dtype)
    cells = _allocate_cells(search, sph_position, cell_capacity)
    _, count = _build(search, cells, sph_position, points, _max_candidates(cfg, cells))
    occ = int(jnp.max(count)) if points.shape[0] else 0
    if capacity is None:
        capacity = cfg.point_capacity or int(math.ceil(headroom * occ)) + 2
    capacity = max(int(capacity), occ, 1)
    idx, _ = _build(search, cells, sph_position, points, capacity)
    return PointNeighbors(idx, cells, sph_position, points, _flag(cells.did_buffer_overflow, POINT_CELLS))


def _point_needs(cfg, cell_capacity: int, sph_position, points) -> tuple:
    """What the SPH-to-points list needs at (sph_position, points) (host side): ``(rows, cells)``,
    the largest SPH neighbour count of a point and the largest SPH particle count of a cell."""
    search = _point_search(cfg)
    sph, pts = jnp.asarray(sph_position), jnp.asarray(points)
    cell_occ = _cell_occupancy(search, sph)
    cells = _allocate_cells(search, sph, max(cell_capacity, cell_occ))
    _, count = _build(search, cells, sph, pts, _max_candidates(cfg, cells))
    return int(jnp.max(count)), cell_occ


def reallocate_points(cfg, nbrs: PointNeighbors, sph_position, points, seen, growth: float = GROWTH) -> PointNeighbors:
    """After an overflow: a fresh SPH-to-points list at (sph_position, points) whose row and cell
    capacities cover every (sph_position, points) configuration in ``seen`` with ``growth``
    headroom and strictly exceed the ones that overflowed."""
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for sph, pts in seen:
        rows, cell_occ = _point_needs(cfg, nbrs.cells.cell_capacity, sph, pts)
        need_k = max(need_k, rows)
        need_cell = max(need_cell, cell_occ)
    return allocate_points(cfg, sph_position, points, int(math.ceil(growth * need_k)),
                           cell_capacity=int(math.ceil(growth * need_cell)))


def update_points(cfg, sph_position, points, nbrs: PointNeighbors, axis_name=None) -> PointNeighbors:
    """Jit-safe: rebuild (cell list and query, fixed capacities) when any SPH particle or
    point moved more than skin/2 since the last build; otherwise keep the list."""
    search = _point_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(sph_position, nbrs.cells)
        idx, count = _build(search, cells, sph_position, points, capacity)
        overflow = (nbrs.overflow | _flag(cells.did_buffer_overflow, POINT_CELLS)
                    | _flag(jnp.any(count > capacity), POINT_ROWS))
        return PointNeighbors(idx, cells, sph_position, points, overflow)

    moved2 = jnp.maximum(jnp.max(jnp.sum((sph_position - nbrs.ref_sph) ** 2, axis=1)),
                         jnp.max(jnp.sum((points - nbrs.ref_points) ** 2, axis=1), initial=0.0))
    moved2 = _across_members(moved2, axis_name)
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)
