"""Neighbour searches — the only module that imports ``jax_md.partition``.

Three searches:

* **SPH–SPH** at radius 2h + skin: a Dense list ``idx [N, K]`` (padded with N)
  built from the cell-sorted particle order on a grid of cells of side >= (2h + skin)/2
  (:func:`_build_sph`; no jax-md). It is rebuilt inside the compiled step only when a pair
  within 2h could be missing (Verlet skin, on relative displacements: :func:`_sph_list_stale`).
* **SPH-to-points** at radius 2h_c + skin: for a point set (DEM particle
  centres, later issues) the SPH particles within reach, ``idx [M, Kc]``
  (padded with N). jax-md has no cross list, so we query a jax-md cell list of
  the SPH positions (cell size >= 2h_c + skin) with the points' cells and
  their 3^d neighbours.
* **DEM–DEM** on a jax-md cell list of the disks.

Overflow (more neighbours than the capacity K, or more candidates than a cell
buffer holds) never drops a pair silently: it sets a flag that the host checks once
per scan chunk (:func:`overflowed`), and the driver recomputes the chunk with more capacity.

Layout choice (measured on a 2-core CPU, see docs/design.md §4): Dense [N, K]
with every scalar field gathered into its own [N, K] array. The gathers live
in the terms' helpers, so a Sparse layout could be swapped in here alone.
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


def _compact(mask, cand, capacity, pad):
    """Move the True entries of each row of ``mask`` to the front: ``(idx [M, capacity], count [M])``.

    Why not cumsum + scatter (what jax-md does): on CPU the [M, C] scatter costs ~10 ns per
    element and dominated the rebuild (34 ms of 40 at 24k particles). Instead each row's mask
    is packed into 32-bit words, and slot k takes the position of the (k+1)-th set bit, found
    by a popcount binary search — elementwise work on [M, capacity] plus one gather (1.9 ms).
    Rows with more than ``capacity`` entries keep the first ``capacity``; count tells.
    """
    m, c = mask.shape
    nw = -(-c // 32)
    bits = jnp.pad(mask, ((0, 0), (0, nw * 32 - c))).reshape(m, nw, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)  # [M, nw]
    counts = jax.lax.population_count(words).astype(jnp.int32)
    k = jnp.arange(capacity, dtype=jnp.int32)[None, :]
    word_of = jnp.zeros((m, capacity), jnp.int32)  # word holding slot k
    before = jnp.zeros((m, capacity), jnp.int32)  # set bits in the words before it
    word = jnp.broadcast_to(words[:, :1], (m, capacity))
    total = counts[:, :1]
    for i in range(1, nw):
        here = k >= total
        word_of = jnp.where(here, i, word_of)
        before = jnp.where(here, total, before)
        word = jnp.where(here, words[:, i:i + 1], word)
        total = total + counts[:, i:i + 1]
    rank = (k - before).astype(jnp.uint32)
    pos = jnp.zeros((m, capacity), jnp.uint32)  # largest q with popcount(bits below q) <= rank
    for step in (16, 8, 4, 2, 1):
        q = pos + step
        below = word & ((jnp.uint32(1) << q) - jnp.uint32(1))
        pos = jnp.where(jax.lax.population_count(below) <= rank, q, pos)
    j = jnp.minimum(word_of * 32 + pos.astype(jnp.int32), c - 1)
    out = jnp.take_along_axis(cand, j, axis=1)
    return jnp.where(k < total, out, pad).astype(jnp.int32), total[:, 0]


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


# ---- SPH–SPH ------------------------------------------------------------------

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


class SphNeighbors(NamedTuple):
    """SPH–SPH Dense list at radius 2h + skin.

    idx        [N, K] int32 neighbour ids (self excluded), padded with N; dynamic-wall rows hold
               only their non-wall neighbours, in the first ``wall_capacity(K)`` slots
    cells      :class:`StripCells`: the candidate capacity of the builds and their overflow bit
    reference  [N, d] positions at the last build (Verlet criterion)
    overflow   []     bool: some row or cell ran out of capacity since allocation
    rebuilds   []     int32: how many times the list was rebuilt since allocation
    """

    idx: jnp.ndarray
    cells: object
    reference: jnp.ndarray
    overflow: jnp.ndarray
    rebuilds: jnp.ndarray


def _sph_grid(cfg) -> _StripGrid:
    return _strip_grid(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin, cfg.verlet_wall_skin,
                       _wall_range(cfg))


def _wall_skin(cfg) -> float:
    """Skin of the pairs with a wall particle in the scene's list: the wall skin for the strip
    builder, the one skin for jax-md's (a single radius)."""
    return _sph_grid(cfg).wall_skin if cfg.sph_search == "strips" else cfg.verlet_skin


