"""Neighbour searches — the only module that imports ``jax_md.partition``.

Two searches, both on jax-md cell lists:

* **SPH–SPH** at radius 2h + skin: a Dense list ``idx [N, K]`` (padded with N)
  from a jax-md cell list of cell size >= 2h + skin. It is rebuilt inside the
  compiled step only when some particle has moved more than skin/2 since the
  last build (Verlet skin).
* **SPH-to-points** at radius 2h_c + skin: for a point set (DEM particle
  centres, later issues) the SPH particles within reach, ``idx [M, Kc]``
  (padded with N). jax-md has no cross list, so we query a jax-md cell list of
  the SPH positions (cell size >= 2h_c + skin) with the points' cells and
  their 3^d neighbours.

Overflow (more neighbours than the capacity K, or a full cell) never drops a
pair silently: it sets a flag that the host checks once per scan chunk
(:func:`overflowed`), and the driver recomputes the chunk with more capacity.

Layout choice (measured on a 2-core CPU, see docs/design.md §4): Dense [N, K]
with every scalar field gathered into its own [N, K] array. The gathers live
in the terms' helpers, so a Sparse layout could be swapped in here alone.
"""
from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition

from .kernels import SUPPORT

# ---- shared cell-list query ---------------------------------------------------------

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
    fns = partition.cell_list(box_np, cutoff)
    return _CellSearch(fns, tuple(int(c) for c in cells_per_side),
                       tuple(float(c) for c in box_np / cells_per_side), cutoff, skin)


def _candidates(search: _CellSearch, cells, points):
    """SPH ids in the 3^d cells around each point: [M, 3^d × cell capacity] (empty slots = N)."""
    m, dim = points.shape
    cps = jnp.asarray(search.cells_per_side, jnp.int32)
    ids = cells.id_buffer.reshape(-1, cells.cell_capacity)  # [cells, cap]; row = jax-md's cell hash
    hash_mult = jnp.asarray([int(np.prod(search.cells_per_side[:d])) for d in range(dim)], jnp.int32)
    own = jnp.floor(points / jnp.asarray(search.cell_size, points.dtype)).astype(jnp.int32)
    offsets = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=dim)), jnp.int32)
    # jax-md's cell list wraps (mod) at the box edge; wrapped candidates are far and pruned below.
    neighbour_cells = jnp.mod(own[:, None, :] + offsets[None], cps)
    hashes = jnp.sum(neighbour_cells * hash_mult, axis=-1)
    return ids[hashes].reshape(m, -1)


def _prune(sph_position, points, cand, cutoff, capacity, exclude_self=False):
    """Keep candidates closer than ``cutoff``, compacted into ``capacity`` slots (pad = N).
    Returns (idx [M, capacity], count [M]); count > capacity means overflow."""
    n, dim = sph_position.shape
    m = points.shape[0]
    pos_pad = jnp.concatenate([sph_position, jnp.full((1, dim), 1e6, sph_position.dtype)])
    r2 = sum((points[:, d:d + 1] - pos_pad[cand, d]) ** 2 for d in range(dim))
    mask = (r2 < cutoff * cutoff) & (cand < n)
    if exclude_self:
        mask = mask & (cand != jnp.arange(m, dtype=cand.dtype)[:, None])
    count = jnp.sum(mask, axis=1)
    slot = jnp.where(mask, jnp.cumsum(mask, axis=1) - 1, capacity)
    out = jnp.full((m, capacity + 1), n, jnp.int32)
    out = out.at[jnp.arange(m)[:, None], jnp.minimum(slot, capacity)].set(cand.astype(jnp.int32))
    return out[:, :capacity], count


# ---- SPH–SPH ------------------------------------------------------------------

class SphNeighbors(NamedTuple):
    """SPH–SPH Dense list at radius 2h + skin.

    idx        [N, K] int32 neighbour ids (self excluded), padded with N
    cells      jax-md CellList of the positions at the last build
    reference  [N, d] positions at the last build (Verlet criterion)
    overflow   []     bool: some row or cell ran out of capacity since allocation
    rebuilds   []     int32: how many times the list was rebuilt since allocation
    """

    idx: jnp.ndarray
    cells: object
    reference: jnp.ndarray
    overflow: jnp.ndarray
    rebuilds: jnp.ndarray


def _sph_search(cfg) -> _CellSearch:
    return _cell_search(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin)


def occupancy(idx) -> int:
    """Largest number of real neighbours in any row of an SPH–SPH list (host side)."""
    return int(jnp.max(jnp.sum(idx < idx.shape[0], axis=1)))


