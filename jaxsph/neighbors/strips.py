"""The SPH–SPH list from cell-sorted strips (``cfg.sph_search = "strips"``, the default builder),
and the wall-skin split of the SPH–SPH list: dynamic-wall rows hold only their non-wall
neighbours, in the first ``wall_capacity(K)`` slots (also applied by the jax-md builder).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from ..kernels import SUPPORT
from .capacity import CELL_HEADROOM, GROWTH, SPH_HEADROOM, _round_up, _wall_rows_need, wall_capacity
from .compact import _compact
from .groups import rebuild_groups
from .lists import SPH_CELLS, SPH_ROWS, SPH_WALL_ROWS, SphNeighbors, _flag
from .stale import _sph_list_stale


STRIP_REACH = 2  # SPH–SPH grid cells have sides >= cutoff / STRIP_REACH: pairs lie within ±2 cells


class _StripGrid(NamedTuple):
    """Static cell grid of the SPH–SPH search (hashable, cached per scene): cells of side
    >= max(cutoff, wall_cutoff) / reach, flat index x-fastest, so the 2·reach + 1 cells of a row
    along x are contiguous in the cell-sorted particle order (a *strip*).

    ``static`` (start, stop): the dynamic-wall rows, or None. They are sorted after all other
    particles, so every particle has two sets of strips, the moving particles' and the walls'; a
    candidate's kind is then known from its slot, without a gather. Pairs with a wall are listed
    up to ``wall_cutoff``, all others up to ``cutoff`` (see _sph_list_stale for why)."""

    cells_per_side: tuple
    cell_size: tuple
    reach: int
    cutoff: float  # pair radius incl. skin [m]
    skin: float
    wall_cutoff: float  # radius of the pairs with a wall particle [m]
    wall_skin: float
    static: Optional[tuple]


@functools.lru_cache(maxsize=64)
def _strip_grid(box: tuple, radius: float, skin: float, wall_skin: Optional[float] = None,
                static: Optional[tuple] = None, reach: int = STRIP_REACH) -> _StripGrid:
    wall_skin = skin if wall_skin is None or static is None else wall_skin
    cutoff, wall_cutoff = radius + skin, radius + wall_skin
    widest = max(cutoff, wall_cutoff)
    box_np = np.asarray(box, dtype=np.float64)
    if np.any(box_np < 3 * widest):
        raise ValueError(f"box = {box}: must be >= 3 x the search cutoff {widest} per side")
    cells_per_side = np.floor(box_np * reach / widest).astype(int)
    return _StripGrid(tuple(int(c) for c in cells_per_side), tuple(float(c) for c in box_np / cells_per_side),
                      reach, cutoff, skin, wall_cutoff, wall_skin, static)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["did_buffer_overflow"],
                   meta_fields=["cell_capacity"])
@dataclasses.dataclass(frozen=True)
class StripCells:
    """What the SPH–SPH list keeps of its cell grid (named like jax-md's CellList fields).

    cell_capacity        static int: candidate slots per particle, i.e. room for every particle in
                         the (2·reach + 1)^d cells around its own (a changed value recompiles)
    did_buffer_overflow  [] bool: at the last build some particle had more candidates than that
    """

    did_buffer_overflow: jnp.ndarray
    cell_capacity: int


def _cell_order(flat, n_cells: int):
    """Particle ids [N] sorted by cell index ``flat`` [N] (ties by id). Where cell and id fit in one
    uint32 key (cell · 2^b + id) this is a sort of that key, ~0.3× the time of an argsort (whose
    sort carries the ids as a second operand); otherwise (e.g. 88k particles on 190k cells) an
    argsort."""
    n = flat.shape[0]
    bits = max(int(n - 1).bit_length(), 1)
    if n_cells << bits <= 2 ** 32:
        key = (flat.astype(jnp.uint32) << bits) | jnp.arange(n, dtype=jnp.uint32)
        return (jnp.sort(key) & jnp.uint32((1 << bits) - 1)).astype(jnp.int32)
    return jnp.argsort(flat).astype(jnp.int32)


def _strips(grid: _StripGrid, position):
    """Cell-sorted order of the particles and, for each particle, its strips in that order.

    Returns ``(order [N], start [N, S], length [N, S])``: ``order[start + i]``, i < length, are the
    particles of strip j (the rows of 2·reach + 1 cells along x around the particle's cell, one for
    each offset of its other cell coordinates, cut at the box edge: (2·reach + 1)^(d-1) strips).
    With ``grid.static`` the walls are sorted after every other particle and S is twice that: the
    moving particles' strips, then the walls' (empty for the wall rows, whose wall pairs add
    nothing). Positions outside the box count in the edge cells (they are flagged elsewhere).
    """
    n, dim = position.shape
    cps, m = grid.cells_per_side, grid.reach
    n_cells = int(np.prod(cps))
    cps_arr = jnp.asarray(cps, jnp.int32)
    cell = jnp.floor(position / jnp.asarray(grid.cell_size, position.dtype)).astype(jnp.int32)
    cell = jnp.clip(cell, 0, cps_arr - 1)  # [N, d]
    mult = [int(np.prod(cps[:d])) for d in range(dim)]
    flat = sum(cell[:, d] * mult[d] for d in range(dim))
    groups = 1
    row_static = None
    if grid.static is not None:
        a, b = grid.static
        ids = jnp.arange(n, dtype=jnp.int32)
        row_static = (ids >= a) & (ids < b)
        flat = flat + jnp.where(row_static, n_cells, 0)  # walls: the second copy of the grid
        groups = 2
    order = _cell_order(flat, groups * n_cells)
    # first sorted position of every cell: an exclusive running count (one scatter-add of N)
    counts = jnp.zeros((groups * n_cells,), jnp.int32).at[flat].add(1)
    first = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(counts, dtype=jnp.int32)])
    x_lo = jnp.maximum(cell[:, 0] - m, 0)
    x_hi = jnp.minimum(cell[:, 0] + m, cps[0] - 1) + 1
    starts, lengths = [], []
    for group in range(groups):
        for offset in itertools.product(range(-m, m + 1), repeat=dim - 1):
            row, inside = group * n_cells, jnp.ones((n,), bool)
            for d, o in enumerate(offset, start=1):
                c = cell[:, d] + o
                inside = inside & (c >= 0) & (c < cps[d])
                row = row + jnp.clip(c, 0, cps[d] - 1) * mult[d]
            if group == 1:
                inside = inside & ~row_static
            lo = first[row + x_lo]
            starts.append(lo)
            lengths.append(jnp.where(inside, first[row + x_hi] - lo, 0))
    return order, jnp.stack(starts, axis=1), jnp.stack(lengths, axis=1)


BUILD_ROW_BLOCK = 1024  # rows per lax.map block of the SPH–SPH build: its [rows, candidates] arrays stay in cache


def _take(column, idx):
    """``column[idx]`` for ids known to be in range: no negative-index wrap, no clamp."""
    dn = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))
    return jax.lax.gather(column, idx[..., None], dn, slice_sizes=(1,),
                          mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def _map_row_blocks(fn, rows, block):
    """``fn(*rows) -> tuple`` over blocks of ``block`` rows (lax.map), remainder rows in one call."""
    r = rows[0].shape[0]
    nb = r // block
    if nb <= 1:
        return fn(*rows)
    cut = nb * block
    out = jax.lax.map(lambda a: fn(*a), tuple(x[:cut].reshape((nb, block) + x.shape[1:]) for x in rows))
    out = tuple(o.reshape((cut,) + o.shape[2:]) for o in out)
    if cut == r:
        return out
    tail = fn(*(x[cut:] for x in rows))
    return tuple(jnp.concatenate([a, b]) for a, b in zip(out, tail))


@functools.partial(jax.jit, static_argnames=("grid", "capacity", "cell_capacity"))
def _build_sph(grid: _StripGrid, position, capacity, cell_capacity):
    """SPH–SPH list from the cell-sorted strips: ``(idx [N, capacity], count [N], candidates [N])``.

    Why not jax-md's cell list (still used by the other searches): its cells of side >= cutoff
    give 3^d × cell capacity candidates per particle (180 at 20k dam-break particles) and its
    update and candidate gathers cost 2/3 of a rebuild. Cells of side >= cutoff/2 cover the
    cutoff disc with 5 strips of 5 cells (6.25 cutoff² instead of 9), and slot i of a particle's
    candidates is found by arithmetic on its strips' starts and lengths, so every candidate slot
    holds a real candidate up to the particle's own total (~81 of ``cell_capacity`` ~100). Rows
    with more than ``cell_capacity`` candidates keep the first ones; ``candidates`` tells.
    With walls (``grid.static``) a pair with a wall particle is kept up to ``grid.wall_cutoff``,
    any other up to ``grid.cutoff``; wall rows hold only their non-wall neighbours, first.
    """
    n, dim = position.shape
    order, start, length = _strips(grid, position)
    n_strips = start.shape[1]
    moving_strips = n_strips // 2 if grid.static is not None else n_strips
    before = jnp.cumsum(length, axis=1) - length  # candidates in the earlier strips [N, S]
    total = before[:, -1] + length[:, -1]
    rank = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))  # own sorted position
    # one gather per coordinate column: element gathers of [N] columns beat row gathers of [N, d]
    sorted_cols = tuple(position[order, d] for d in range(dim))
    order_pad = jnp.concatenate([order, jnp.full((1,), n, jnp.int32)])
    k = jnp.arange(cell_capacity, dtype=jnp.int32)[None, :]
    ids = jnp.arange(n, dtype=jnp.int32)
    cut2, wall_cut2 = grid.cutoff * grid.cutoff, grid.wall_cutoff * grid.wall_cutoff

    def rows(pos_a, start_a, before_a, total_a, rank_a, id_a):
        slot = start_a[:, :1] + k  # position in the sorted order of candidate k
        for j in range(1, n_strips):
            slot = jnp.where(k >= before_a[:, j:j + 1], start_a[:, j:j + 1] - before_a[:, j:j + 1] + k, slot)
        valid = k < total_a[:, None]
        slot = jnp.where(valid, slot, 0)
        r2 = sum((pos_a[:, d:d + 1] - _take(sorted_cols[d], slot)) ** 2 for d in range(dim))
        if grid.static is None:
            near = r2 < cut2
        else:
            a, b = grid.static
            wall_pair = (k >= before_a[:, moving_strips:moving_strips + 1]) | ((id_a >= a) & (id_a < b))[:, None]
            near = r2 < jnp.where(wall_pair, wall_cut2, cut2)
        mask = valid & near & (slot != rank_a[:, None])
        slot, count = _compact(mask, slot, capacity, n)
        return _take(order_pad, slot), count

    idx, count = _map_row_blocks(rows, (position, start, before, total, rank, ids), BUILD_ROW_BLOCK)
    return idx, count, total


def _sph_grid(cfg) -> _StripGrid:
    return _strip_grid(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin, cfg.verlet_wall_skin,
                       _wall_range(cfg))


@functools.partial(jax.jit, static_argnames=("grid",))
def _strip_totals(grid: _StripGrid, position):
    return jnp.sum(_strips(grid, position)[2], axis=1)


def _sph_candidates(grid: _StripGrid, position) -> int:
    """Largest number of SPH–SPH candidates of one particle (host side)."""
    return int(jnp.max(_strip_totals(grid, jnp.asarray(position)))) if len(position) else 0


def _wall_range(cfg):
    """(start, stop) of the dynamic-wall rows, or None when the scene has none."""
    return cfg.wall_range if cfg.n_wall and cfg.physics.walls is not None else None


def _walls_moving_only(cfg, idx):
    """The list ``idx`` [N, K] with each dynamic-wall row holding only its non-wall neighbours
    (compacted to the front, padded with N), and how many each wall row has (``None`` without
    walls): ``(idx, count [n_wall])``."""
    rows = _wall_range(cfg)
    if rows is None:
        return idx, None
    a, b = rows
    n = idx.shape[0]
    sub = idx[a:b]
    sub, count = _compact((sub < n) & ((sub < a) | (sub >= b)), sub, idx.shape[1], n)
    return idx.at[a:b].set(sub), count


_walls_moving_only_jit = jax.jit(_walls_moving_only, static_argnames=("cfg",))


def _wall_need(cfg, idx_all) -> int:
    """The K a list needs for its wall rows (twice their largest count of non-wall neighbours) from
    a list ``idx_all`` that holds every pair (host side)."""
    _, count = _walls_moving_only_jit(cfg, idx_all)
    return _wall_rows_need(count)


def _wall_overflow(cfg, count, capacity: int):
    return jnp.zeros((), bool) if count is None else jnp.any(count > wall_capacity(capacity))


def _split_counts(cfg, count):
    """Neighbour counts of a strip list [N] -> (the moving rows' [N - n_wall], the wall rows' or
    None)."""
    rows = _wall_range(cfg)
    if rows is None:
        return count, None
    a, b = rows
    return jnp.concatenate([count[:a], count[b:]]), count[a:b]


def _strips_need(cfg, count) -> int:
    """The K a strip list needs for counts ``count`` [N] (host side): the largest moving row's
    count, and twice the largest wall row's (wall rows read wall_capacity(K) = K/2 slots)."""
    moving, walls = _split_counts(cfg, count)
    return max(int(jnp.max(moving)) if moving.shape[0] else 0, _wall_rows_need(walls))


def _strips_overflow(cfg, count, capacity: int):
    """[] int32 overflow code: SPH_ROWS where some moving row has more than K neighbours,
    SPH_WALL_ROWS where some wall row has more than wall_capacity(K)."""
    moving, walls = _split_counts(cfg, count)
    return _flag(jnp.any(moving > capacity), SPH_ROWS) | _flag(_wall_overflow(cfg, walls, capacity), SPH_WALL_ROWS)


def _strip_needs(cfg, position) -> tuple:
    """What a strip list needs at ``position`` (host side): ``(rows, wall_rows, candidates)``, the
    largest neighbour count of a moving row, of a wall row (non-wall neighbours; 0 without walls)
    and the largest candidate count of a particle."""
    grid = _sph_grid(cfg)
    pos = jnp.asarray(position)
    cand = _sph_candidates(grid, pos)
    wide = _round_up(max(cand, 1))  # rounded so that nearby candidate counts share one compile
    _, count, _ = _build_sph(grid, pos, wide, wide)
    moving, walls = _split_counts(cfg, count)
    return (int(jnp.max(moving)) if moving.shape[0] else 0,
            int(jnp.max(walls)) if walls is not None and walls.shape[0] else 0, cand)


def _allocate_sph_strips(cfg, position, capacity: int | None = None, headroom: float = SPH_HEADROOM,
                         cell_capacity: int | None = None) -> SphNeighbors:
    """Build the SPH–SPH list on the host (strip builder).

    capacity: K; default ``cfg.nbr_capacity`` or ``ceil(headroom × current occupancy) + 2`` rounded
    up to a multiple of ``K_MULTIPLE``.
    cell_capacity: candidate slots per particle (:class:`StripCells`); default ``CELL_HEADROOM``
    × the current maximum. Changing either recompiles the scene.
    """
    grid = _sph_grid(cfg)
    position = jnp.asarray(position)
    need = _sph_candidates(grid, position)
    if cell_capacity is None:
        cell_capacity = int(math.ceil(CELL_HEADROOM * need))
    cell_capacity = max(int(cell_capacity), 1)
    # One build at K = cell_capacity serves both the count and the list: the compaction puts the
    # (k+1)-th kept candidate in slot k, so the first K columns of this list are the list built
    # at K (a second build at K compiled the builder again, per allocation: ~1 s each in CI).
    wide, count, _ = _build_sph(grid, position, cell_capacity, cell_capacity)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = cfg.nbr_capacity or _round_up(int(math.ceil(headroom * occ)) + 2)
    capacity = max(int(capacity), _strips_need(cfg, count), 1)
    n = position.shape[0]
    idx = wide[:, :capacity]  # slots past a row's count hold n already
    if capacity > cell_capacity:
        idx = jnp.pad(idx, ((0, 0), (0, capacity - cell_capacity)), constant_values=n)
    over = jnp.asarray(need > cell_capacity)
    return SphNeighbors(idx, StripCells(over, cell_capacity), position, _flag(over, SPH_CELLS),
                        jnp.zeros((), jnp.int32))


def _reallocate_sph_strips(cfg, nbrs: SphNeighbors, position, seen_positions, growth: float = GROWTH) -> SphNeighbors:
    """After an overflow: a fresh list at ``position`` whose neighbour and candidate capacities
    cover every configuration in ``seen_positions`` (e.g. the chunk's start and its overflowed end)
    with ``growth`` headroom, and strictly exceed the capacities that overflowed."""
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for pos in seen_positions:
        rows, wall_rows, cand = _strip_needs(cfg, pos)
        need_k = max(need_k, rows, 2 * wall_rows)  # wall rows read wall_capacity(K) = K/2 slots
        need_cell = max(need_cell, cand)
    return _allocate_sph_strips(cfg, position, _round_up(int(math.ceil(growth * need_k))),
                                cell_capacity=int(math.ceil(growth * need_cell)))


def _update_sph_strips(cfg, position, nbrs: SphNeighbors, axis_name=None) -> SphNeighbors:
    grid = _sph_grid(cfg)
    capacity = nbrs.idx.shape[1]
    cell_capacity = nbrs.cells.cell_capacity

    def rebuild(_):
        idx, count, candidates = _build_sph(grid, position, capacity, cell_capacity)
        cell_over = jnp.any(candidates > cell_capacity)
        overflow = nbrs.overflow | _flag(cell_over, SPH_CELLS) | _strips_overflow(cfg, count, capacity)
        groups, group_over = rebuild_groups(cfg, idx, nbrs.groups)
        return SphNeighbors(idx, StripCells(cell_over, cell_capacity), position, overflow | group_over,
                            nbrs.rebuilds + 1, groups)

    stale = _sph_list_stale(cfg, position, nbrs.reference, axis_name, static=_wall_range(cfg), wall_skin=grid.wall_skin)
    return jax.lax.cond(stale, rebuild, lambda _: nbrs, None)