def occupancy(idx) -> int:
    """Largest number of real neighbours in any row of an SPH–SPH list (host side)."""
    return int(jnp.max(jnp.sum(idx < idx.shape[0], axis=1)))


def _cell_occupancy(search: _CellSearch, position) -> int:
    """Largest number of particles in one cell of ``search``'s grid (host side)."""
    hashes = np.asarray(_cell_hash(search, jnp.asarray(position)))
    return int(np.bincount(hashes).max()) if len(hashes) else 0


@functools.partial(jax.jit, static_argnames=("grid",))
def _strip_totals(grid: _StripGrid, position):
    return jnp.sum(_strips(grid, position)[2], axis=1)


def _sph_candidates(grid: _StripGrid, position) -> int:
    """Largest number of SPH–SPH candidates of one particle (host side)."""
    return int(jnp.max(_strip_totals(grid, jnp.asarray(position)))) if len(position) else 0


def _allocate_cells(search: _CellSearch, position, cell_capacity: int | None):
    cells = search.cell_fns.allocate(position)
    if cell_capacity is not None and cell_capacity != cells.cell_capacity:
        cells = search.cell_fns.allocate(position, extra_capacity=int(cell_capacity) - cells.cell_capacity)
    return cells


CELL_HEADROOM = 1.25  # default candidate capacity: 1.25 × the current maximum (jax-md's cell default)
# Default K is rounded up to a multiple of 8 (the CPU's f32 vector width): XLA:CPU vectorises the
# pair loops' reduction over K in chunks of 8 with a scalar remainder, so the dam-break right-hand
# side measured 4.6 / 5.0 / 5.5 / 4.6 / 5.4 / 5.8 / 5.4 ms at K = 42 / 44 / 46 / 48 / 50 / 52 / 56:
# padded slots up to the next multiple of 8 are nearly free, and give the list headroom.
K_MULTIPLE = 8