def allocate_sph(cfg, position, capacity: int | None = None, headroom: float = 1.1) -> SphNeighbors:
    """Build the SPH–SPH list on the host.

    capacity: K; default ``cfg.nbr_capacity`` or ``ceil(headroom × current occupancy) + 2``.
    Changing K recompiles the scene.
    """
    search = _sph_search(cfg)
    position = jnp.asarray(position)
    cells = search.cell_fns.allocate(position)
    cand = _candidates(search, cells, position)
    _, count = _prune(position, position, cand, search.cutoff, cand.shape[1], exclude_self=True)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = cfg.nbr_capacity or int(math.ceil(headroom * occ)) + 2
    capacity = max(int(capacity), occ, 1)
    idx, _ = _prune(position, position, cand, search.cutoff, capacity, exclude_self=True)
    return SphNeighbors(idx, cells, position, jnp.asarray(cells.did_buffer_overflow), jnp.zeros((), jnp.int32))


def update_sph(cfg, position, nbrs: SphNeighbors) -> SphNeighbors:
    """Jit-safe Verlet update: rebuild at fixed capacities only when some particle has moved
    more than skin/2 since the last build (then no pair within 2h can be missing)."""
    search = _sph_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(position, nbrs.cells)
        idx, count = _prune(position, position, _candidates(search, cells, position), search.cutoff, capacity,
                            exclude_self=True)
        overflow = nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity)
        return SphNeighbors(idx, cells, position, overflow, nbrs.rebuilds + 1)

    moved2 = jnp.max(jnp.sum((position - nbrs.reference) ** 2, axis=1))
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)


def overflowed(nbrs) -> jnp.ndarray:
    """True if a list (or its cell list) ran out of capacity since allocation."""
    return nbrs.overflow


# ---- SPH-to-points ----------------------------------------------------------------

class PointNeighbors(NamedTuple):
    """SPH particles within 2h_c + skin of each point.

    idx            [M, Kc] int32 SPH indices, padded with N
    cells          jax-md CellList of the SPH positions (cell size >= 2h_c + skin)
    ref_sph        [N, d]  SPH positions at the last build
    ref_points     [M, d]  point positions at the last build
    overflow       []      bool, a row or a cell ran out of capacity since allocation
    """

    idx: jnp.ndarray
    cells: object
    ref_sph: jnp.ndarray
    ref_points: jnp.ndarray
    overflow: jnp.ndarray


def _point_search(cfg) -> _CellSearch:
    if cfg.h_c is None:
        raise ValueError("h_c: the SPH-to-points search needs a coupling smoothing length h_c > 0")
    return _cell_search(tuple(float(b) for b in cfg.box), SUPPORT * float(cfg.h_c), cfg.verlet_skin)


def allocate_points(cfg, sph_position, points, capacity: int | None = None, headroom: float = 1.2) -> PointNeighbors:
    """Host-side build of the SPH-to-points list; default Kc = ``cfg.point_capacity`` or
    ``ceil(headroom × occupancy) + 2``."""
    search = _point_search(cfg)
    sph_position = jnp.asarray(sph_position)
    points = jnp.asarray(points, sph_position.dtype)
    cells = search.cell_fns.allocate(sph_position)
    cand = _candidates(search, cells, points)
    _, count = _prune(sph_position, points, cand, search.cutoff, cand.shape[1])
    occ = int(jnp.max(count)) if points.shape[0] else 0
    if capacity is None:
        capacity = cfg.point_capacity or int(math.ceil(headroom * occ)) + 2
    capacity = max(int(capacity), occ, 1)
    idx, _ = _prune(sph_position, points, cand, search.cutoff, capacity)
    return PointNeighbors(idx, cells, sph_position, points, jnp.asarray(cells.did_buffer_overflow))


def update_points(cfg, sph_position, points, nbrs: PointNeighbors) -> PointNeighbors:
    """Jit-safe: rebuild (cell list and query, fixed capacities) when any SPH particle or
    point moved more than skin/2 since the last build; otherwise keep the list."""
    search = _point_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(sph_position, nbrs.cells)
        idx, count = _prune(sph_position, points, _candidates(search, cells, points), search.cutoff, capacity)
        overflow = nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity)
        return PointNeighbors(idx, cells, sph_position, points, overflow)

    moved2 = jnp.maximum(jnp.max(jnp.sum((sph_position - nbrs.ref_sph) ** 2, axis=1)),
                         jnp.max(jnp.sum((points - nbrs.ref_points) ** 2, axis=1), initial=0.0))
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)
