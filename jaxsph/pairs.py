"""The pair layer: every SPH–SPH pair loop of the right-hand side is a :class:`PairPass` run by
:func:`run_pass`.

A pass is declared as data — which rows (a run of contiguous phases), which neighbour phases
count, the per-pair terms, and what to do with their sums — and this module supplies everything
that makes a pair loop fast on the 2-core CPU (docs/design.md §4, §7), so every pairing gets it:

* **padding**: each per-particle scalar is one column [N + 1] with a ghost row at index N (the
  neighbour lists pad with N), the positions' ghost far away (``GHOST_DISTANCE``), so a padded
  slot has r ≫ 2h and W = ∇W = 0 with no mask;
* **per-field gathers**: each column is gathered into its own [B, K] array (:func:`take`, no
  negative-index wrap or clamp); gathering [B, K, d] vectors measured 3.4× slower;
* **pair geometry** x_ab, r², F = (1/r) dW/dr and the relative velocity v_ab, once per block;
* **one reduction**: all per-pair terms of a block are summed over b in ONE variadic reduction
  (:func:`pair_sums`), so XLA:CPU fuses the whole block — gathers included — into one loop nest;
* **row blocks** of :data:`PAIR_BLOCK` = 512 rows under ``lax.map`` (they stay in cache): the solid
  rows, in one block of 4 392 rows before this layer, ran 4.2× slower than in blocks of 512
  (colliding rings, float32, one CPU device);
* **the CPU row split**: with several XLA host devices the rows are split into one contiguous
  part per device under ``shard_map`` (:func:`row_mesh`, :class:`split_rows`).

Neighbour phases: a pass lists the phases whose particles take part; the others drop out of its
sums because their m_b (the factor every SPH pair term carries) is selected as 0 from the
neighbour's index range. That is a select per slot, not a separate gather. The main list is Dense
over all phases, so a pass over it visits its rows' slots of other phases too; a pass whose
neighbour phases are a minority of its rows' slots (the interface and rigid–fluid passes) names a
``group`` and reads the phase-group sub-list of the neighbour builder instead
(``neighbors.pair_groups``: exactly those neighbours, K_g slots).
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

GHOST_DISTANCE = 1.0e6  # [m] position of the padding ghost; any value ≫ the box works
PAIR_BLOCK = 512  # rows per lax.map block of a pair pass


# ---- columns and gathers ----------------------------------------------------------------

def pad(field, value=0.0):
    """Append one ghost row to a per-particle field [N, ...] -> [N+1, ...]."""
    ghost = jnp.full((1,) + field.shape[1:], value, field.dtype)
    return jnp.concatenate([field, ghost], axis=0)


def take(column, idx):
    """``column[idx]`` for a padded per-particle column [N+1] and neighbour ids idx [R, K] in
    [0, N]: a gather that skips NumPy's negative-index wrap and the bounds clamp (four integer
    operations per pair and gather, ~6 % of the fluid pair loop); the ids are in range by
    construction (neighbour lists pad with N, the ghost row)."""
    dn = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))
    return jax.lax.gather(column, idx[..., None], dn, slice_sizes=(1,),
                          mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def pair_sums(terms):
    """Σ_b of each per-pair term: tuple of [R, K] -> tuple of [R], as ONE variadic reduction.

    Why: XLA:CPU fuses a reduction with the elementwise work that produces it, but with one
    ``jnp.sum`` per output every [R, K] intermediate shared by two sums (r², F, ρ_b, ...) is
    materialised and streamed through memory again (~15 arrays per block). One reduce with n
    outputs fuses the whole pair computation, gathers included, into one loop nest: the dam-break
    fluid right-hand side ran 0.69× the time of separate sums (20k fluid particles, 2-core CPU).
    """
    return _pair_sums(*terms)


@jax.custom_jvp
def _pair_sums(*terms):
    zeros = tuple(jnp.zeros((), t.dtype) for t in terms)
    return tuple(jax.lax.reduce(terms, zeros, lambda a, b: tuple(x + y for x, y in zip(a, b)), (1,)))


@_pair_sums.defjvp
def _pair_sums_jvp(primals, tangents):
    # The sum is linear: its tangent is the sum of the tangents. Written as plain sums because
    # JAX cannot transpose a variadic reduce (reverse mode through it fails on symbolic zeros).
    return _pair_sums(*primals), tuple(jnp.sum(t, axis=1) for t in tangents)


# ---- pair geometry -------------------------------------------------------------------------

class PairGeometry(NamedTuple):
    """Per-pair geometry of rows a with neighbours b, each [R, K]."""

    dx: tuple  # x_a - x_b per dimension
    r2: jnp.ndarray  # |x_ab|²
    grad: jnp.ndarray  # F = (1/r) dW/dr  so that ∇_a W_ab = x_ab F


def dot(a, b):
    """Σ_d a_d b_d of two per-dimension tuples, without a leading 0 + (which changes XLA's fusion choices)."""
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:]):
        out = out + x * y
    return out