def _round_up(k: int, multiple: int = K_MULTIPLE) -> int:
    return -(-int(k) // multiple) * multiple


# Dynamic-wall rows: a wall particle's density rate sums (0 - v_b)·∇W over its neighbours, and other
# wall particles (v_b = 0) add exactly nothing. So the wall rows of the list keep only their non-wall
# neighbours, first, and the wall pair loop reads the first ``wall_capacity(K)`` slots: half of K
# covers a wall particle with fluid on one side (the dam break's walls have at most 17 fluid
# neighbours at K = 48; wall_capacity(48) = 24). A wall row with more raises the overflow flag and
# the reallocation grows K to twice its need. The wall rows took 20 % of the dam break's
# right-hand side at K slots; at K/2, 0.9x the right-hand side's time.
def wall_capacity(k: int) -> int:
    """Slots of an SPH–SPH list of capacity K that its dynamic-wall rows use (the first ones):
    K/2 rounded up to K_MULTIPLE, at most K."""
    return min(int(k), _round_up(-(-int(k) // 2)))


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


def _wall_rows_need(wall_count) -> int:
    """The K whose wall_capacity(K) = K/2 holds the wall rows' counts ``wall_count`` (or None)."""
    return 0 if wall_count is None or wall_count.shape[0] == 0 else 2 * int(jnp.max(wall_count))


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
    """[] bool: some moving row has more than K neighbours or some wall row more than wall_capacity(K)."""
    moving, walls = _split_counts(cfg, count)
    return jnp.any(moving > capacity) | _wall_overflow(cfg, walls, capacity)


def _allocate_sph_strips(cfg, position, capacity: int | None = None, headroom: float = 1.1,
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
    _, count, _ = _build_sph(grid, position, cell_capacity, cell_capacity)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = cfg.nbr_capacity or _round_up(int(math.ceil(headroom * occ)) + 2)
    capacity = max(int(capacity), _strips_need(cfg, count), 1)
    idx, _, _ = _build_sph(grid, position, capacity, cell_capacity)
    over = jnp.asarray(need > cell_capacity)
    return SphNeighbors(idx, StripCells(over, cell_capacity), position, over, jnp.zeros((), jnp.int32))


def _reallocate_sph_strips(cfg, nbrs: SphNeighbors, position, seen_positions, growth: float = 1.15) -> SphNeighbors:
    """After an overflow: a fresh list at ``position`` whose neighbour and candidate capacities
    cover every configuration in ``seen_positions`` (e.g. the chunk's start and its overflowed end)
    with ``growth`` headroom, and strictly exceed the capacities that overflowed."""
    grid = _sph_grid(cfg)
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for pos in seen_positions:
        pos = jnp.asarray(pos)
        cand = _sph_candidates(grid, pos)
        _, count, _ = _build_sph(grid, pos, max(cand, 1), max(cand, 1))
        need_k = max(need_k, _strips_need(cfg, count))
        need_cell = max(need_cell, cand)
    return _allocate_sph_strips(cfg, position, _round_up(int(math.ceil(growth * need_k))),
                                cell_capacity=int(math.ceil(growth * need_cell)))


def _across_members(moved2, axis_name):
    """Under ``vmap(..., axis_name=...)`` (ensembles) take the largest displacement over all
    members, so the rebuild predicate is one unbatched bool and ``lax.cond`` stays a branch
    instead of becoming a select that rebuilds every member at every step. Rebuilding a
    member's list earlier than it needs is exact (the Verlet criterion only bounds how late)."""
    return moved2 if axis_name is None else jax.lax.pmax(moved2, axis_name)


# ---- when the SPH–SPH list is stale ----------------------------------------------------------
# A pair (a, b) left out at the last build was at R >= cutoff = 2h + skin, so it is within the kernel
# support 2h now only if |d_a - d_b| > skin (d: displacement since the build). The classic test,
# 2 max|d| > skin, bounds |d_a - d_b| by the largest absolute move; in a flow that moves as a whole
# (a surge, a sloshing tank) neighbours move together and the list stays valid much longer. So the
# relative moves are bounded too, on a coarse grid of the build positions (cells of side >= g):
#   * a pair with R < g lies in the same or adjacent coarse cells, and |d_a - d_b| is at most the
#     diameter of the box spanned by the displacements of the two cells' particles;
#   * a pair in cells further apart has R >= g and needs |d_a - d_b| > g - 2h, i.e. 2 max|d| > g - 2h.
# The list is kept while either test proves that no pair is missing. Measured on the 20k dam break
# (T = 1 -> 2, f32, 2-core CPU): 281 rebuilds instead of 529, 0.875x the time of a step; g = 2 cutoff
# gave the same count.
# Walls: what then forced most rebuilds was fluid sliding over the static walls, a relative move
# equal to the fluid's own. The strip builder therefore lists the pairs with a wall particle up to
# 2h + wall skin (0.4 h by default, 1.6 skins), and the displacement boxes above hold the moving
# particles only; a wall pair is covered by |d_a - d_b| <= max|d| near the walls + max|d| of the walls
# (0: they never move) <= wall skin, with max|d| near the walls over the coarse cells that hold or
# touch a wall particle. On the 20k dam break over 1000 steps from T = 1.5, rebuilds at a wall skin
# of 0.25 / 0.4 / 0.5 / 0.7 h: 107 / 68 / 55 / 42 (42 also with the walls ignored altogether), but
# 0.5 h lifts the corner rows' count at T = 0 to 42 and K (1.1 x that + 2) from 48 to 56, and the
# right-hand side costs in proportion to K. Over T = 1 -> 2: 179 rebuilds instead of 281.
STALE_CELL = 1.5  # coarse cells of side >= STALE_CELL x cutoff (and >= the wall cutoff)


class _StaleGrid(NamedTuple):
    """Static coarse grid of the relative-displacement test (hashable, cached per scene)."""

    cells_per_side: tuple
    cell_size: tuple
    radius: float  # kernel support 2h [m]
    skin: float
    side: float  # g: the smallest coarse cell side [m]
    wall_skin: float
    static: Optional[tuple]  # (start, stop) of the wall rows, or None


@functools.lru_cache(maxsize=64)
def _stale_grid(box: tuple, radius: float, skin: float, wall_skin: Optional[float] = None,
                static: Optional[tuple] = None) -> _StaleGrid:
    wall_skin = skin if wall_skin is None or static is None else wall_skin
    box_np = np.asarray(box, dtype=np.float64)
    side = max(STALE_CELL * (radius + skin), radius + wall_skin)
    cells_per_side = np.maximum(np.floor(box_np / side).astype(int), 1)
    size = box_np / cells_per_side
    return _StaleGrid(tuple(int(c) for c in cells_per_side), tuple(float(c) for c in size), radius, skin,
                      float(np.min(size)), wall_skin, static)


def _box_diameter2(hi_a, lo_a, hi_b, lo_b):
    """Largest squared diameter of the boxes spanning two cells' displacements ([..., d] bounds; an
    empty cell has hi = -inf, lo = +inf and adds nothing)."""
    w = jnp.maximum(hi_a, hi_b) - jnp.minimum(lo_a, lo_b)
    w = jnp.where(w > 0.0, w, 0.0)  # both cells empty: -inf
    return jnp.max(jnp.sum(w * w, axis=-1))


def _adjacent_offsets(dim):
    """Each pair of adjacent cells once: the offsets o with first non-zero component > 0."""
    return [o for o in itertools.product((-1, 0, 1), repeat=dim) if next((c for c in o if c != 0), 0) > 0]


def _shifted(shape, o):
    """Index pairs (a, b) of a [.., y, x] grid with cell b = cell a + o (o in x-first order)."""
    a = tuple(slice(max(c, 0), n + min(c, 0)) for c, n in zip(reversed(o), shape))
    b = tuple(slice(max(-c, 0), n + min(-c, 0)) for c, n in zip(reversed(o), shape))
    return a, b


def _coarse_cell(grid: _StaleGrid, points):
    """Flat coarse-cell index [M] of points [M, d] (x fastest; clipped to the grid)."""
    cps = grid.cells_per_side
    cell = jnp.floor(points / jnp.asarray(grid.cell_size, points.dtype)).astype(jnp.int32)
    cell = jnp.clip(cell, 0, jnp.asarray(cps, jnp.int32) - 1)
    return sum(cell[:, k] * int(np.prod(cps[:k])) for k in range(points.shape[1]))


def _relative_moves2(grid: _StaleGrid, position, reference):
    """Bounds from the coarse grid: ``(relative, near_walls)``, both [] float.

    relative: upper bound on |d_a - d_b|² over all pairs of moving (non-wall) particles whose build
    positions lie in the same or adjacent coarse cells (see above). near_walls: the largest |d|² of
    a moving particle in a coarse cell that holds or touches a wall particle (0 without walls)."""
    n, dim = position.shape
    cps = grid.cells_per_side
    n_cells = int(np.prod(cps))
    d = position - reference
    flat = _coarse_cell(grid, reference)
    if grid.static is not None:  # the walls go to an extra segment, dropped
        a, b = grid.static
        ids = jnp.arange(n, dtype=jnp.int32)
        flat = jnp.where((ids >= a) & (ids < b), n_cells, flat)
    shape = tuple(reversed(cps))  # [.., y, x]: flat index x-fastest
    hi = jax.ops.segment_max(d, flat, num_segments=n_cells + 1)[:n_cells].reshape(shape + (dim,))
    lo = jax.ops.segment_min(d, flat, num_segments=n_cells + 1)[:n_cells].reshape(shape + (dim,))
    relative = _box_diameter2(hi, lo, hi, lo)
    for o in _adjacent_offsets(dim):
        sa, sb = _shifted(shape, o)
        relative = jnp.maximum(relative, _box_diameter2(hi[sa], lo[sa], hi[sb], lo[sb]))
    if grid.static is None:
        return relative, jnp.zeros((), d.dtype)
    a, b = grid.static
    wall_cells = jnp.zeros((n_cells,), bool).at[_coarse_cell(grid, reference[a:b])].set(True).reshape(shape)
    near = wall_cells
    for o in _adjacent_offsets(dim):
        sa, sb = _shifted(shape, o)
        near = near.at[sa].set(near[sa] | wall_cells[sb]).at[sb].set(near[sb] | wall_cells[sa])
    # |d|² <= Σ_k max(hi_k², lo_k²) for every particle of a cell (empty cells: excluded by hi >= lo)
    reach2 = jnp.sum(jnp.where(hi >= lo, jnp.maximum(hi * hi, lo * lo), 0.0), axis=-1)
    return relative, jnp.max(jnp.where(near, reach2, 0.0))


def _sph_list_stale(cfg, position, reference, axis_name=None):
    """[] bool: the SPH–SPH list built at ``reference`` may miss a pair within 2h at ``position``
    (true unless 2 max|d| <= skin, or the relative-displacement bounds above hold). Under an
    ensemble's vmap the decision is shared by all members (:func:`_across_members`)."""
    static = _wall_range(cfg)
    grid = _stale_grid(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin, _wall_skin(cfg), static)
    position, reference = jax.lax.stop_gradient(position), jax.lax.stop_gradient(reference)
    d = position - reference
    d2 = jnp.sum(d * d, axis=1)
    move2 = 4.0 * jnp.max(d2)  # (2 max|d|)²
    far = (grid.side - grid.radius) ** 2
    relative2, near_walls2 = _relative_moves2(grid, position, reference)
    # one number per test, stale where >= 1: (2 max|d|)²/skin², and the largest of the relative ratios
    classic = move2 / min(grid.skin, grid.wall_skin) ** 2
    relative = jnp.maximum(relative2 / grid.skin ** 2, move2 / far)
    if static is not None:
        a, b = static
        wall_move = jnp.sqrt(near_walls2) + jnp.sqrt(jnp.max(d2[a:b]))
        relative = jnp.maximum(relative, wall_move * wall_move / grid.wall_skin ** 2)
    return _across_members(jnp.minimum(classic, relative), axis_name) > 1.0


def _update_sph_strips(cfg, position, nbrs: SphNeighbors, axis_name=None) -> SphNeighbors:
    grid = _sph_grid(cfg)
    capacity = nbrs.idx.shape[1]
    cell_capacity = nbrs.cells.cell_capacity

    def rebuild(_):
        idx, count, candidates = _build_sph(grid, position, capacity, cell_capacity)
        cell_over = jnp.any(candidates > cell_capacity)
        overflow = nbrs.overflow | cell_over | _strips_overflow(cfg, count, capacity)
        return SphNeighbors(idx, StripCells(cell_over, cell_capacity), position, overflow, nbrs.rebuilds + 1)

    return jax.lax.cond(_sph_list_stale(cfg, position, nbrs.reference, axis_name), rebuild, lambda _: nbrs, None)



# ---- the SPH–SPH list on jax-md's cell list (cfg.sph_search = "jax_md") -------------------------

def _sph_search(cfg) -> _CellSearch:
    return _cell_search(tuple(float(b) for b in cfg.box), SUPPORT * cfg.h, cfg.verlet_skin)


def _allocate_sph_jax_md(cfg, position, capacity=None, headroom=1.1, cell_capacity=None) -> SphNeighbors:
    search = _sph_search(cfg)
    cells = _allocate_cells(search, position, cell_capacity)
    idx_all, count = _build(search, cells, position, position, _max_candidates(cfg, cells), exclude_self=True)
    occ = int(jnp.max(count))
    if capacity is None:
        capacity = cfg.nbr_capacity or _round_up(int(math.ceil(headroom * occ)) + 2)
    capacity = max(int(capacity), occ, _wall_need(cfg, idx_all), 1)
    idx, _ = _build(search, cells, position, position, capacity, exclude_self=True)
    idx, _ = _walls_moving_only_jit(cfg, idx)
    return SphNeighbors(idx, cells, position, jnp.asarray(cells.did_buffer_overflow), jnp.zeros((), jnp.int32))


def _self_list_needs(cfg, search: _CellSearch, nbrs, seen_positions) -> tuple:
    """(K, cell capacity) a self-list on jax-md's cell list needs for every configuration in
    ``seen_positions``, at least one more than ``nbrs`` has (host side; reallocation after overflow)."""
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for pos in seen_positions:
        pos = jnp.asarray(pos)
        cell_occ = _cell_occupancy(search, pos)
        cells = _allocate_cells(search, pos, max(nbrs.cells.cell_capacity, cell_occ))
        _, count = _build(search, cells, pos, pos, _max_candidates(cfg, cells), exclude_self=True)
        need_k = max(need_k, int(jnp.max(count)))
        need_cell = max(need_cell, cell_occ)
    return need_k, need_cell


def _reallocate_sph_jax_md(cfg, nbrs, position, seen_positions, growth=1.15) -> SphNeighbors:
    search = _sph_search(cfg)
    need_k, need_cell = _self_list_needs(cfg, search, nbrs, seen_positions)
    for pos in seen_positions:  # the wall rows' need (see wall_capacity)
        pos = jnp.asarray(pos)
        cells = _allocate_cells(search, pos, need_cell)
        need_k = max(need_k, _wall_need(cfg, _build(search, cells, pos, pos, _max_candidates(cfg, cells),
                                                     exclude_self=True)[0]))
    return _allocate_sph_jax_md(cfg, position, _round_up(int(math.ceil(growth * need_k))),
                                cell_capacity=int(math.ceil(growth * need_cell)))


def _update_sph_jax_md(cfg, position, nbrs, axis_name=None) -> SphNeighbors:
    search = _sph_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(position, nbrs.cells)
        idx, count = _build(search, cells, position, position, capacity, exclude_self=True)
        idx, wall_count = _walls_moving_only(cfg, idx)
        overflow = (nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity)
                    | _wall_overflow(cfg, wall_count, capacity))
        return SphNeighbors(idx, cells, position, overflow, nbrs.rebuilds + 1)

    return jax.lax.cond(_sph_list_stale(cfg, position, nbrs.reference, axis_name), rebuild, lambda _: nbrs, None)


# ---- the SPH–SPH list: one entry point per operation, the builder chosen by cfg.sph_search --------

def allocate_sph(cfg, position, capacity: int | None = None, headroom: float = 1.1,
                 cell_capacity: int | None = None) -> SphNeighbors:
    """Build the SPH–SPH list on the host.

    capacity: K; default ``cfg.nbr_capacity`` or ``ceil(headroom × current occupancy) + 2`` rounded
    up to a multiple of ``K_MULTIPLE``. cell_capacity: candidate slots per particle
    (:class:`StripCells`) or particles per cell of jax-md's cell list; default a headroom over the
    current maximum. Changing either recompiles the scene."""
    fn = _allocate_sph_jax_md if cfg.sph_search == "jax_md" else _allocate_sph_strips
    return fn(cfg, jnp.asarray(position), capacity, headroom, cell_capacity)


def reallocate_sph(cfg, nbrs: SphNeighbors, position, seen_positions, growth: float = 1.15) -> SphNeighbors:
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

def overflowed(nbrs) -> jnp.ndarray:
    """True if a list (or its cell list) ran out of capacity since allocation."""
    if nbrs is None:
        return jnp.zeros((), bool)
    if isinstance(nbrs, SceneNeighbors):
        flags = [x.overflow for x in nbrs if x is not None]
        return functools.reduce(jnp.logical_or, flags, jnp.zeros((), bool))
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


def allocate_points(cfg, sph_position, points, capacity: int | None = None, headroom: float = 1.2,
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
    return PointNeighbors(idx, cells, sph_position, points, jnp.asarray(cells.did_buffer_overflow))


def reallocate_points(cfg, nbrs: PointNeighbors, sph_position, points, seen, growth: float = 1.15) -> PointNeighbors:
    """After an overflow: a fresh SPH-to-points list at (sph_position, points) whose row and cell
    capacities cover every (sph_position, points) configuration in ``seen`` with ``growth``
    headroom and strictly exceed the ones that overflowed."""
    search = _point_search(cfg)
    need_k, need_cell = nbrs.idx.shape[1] + 1, nbrs.cells.cell_capacity + 1
    for sph, pts in seen:
        sph, pts = jnp.asarray(sph), jnp.asarray(pts)
        cell_occ = _cell_occupancy(search, sph)
        cells = _allocate_cells(search, sph, max(nbrs.cells.cell_capacity, cell_occ))
        _, count = _build(search, cells, sph, pts, _max_candidates(cfg, cells))
        need_k = max(need_k, int(jnp.max(count)))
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
        overflow = nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity)
        return PointNeighbors(idx, cells, sph_position, points, overflow)

    moved2 = jnp.maximum(jnp.max(jnp.sum((sph_position - nbrs.ref_sph) ** 2, axis=1)),
                         jnp.max(jnp.sum((points - nbrs.ref_points) ** 2, axis=1), initial=0.0))
    moved2 = _across_members(moved2, axis_name)
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)


# ---- DEM–DEM ------------------------------------------------------------------------

class DemNeighbors(NamedTuple):
    """DEM disks within ``dem.pair_cutoff`` + skin of each disk (self excluded).

    idx        [M, K] int32 disk ids, padded with M. The tangential spring history
               ``state.dem.pair_spring [M, K]`` is aligned with these slots (``dem.realign_springs``).
    cells      jax-md CellList of the disk positions at the last build
    reference  [M, 2] disk positions at the last build
    overflow   []     bool
    """

    idx: jnp.ndarray
    cells: object
    reference: jnp.ndarray
    overflow: jnp.ndarray


def _dem_search(cfg) -> _CellSearch:
    return _cell_search(tuple(float(b) for b in cfg.box), float(cfg.physics.dem.pair_cutoff), cfg.dem_skin)


def allocate_dem(cfg, position, capacity: int | None = None, cell_capacity: int | None = None,
                 headroom: float = 1.5) -> DemNeighbors:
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
    return DemNeighbors(idx, cells, position, jnp.asarray(cells.did_buffer_overflow))


def update_dem(cfg, position, nbrs: DemNeighbors, axis_name=None) -> DemNeighbors:
    """Jit-safe Verlet update of the DEM–DEM list (rebuild when a disk moved > skin/2)."""
    search = _dem_search(cfg)
    capacity = nbrs.idx.shape[1]

    def rebuild(_):
        cells = search.cell_fns.update(position, nbrs.cells)
        idx, count = _build(search, cells, position, position, capacity, exclude_self=True)
        return DemNeighbors(idx, cells, position, nbrs.overflow | cells.did_buffer_overflow | jnp.any(count > capacity))

    moved2 = _across_members(jnp.max(jnp.sum((position - nbrs.reference) ** 2, axis=1)), axis_name)
    return jax.lax.cond(moved2 > (0.5 * search.skin) ** 2, rebuild, lambda _: nbrs, None)


def reallocate_dem(cfg, nbrs: DemNeighbors, position, seen_positions, growth: float = 1.5) -> DemNeighbors:
    search = _dem_search(cfg)
    need_k, need_cell = _self_list_needs(cfg, search, nbrs, seen_positions)
    return allocate_dem(cfg, position, int(math.ceil(growth * need_k)), int(math.ceil(growth * need_cell)))


# ---- the lists a scene carries ------------------------------------------------------------

class SceneNeighbors(NamedTuple):
    """The lists of a scene with DEM: SPH–SPH at 2h, SPH-to-disk at 2h_c (coupling) and
    disk–disk (pair contacts); each ``None`` when the scene has no use for it."""

    sph: Optional[SphNeighbors]
    points: Optional[PointNeighbors]
    dem: Optional[DemNeighbors]


def _dem_position(state):
    return state.dem.position


def _bundled(cfg) -> bool:
    return cfg.physics.coupling is not None or cfg.dem_pair_contacts or cfg.dem_solid_contact


def _needs_points(cfg) -> bool:
    """The SPH-to-disk search at 2 h_c: porosity coupling or solid–abrasive contact."""
    return cfg.physics.coupling is not None or cfg.dem_solid_contact


def allocate(cfg, state, capacity: int | None = None):
    """The neighbour lists ``cfg`` needs, built on the host: a :class:`SphNeighbors` for SPH-only
    scenes, a :class:`SceneNeighbors` when disks couple to the fluid or touch each other, ``None``
    when the scene needs no list (e.g. one disk without fluid)."""
    sph = allocate_sph(cfg, state.position, capacity) if cfg.n_sph else None
    if not _bundled(cfg):
        return sph
    pts = allocate_points(cfg, state.position, _dem_position(state)) if _needs_points(cfg) else None
    dem = allocate_dem(cfg, _dem_position(state)) if cfg.dem_pair_contacts else None
    return SceneNeighbors(sph, pts, dem)


def capacities(nbrs) -> tuple:
    """(K, cell capacity) of each list present, in the order sph, points, dem."""
    if nbrs is None:
        return ()
    if isinstance(nbrs, SceneNeighbors):
        return sum((capacities(x) for x in nbrs if x is not None), ())
    return (int(nbrs.idx.shape[-1]), int(nbrs.cells.cell_capacity))


def allocate_at(cfg, state, caps: tuple):
    """Like :func:`allocate` with the capacities ``caps`` (as :func:`capacities` returns them; each
    raised to what ``state`` needs)."""
    caps = list(caps)

    def caps_kw():  # by keyword: allocate_sph / allocate_points take headroom before cell_capacity
        return dict(capacity=caps.pop(0), cell_capacity=caps.pop(0))

    sph = allocate_sph(cfg, state.position, **caps_kw()) if cfg.n_sph else None
    if not _bundled(cfg):
        return sph
    pts = allocate_points(cfg, state.position, _dem_position(state), **caps_kw()) if _needs_points(cfg) else None
    dem = allocate_dem(cfg, _dem_position(state), **caps_kw()) if cfg.dem_pair_contacts else None
    return SceneNeighbors(sph, pts, dem)


def update(cfg, position, dem_position, nbrs, axis_name=None):
    """Jit-safe Verlet update of whatever ``allocate`` returned (``axis_name``: the vmap axis of an
    ensemble, see :func:`_across_members`)."""
    if nbrs is None:
        return None
    if isinstance(nbrs, SceneNeighbors):
        return SceneNeighbors(
            None if nbrs.sph is None else update_sph(cfg, position, nbrs.sph, axis_name),
            None if nbrs.points is None else update_points(cfg, position, dem_position, nbrs.points, axis_name),
            None if nbrs.dem is None else update_dem(cfg, dem_position, nbrs.dem, axis_name))
    return update_sph(cfg, position, nbrs, axis_name)


def sph_part(nbrs):
    return nbrs.sph if isinstance(nbrs, SceneNeighbors) else nbrs


def reallocate(cfg, nbrs, state, seen_states):
    """Grow whichever list overflowed so it covers every state in ``seen_states``; every list is
    rebuilt at ``state`` (the others at their current capacities)."""
    if not isinstance(nbrs, SceneNeighbors):
        return reallocate_sph(cfg, nbrs, state.position, [s.position for s in seen_states])
    sph, pts, dem = nbrs
    if sph is not None:
        sph = (reallocate_sph(cfg, sph, state.position, [s.position for s in seen_states]) if bool(sph.overflow)
               else allocate_sph(cfg, state.position, sph.idx.shape[1], cell_capacity=sph.cells.cell_capacity))
    if pts is not None:
        pts = (reallocate_points(cfg, pts, state.position, _dem_position(state),
                                 [(s.position, _dem_position(s)) for s in seen_states]) if bool(pts.overflow)
               else allocate_points(cfg, state.position, _dem_position(state), pts.idx.shape[1],
                                    cell_capacity=pts.cells.cell_capacity))
    if dem is not None:
        dem = (reallocate_dem(cfg, dem, _dem_position(state), [_dem_position(s) for s in seen_states])
               if bool(dem.overflow) else allocate_dem(cfg, _dem_position(state), dem.idx.shape[1],
                                                       dem.cells.cell_capacity))
    return SceneNeighbors(sph, pts, dem)


def capacity_key(nbrs) -> tuple:
    """Static shapes of the lists (a new key means a recompile)."""
    if nbrs is None:
        return ()
    if isinstance(nbrs, SceneNeighbors):
        return sum((capacity_key(x) for x in nbrs if x is not None), ())
    return (nbrs.idx.shape, nbrs.cells.cell_capacity)
