"""The jax-md cell-list query shared by the SPH-to-points, DEM–DEM (and the alternative jax-md SPH–SPH)
searches — the only importer of ``jax_md.partition`` (lazily: see :func:`_cell_search`).

The query: the ids in the 3^d cells around each point (a jax-md cell list of the searched
positions, cell size >= cutoff), pruned by distance and compacted into a fixed row capacity.
"""
from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .compact import _compact


class _CellSearch(NamedTuple):
    """Static description of one cell-list search (hashable, cached per scene)."""

    cell_fns: object  # jax-md CellListFns
    cells_per_side: tuple
    cell_size: tuple
    cutoff: float  # pair radius incl. skin [m]
    skin: float


@functools.lru_cache(maxsize=64)
def _cell_search(box: tuple, radius: float, skin: float) -> _CellSearch:
    cutoff = radius + skin
    box_np = np.asarray(box, dtype=np.float64)
    cells_per_side = np.floor(box_np / cutoff).astype(int)
    if np.any(cells_per_side < 3):
        raise ValueError(f"box = {box}: must be >= 3 x the search cutoff {cutoff} per side")
    # imported here, not at the top: importing jax_md starts JAX's backends, and the CLI sets the
    # number of CPU devices (XLA_FLAGS) after ``import jaxsph`` but before JAX starts
    from jax_md import partition

    fns = partition.cell_list(box_np, cutoff)
    return _CellSearch(fns, tuple(int(c) for c in cells_per_side),
                       tuple(float(c) for c in box_np / cells_per_side), cutoff, skin)


def _cell_hash(search: _CellSearch, points, offsets=None):
    """jax-md's flat cell index of each point's cell [M] (or of its cells shifted by ``offsets``
    [S, d] -> [M, S]); the grid wraps (mod) at the box edge, as jax-md's does."""
    dim = points.shape[1]
    cps = jnp.asarray(search.cells_per_side, jnp.int32)
    hash_mult = jnp.asarray([int(np.prod(search.cells_per_side[:d])) for d in range(dim)], jnp.int32)
    own = jnp.floor(points / jnp.asarray(search.cell_size, points.dtype)).astype(jnp.int32)
    if offsets is not None:
        own = own[:, None, :] + offsets[None]
    return jnp.sum(jnp.mod(own, cps) * hash_mult, axis=-1)


def _candidates(search: _CellSearch, cells, points):
    """SPH ids in the 3^d cells around each point: [M, 3^d × cell capacity] (empty slots = N).
    Candidates wrapped across the box edge are far and get pruned by distance."""
    m, dim = points.shape
    ids = cells.id_buffer.reshape(-1, cells.cell_capacity)  # [cells, cap]; row = jax-md's cell hash
    offsets = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=dim)), jnp.int32)
    return ids[_cell_hash(search, points, offsets)].reshape(m, -1)

def _prune(sph_position, points, cand, cutoff, capacity, self_ids=None):
    """Keep candidates closer than ``cutoff``, compacted into ``capacity`` slots (pad = N).
    ``self_ids`` [M]: the SPH id of each point, excluded from its own row.
    Returns (idx [M, capacity], count [M]); count > capacity means overflow."""
    n, dim = sph_position.shape
    # Element gathers of each coordinate measured faster than row gathers of the cell
    # list's position buffer (9.2 vs 11.3 ms at 24k particles, 2-core CPU).
    pos_pad = jnp.concatenate([sph_position, jnp.full((1, dim), 1e6, sph_position.dtype)])
    r2 = sum((points[:, d:d + 1] - pos_pad[cand, d]) ** 2 for d in range(dim))
    mask = (r2 < cutoff * cutoff) & (cand < n)
    if self_ids is not None:
        mask = mask & (cand != self_ids[:, None])
    return _compact(mask, cand, capacity, n)


@functools.partial(jax.jit, static_argnames=("search", "capacity", "exclude_self"))
def _build(search: _CellSearch, cells, sph_position, points, capacity, exclude_self=False):
    """(idx [M, capacity], count [M]) for every point. One pass over all rows: unlike the pair
    loops, row blocks measured slower here (8.0 ms unblocked vs 10.2 ms in blocks of 4096)."""
    own = jnp.arange(points.shape[0], dtype=jnp.int32) if exclude_self else None
    return _prune(sph_position, points, _candidates(search, cells, points), search.cutoff, capacity, own)


def _max_candidates(cfg, cells) -> int:
    return 3 ** cfg.dim * cells.cell_capacity

def _cell_occupancy(search: _CellSearch, position) -> int:
    """Largest number of particles in one cell of ``search``'s grid (host side)."""
    hashes = np.asarray(_cell_hash(search, jnp.asarray(position)))
    return int(np.bincount(hashes).max()) if len(hashes) else 0


def _allocate_cells(search: _CellSearch, position, cell_capacity: int | None):
    cells = search.cell_fns.allocate(position)
    if cell_capacity is not None and cell_capacity != cells.cell_capacity:
        cells = search.cell_fns.allocate(position, extra_capacity=int(cell_capacity) - cells.cell_capacity)
    return cells


def _self_list_need_at(cfg, search: _CellSearch, cell_capacity: int, position) -> tuple:
    """What a self-list on jax-md's cell list needs at ``position`` (host side): ``(rows, cells,
    idx_all)``, the largest neighbour count of a row, the largest particle count of a cell, and the
    list of every pair (``[M, 3^d × cell capacity]``, cells of at least ``cell_capacity``)."""
    pos = jnp.asarray(position)
    cell_occ = _cell_occupancy(search, pos)
    cells = _allocate_cells(search, pos, max(cell_capacity, cell_occ))
    idx_all, count = _build(search, cells, pos, pos, _max_candidates(cfg, cells), exclude_self=True)
    return int(jnp.max(count)), cell_occ, idx_all


def _self_list_needs(cfg, search: _CellSearch, nbrs, seen_positions) -> tuple:
    """(K, cell capacity) a self-list on jax-md's cell list needs for every configuration in
    ``seen_positions``, at least one more than ``nbrs`` has (host side; reallocation after overflow)."""
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for pos in seen_positions:
        rows, cell_occ, _ = _self_list_need_at(cfg, search, nbrs.cells.cell_capacity, pos)
        need_k = max(need_k, rows)
        need_cell = max(need_cell, cell_occ)
    return need_k, need_cell