def pair_geometry(kernel, h, dim, pos_rows, pos_pad_cols, idx) -> PairGeometry:
    dx = tuple(pos_rows[:, d:d + 1] - take(pos_pad_cols[d], idx) for d in range(dim))
    r2 = dot(dx, dx)
    return PairGeometry(dx, r2, kernel.grad_factor(r2, h, dim))


def relative_velocity(vel_rows, vel_pad_cols, idx, dim, wall_rows=False):
    """v_a - v_b per dimension; rows with v_a = 0 (walls) skip the row term."""
    if wall_rows:
        return tuple(-take(vel_pad_cols[d], idx) for d in range(dim))
    return tuple(vel_rows[:, d:d + 1] - take(vel_pad_cols[d], idx) for d in range(dim))


# ---- phases --------------------------------------------------------------------------------

def phase_rows(cfg, phases) -> tuple:
    """(start, stop) of a run of contiguous phases (a name or a tuple of names, in phase order)."""
    names = (phases,) if isinstance(phases, str) else tuple(phases)
    ranges = [cfg.phases[p] for p in names]
    for (_, stop), (start, _) in zip(ranges, ranges[1:]):
        if stop != start:
            raise ValueError(f"pair pass rows {names}: phases must be contiguous in {tuple(cfg.phases)}")
    return ranges[0][0], ranges[-1][1]


def phase_mass(cfg, mass):
    """Per-phase particle masses (mass is uniform within a phase), in phase order."""
    return tuple(mass[start] for start, _ in cfg.phases.values())


def select_by_phase(cfg, values, idx):
    """values[phase of idx] for neighbour ids ``idx`` by phase range (``values`` in phase order):
    a select on the index, not a gather. The padding id N gets the last phase's value (its pair
    terms vanish anyway: the ghost is far away)."""
    bounds = [stop for _, stop in cfg.phases.values()]
    out = values[-1]
    for stop, v in zip(bounds[-2::-1], values[-2::-1]):
        out = jnp.where(idx < stop, v, out)
    return out


# ---- the CPU row split ------------------------------------------------------------------------

_MESH = {}


def row_mesh():
    """The 1-D mesh ("rows") over this process's CPU devices when there are several, else None.

    XLA:CPU runs the pair loops on one thread: with the legacy loop emitters (the fast ones here,
    integrate.CPU_COMPILER_OPTIONS) a fusion is not split across cores, and independent loops are
    not run concurrently either. Several host devices (``XLA_FLAGS=
    --xla_force_host_platform_device_count=2``, which the ``jaxsph`` CLI sets to the core count)
    each run on their own thread, so :func:`map_rows` splits the rows over them with shard_map.
    """
    if "mesh" not in _MESH:
        devs = jax.devices()
        cpu = len(devs) > 1 and all(d.platform == "cpu" for d in devs)
        _MESH["mesh"] = jax.sharding.Mesh(np.array(devs), ("rows",)) if cpu else None
    return _MESH["mesh"]


_SPLIT = {"on": False}


class split_rows:
    """Context (trace time) in which :func:`map_rows` splits its rows over the CPU devices; entered
    by ``physics.make_rhs``'s primal only (see there)."""

    def __enter__(self):
        self.before = _SPLIT["on"]
        _SPLIT["on"] = True

    def __exit__(self, *exc):
        _SPLIT["on"] = self.before


