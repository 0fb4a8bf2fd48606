"""Neighbour searches — the only module that imports ``jax_md.partition``.

Two searches, both on jax-md cell lists:

* **SPH–SPH** at radius 2h + skin: a jax-md Dense neighbour list ``idx [N, K]``
  (padded with N). It is rebuilt inside the compiled step only when some
  particle has moved more than skin/2 since the last build (Verlet skin).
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
from jax_md import partition, space

from .kernels import SUPPORT

NeighborList = partition.NeighborList


# ---- SPH–SPH ------------------------------------------------------------------

@functools.lru_cache(maxsize=64)
def _sph_list_fns(box: tuple, cutoff: float, skin: float, dim: int):
    displacement, _ = space.free()
    return partition.neighbor_list(
        displacement, np.asarray(box, dtype=np.float64), cutoff, dr_threshold=skin,
        capacity_multiplier=1.0, format=partition.Dense, mask_self=True)


def _sph_fns(cfg):
    return _sph_list_fns(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin, cfg.dim)


def occupancy(idx) -> int:
    """Largest number of real neighbours of any row of a padded ``[rows, K]`` list (host side)."""
    n = idx.shape[0] if idx.ndim == 2 else None
    return int(jnp.max(jnp.sum(idx < _pad_value(idx), axis=1)))


def _pad_value(idx):
    # jax-md pads SPH–SPH rows with N = number of rows; point rows are padded with N too but
    # have M rows: callers of occupancy on point lists pass the pad explicitly via count arrays.
    return idx.shape[0]


def allocate_sph(cfg, position, capacity: int | None = None, headroom: float = 1.1) -> NeighborList:
    """Build the SPH–SPH list on the host.

    capacity: K; default ``ceil(headroom × current occupancy) + 2``. Changing K recompiles.
    """
    fns = _sph_fns(cfg)
    position = jnp.asarray(position)
    probe = fns.allocate(position)
    occ = int(jnp.max(jnp.sum(probe.idx < position.shape[0], axis=1)))
    if capacity is None:
        capacity = cfg.nbr_capacity or int(math.ceil(headroom * occ)) + 2
    capacity = max(capacity, occ)
    capacity = min(capacity, position.shape[0] - 1)
    return fns.allocate(position, extra_capacity=capacity - probe.max_occupancy)


def update_sph(position, nbrs: NeighborList) -> NeighborList:
    """Jit-safe Verlet update: rebuilds at fixed K only when a particle moved > skin/2."""
    return nbrs.update(position)


def overflowed(nbrs) -> jnp.ndarray:
    """True if the list (or its cell list) ran out of capacity since allocation."""
    return nbrs.did_buffer_overflow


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


class _PointSearch(NamedTuple):
    cell_fns: object
    cells_per_side: tuple
    cell_size: tuple
    cutoff: float
    skin: float


@functools.lru_cache(maxsize=64)
def _point_search(box: tuple, h_c: float, skin: float) -> _PointSearch:
    cutoff = SUPPORT * h_c + skin
    box_np = np.asarray(box, dtype=np.float64)
    cells_per_side = np.floor(box_np / cutoff).astype(int)
    if np.any(cells_per_side < 3):
        raise ValueError(f"box = {box}: must be >= 3 x the coupling cutoff 2 h_c + skin = {cutoff} per side")
    cell_size = box_np / cells_per_side
    fns = partition.cell_list(box_np, cutoff)
    return _PointSearch(fns, tuple(int(c) for c in cells_per_side), tuple(float(c) for c in cell_size),
                        cutoff, skin)


def _point_fns(cfg):
    if cfg.h_c is None:
        raise ValueError("h_c: the SPH-to-points search needs a coupling smoothing length h_c > 0")
    return _point_search(tuple(float(b) for b in cfg.box), float(cfg.h_c), cfg.verlet_skin)


def _query_points(search: _PointSearch, cells, sph_position, points, capacity):
    """Candidates from the 3^d cells around each point, pruned to distance < cutoff, compacted."""
    n = sph_position.shape[0]
    m, dim = points.shape
    cps = jnp.asarray(search.cells_per_side, jnp.int32)
    ids = cells.id_buffer.reshape(-1, cells.cell_capacity)  # [cells, cap], flat index = jax-md's hash
    hash_mult = jnp.asarray([int(np.prod(search.cells_per_side[:d])) for d in range(dim)], jnp.int32)
    own = jnp.floor(points / jnp.asarray(search.cell_size, points.dtype)).astype(jnp.int32)  # [M, d]
    offsets = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=dim)), jnp.int32)  # [3^d, d]
    neighbour_cells = jnp.mod(own[:, None, :] + offsets[None], cps)  # [M, 3^d, d]
    hashes = jnp.sum(neighbour_cells * hash_mult, axis=-1)  # [M, 3^d]
    cand = ids[hashes].reshape(m, -1)  # [M, 3^d cap]
    far = jnp.full((1, dim), 1e6, sph_position.dtype)
    pos_pad = jnp.concatenate([sph_position, far])
    r2 = jnp.zeros(cand.shape, points.dtype)
    for d in range(dim):
        r2 = r2 + (points[:, d:d + 1] - pos_pad[cand, d]) ** 2
    mask = (r2 < search.cutoff ** 2) & (cand < n)
    count = jnp.sum(mask, axis=1)
    slot = jnp.where(mask, jnp.cumsum(mask, axis=1) - 1, capacity)  # overflowing / empty -> dropped slot
    out = jnp.full((m, capacity + 1), n, jnp.int32)
    out = out.at[jnp.arange(m)[:, None], jnp.minimum(slot, capacity)].set(cand.astype(jnp.int32))
    return out[:, :capacity], count


def allocate_points(cfg, sph_position, points, capacity: int | None = None, headroom: float = 1.2) -> PointNeighbors:
    """Host-side build of the SPH-to-points list; default Kc = ceil(headroom × occupancy) + 2."""
    search = _point_fns(cfg)
    sph_position = jnp.asarray(sph_position)
    points = jnp.asarray(points, sph_position.dtype)
    cells = search.cell_fns.allocate(sph_position)
    probe_cap = int(np.prod([3] * cfg.dim)) * cells.cell_capacity
    _, count = _query_points(search, cells, sph_position, points, probe_cap)
    occ = int(jnp.max(count)) if points.shape[0] else 0
    if capacity is None:
        capacity = cfg.point_capacity or int(math.ceil(headroom * occ)) + 2
    capacity = max(capacity, occ, 1)
    idx, _ = _query_points(search, cells, sph_position, points, capacity)
    return PointNeighbors(idx, cells, sph_position, points, jnp.asarray(cells.did_buffer_overflow))


def update_points(cfg, sph_position, points, nbrs: PointNeighbors) -> PointNeighbors:
    """Jit-safe: rebuild (cell list and query, fixed capacities) when any SPH particle or
    point moved more than skin/2 since the last build; otherwise keep the list."""
    search = _point_fns(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(sph_position, nbrs.cells)
        idx, count = _query_points(search, cells, sph_position, points, capacity)
        overflow = nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity)
        return PointNeighbors(idx, cells, sph_position, points, overflow)

    half_skin2 = (0.5 * search.skin) ** 2
    moved = jnp.maximum(jnp.max(jnp.sum((sph_position - nbrs.ref_sph) ** 2, axis=1)),
                        jnp.max(jnp.sum((points - nbrs.ref_points) ** 2, axis=1), initial=0.0))
    return jax.lax.cond(moved > half_skin2, rebuild, lambda _: nbrs, None)