def map_rows(fn, row_args, idx, block=None, rows=None, width=None):
    """Apply ``fn(row_args, idx_rows) -> tuple of [R]`` over row blocks with lax.map.

    row_args: tuple of per-row arrays [R, ...]; idx: the neighbour list [N, K] (or a phase-group
    sub-list [R_g, K_g] with rows (0, R_g)); rows: the (start, stop) of idx's rows that ``row_args``
    belong to (default all of idx's rows); width: read only the first
    ``width`` columns of idx (default K). Full blocks go through lax.map, the remainder rows
    through one direct call; outputs are concatenated back to [R]. With several CPU devices the
    rows are split over them (:func:`row_mesh`).

    Why the whole list and not ``idx[start:stop]``: each block reads its rows of ``idx`` with a
    dynamic slice that XLA fuses into the block's pair loop. A sliced (and reshaped) list is a new
    array, i.e. a copy of the list every call: 0.18–0.45 ms of a 20k dam-break step of ~5 ms.
    """
    block = PAIR_BLOCK if block is None else block
    start, stop = (0, idx.shape[0]) if rows is None else rows
    width = idx.shape[1] if width is None else width
    r = stop - start
    mesh = row_mesh()
    # split over the CPU devices when each gets at least two blocks
    if _SPLIT["on"] and mesh is not None and r >= 2 * block * mesh.size:
        return _map_rows_sharded(mesh, fn, row_args, idx, block, start, stop, width)
    return _map_rows_local(fn, row_args, idx, block, start, r, width)


def _map_rows_local(fn, row_args, idx, block, start, r, width):
    """:func:`map_rows` on this thread, for the ``r`` rows of idx from ``start`` (an int, or a
    traced index inside a device's part of :func:`_map_rows_sharded`)."""
    def rows_of_idx(first, count):
        return jax.lax.dynamic_slice_in_dim(idx, first, count)[:, :width]

    nb = r // block
    if nb <= 1:
        return fn(row_args, rows_of_idx(start, r))
    cut = nb * block

    def one_block(i):
        args = tuple(jax.lax.dynamic_slice_in_dim(x, i * block, block) for x in row_args)
        return fn(args, rows_of_idx(start + i * block, block))

    blocked = jax.lax.map(one_block, jnp.arange(nb, dtype=jnp.int32))
    blocked = tuple(o.reshape((cut,) + o.shape[2:]) for o in blocked)
    if cut == r:
        return blocked
    tail = fn(tuple(x[cut:] for x in row_args), rows_of_idx(start + cut, r - cut))
    return tuple(jnp.concatenate([a, b]) for a, b in zip(blocked, tail))


def _map_rows_sharded(mesh, fn, row_args, idx, block, start, stop, width):
    """:func:`map_rows` with the rows split into ``mesh.size`` equal contiguous parts, one per CPU
    device (shard_map). Everything goes in replicated (P(), ``fn``'s closed-over columns included)
    and each device slices its own rows: with a sharded input XLA's partitioner propagated the row
    sharding into the rest of the step and surrounded it with collectives (7.4 ms a step against
    4.8 ms on one device, 20k dam break). The row results come back in one collective over one
    [n_out, rows] array: each device's part in its place in zeros, summed (x + 0 = x exactly).

    Parts have ``per = ceil(r / n)`` rows; where r is not a multiple of n the last part is moved
    back to end at row ``stop`` (so it never reads past the rows given: a phase-group sub-list has
    exactly its R_g rows), and its rows that the part before it also computed are zeroed in it."""
    from jax.sharding import PartitionSpec as P

    n_dev = mesh.size
    r = stop - start
    per = -(-r // n_dev)

    def local(args, idx_all):
        dev = jax.lax.axis_index("rows")
        own = dev * per  # this part's first row (relative to start)
        first = jnp.minimum(own, r - per)  # where it is computed from
        args = tuple(jax.lax.dynamic_slice_in_dim(x, first, per) for x in args)
        mine = jnp.stack(_map_rows_local(fn, args, idx_all, block, start + first, per, width))
        if per * n_dev != r:
            keep = (first + jnp.arange(per)) >= own
            mine = jnp.where(keep.reshape((1, per) + (1,) * (mine.ndim - 2)), mine, jnp.zeros((), mine.dtype))
        full = jnp.zeros((mine.shape[0], r) + mine.shape[2:], mine.dtype)
        return jax.lax.psum(jax.lax.dynamic_update_slice_in_dim(full, mine, first, axis=1), "rows")

    out = jax.shard_map(local, mesh=mesh, in_specs=(P(), P()), out_specs=P(), check_vma=False)(row_args, idx)
    return tuple(out)


# ---- passes as data ---------------------------------------------------------------------------

class Columns:
    """The padded per-particle columns of one right-hand-side evaluation (trace-time object).

    ``position`` and ``velocity`` are always there (one column per dimension); scene fields are
    added by name with :meth:`add` (a field defined on some rows only is spread over all N with
    a fill first, see :meth:`add_rows`). Masses: uniform per phase unless ``gathered_mass``
    (None: ``cfg.per_particle_mass``, coupled and inlet scenes), then one more column."""

    def __init__(self, cfg, position, velocity, mass, gathered_mass=None):
        if gathered_mass is None:
            gathered_mass = cfg.per_particle_mass
        self.cfg = cfg
        self.n = position.shape[0]
        self.dim = position.shape[1]
        self.position = position
        self.velocity = velocity
        self.pos = tuple(pad(position[:, d], GHOST_DISTANCE) for d in range(self.dim))
        self.vel = tuple(pad(velocity[:, d]) for d in range(self.dim))
        self.gathered_mass = gathered_mass
        self.masses = phase_mass(cfg, mass)
        self.mass_column = pad(mass) if gathered_mass else None
        self.fields = {}

    def add(self, name, field, fill=0.0):
        """Register the per-particle scalar ``field`` [N] as the padded column ``name``."""
        self.fields[name] = pad(field, fill)
        return self

    def add_rows(self, name, rows: tuple, values, fill=0.0):
        """Register ``values`` [R] of the rows ``rows`` = (start, stop) as a column over all N
        (the other rows hold ``fill``)."""
        start, stop = rows
        if start == 0 and stop == self.n:
            return self.add(name, values, fill)
        full = jnp.full((self.n,), fill, values.dtype).at[start:stop].set(values)
        return self.add(name, full, fill)

    def neighbour_mass(self, idx, phases):
        """m_b [B, K] of the neighbours ``idx`` with every phase not in ``phases`` at 0."""
        cfg = self.cfg
        if self.gathered_mass:
            m = take(self.mass_column, idx)
            if set(cfg.phases) <= set(phases):
                return m
            keep = tuple(1.0 if p in phases else 0.0 for p in cfg.phases)
            return m * select_by_phase(cfg, keep, idx)
        # Python 0.0 for the phases left out: an array made here would be created inside the
        # row split's shard_map and clash with the replicated columns' sharding
        values = tuple(m if p in phases else 0.0 for p, m in zip(cfg.phases, self.masses))
        return jnp.asarray(select_by_phase(cfg, values, idx), self.masses[0].dtype)


class PairBlock:
    """What a pass's term function sees for one block of B rows: the row fields, the neighbour
    ids [B, K], the pair geometry, the relative velocity v_a − v_b (0 − v_b for rows without a
    velocity), m_b of the pass's neighbour phases, and gathers of any registered column."""

    def __init__(self, columns: Columns, pp: "PairPass", kernel, h, rows: dict, idx):
        self.columns = columns
        self.rows = rows
        self.idx = idx
        dim = columns.dim
        self.geom = pair_geometry(kernel, h, dim, rows["position"], columns.pos, idx)
        self.dv = relative_velocity(rows.get("velocity"), columns.vel, idx, dim, wall_rows=not pp.row_velocity)
        self.m_b = columns.neighbour_mass(idx, pp.neighbours)
        self._pass = pp

    def mass(self, phases):
        """m_b [B, K] counting only ``phases`` (a subset of the pass's neighbours)."""
        if tuple(phases) == tuple(self._pass.neighbours):
            return self.m_b
        return self.columns.neighbour_mass(self.idx, phases)

    def col(self, name):
        """The column ``name`` gathered at the neighbours: [B, K]."""
        return take(self.columns.fields[name], self.idx)

    def row(self, name):
        """The row field ``name`` as [B, 1] (broadcasts against [B, K])."""
        return self.rows[name][:, None]


@dataclasses.dataclass(frozen=True)
class PairPass:
    """One pair loop declared as data.

    name:       for profiles and messages (the pass runs under ``jax.named_call(name)``)
    rows:       the phase (or contiguous run of phases) whose rows the pass computes
    neighbours: the phases whose particles take part (the others' m_b is 0)
    terms:      ``terms(block: PairBlock) -> list of [B, K]`` per-pair terms, summed over b in one
                reduction (:func:`pair_sums`)
    finish:     ``finish(block_rows: dict, sums: tuple of [B]) -> tuple of [B]`` per-row work
                after the sums (default: the sums)
    row_fields: names of the per-row fields the terms read with ``block.row`` / ``block.rows``
                (``position`` and, with ``row_velocity``, ``velocity`` are always there)
    row_velocity: False for rows at rest (dynamic walls: v_a = 0 saves the row term)
    width:      read only the first ``width`` slots of each row (wall rows: their non-wall
                neighbours, ``neighbors.wall_capacity``); None: all K
    block:      rows per lax.map block (None: :data:`PAIR_BLOCK`)
    group:      read the rows' neighbours from the phase-group sub-list of this name
                (``SphNeighbors.groups``, ``neighbors.pair_groups``: the M_g rows with any
                neighbour of the group's phases and exactly those neighbours, [M_g, K_g]) instead
                of the main list; the group's rows must be the pass's rows and its neighbour phases
                cover the pass's (the m_b select stays, one select). The pass computes those rows
                only; the others' outputs are 0, so ``finish`` must map zero sums to zeros (as the
                sums of a row without such neighbours are). None: the main list, all K slots.
    """

    name: str
    rows: tuple
    neighbours: tuple
    terms: Callable
    finish: Optional[Callable] = None
    row_fields: tuple = ()
    row_velocity: bool = True
    width: Optional[int] = None
    block: Optional[int] = None
    group: Optional[str] = None


def pass_list(cfg, pp: PairPass, nbrs):
    """``(list, rows, row_ids)``: the neighbour list the pass ``pp`` reads, the (start, stop) of its
    rows in it, and for a group pass the group's row ids [M_g] (relative to the pass's first row,
    padded with R), else None. ``nbrs``: the SPH–SPH list (``neighbors.SphNeighbors``) or, for a
    pass without a group, its ``idx`` array."""
    start, stop = phase_rows(cfg, pp.rows)
    if pp.group is None:
        return getattr(nbrs, "idx", nbrs), (start, stop), None
    groups = getattr(nbrs, "groups", None)
    if not groups or pp.group not in groups:
        raise ValueError(f"pair pass {pp.name}: no neighbour group {pp.group!r} in this list "
                         f"(groups: {tuple(groups or ())}); pass the SphNeighbors, not its idx")
    from . import neighbors

    _, g_rows, g_phases = next(g for g in neighbors.pair_groups(cfg) if g[0] == pp.group)
    missing = [p for p in pp.neighbours if p in cfg.phases and p not in g_phases]
    if cfg.phase_range(*g_rows) != (start, stop) or missing:
        raise ValueError(f"pair pass {pp.name} (rows {pp.rows}, neighbours {pp.neighbours}): group {pp.group!r} "
                         f"has rows {g_rows} and neighbours {g_phases}")
    g = groups[pp.group]
    return g.idx, (0, g.idx.shape[0]), g.rows


def run_pass(cfg, kernel, pp: PairPass, columns: Columns, row_values: dict, nbrs):
    """Run the pass ``pp`` over its rows: a tuple of [R] outputs (R = the rows' count).

    ``row_values`` maps each of ``pp.row_fields`` to its values on the pass's rows, [R] or [R, c]
    (position and velocity are taken from ``columns``). ``nbrs``: the SPH–SPH list
    (``neighbors.SphNeighbors``; needed for a pass with a ``group``) or its ``idx`` [N, K]."""
    start, stop = phase_rows(cfg, pp.rows)
    idx, list_rows, row_ids = pass_list(cfg, pp, nbrs)
    names = ("position",) + (("velocity",) if pp.row_velocity else ()) + tuple(pp.row_fields)
    base = {"position": columns.position[start:stop], "velocity": columns.velocity[start:stop]}
    args = tuple(base[k] if k in base else row_values[k] for k in names)
    if row_ids is not None:
        # the group's rows only; a padding id (R) is clipped to the last row, whose neighbours there
        # are all the ghost (zero sums), and its outputs are dropped below
        args = tuple(jnp.take(x, row_ids, axis=0, mode="clip") for x in args)
    h = cfg.h

    def block_fn(block_args, idx_rows):
        rows = dict(zip(names, block_args))
        blk = PairBlock(columns, pp, kernel, h, rows, idx_rows)
        sums = pair_sums(pp.terms(blk))
        return tuple(sums) if pp.finish is None else tuple(pp.finish(rows, sums))

    with jax.named_scope(pp.name):
        out = map_rows(block_fn, args, idx, pp.block, rows=list_rows, width=pp.width)
        if row_ids is None:
            return out
        r = stop - start
        return tuple(jnp.zeros((r,) + o.shape[1:], o.dtype).at[row_ids].set(o, mode="drop") for o in out)
