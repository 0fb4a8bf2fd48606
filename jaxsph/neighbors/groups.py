"""Phase-group sub-lists of the SPH–SPH list: for a pair pass whose neighbour phases are a small
minority of its rows' slots (the fluid rows' solid neighbours at an interface), a compacted list
holding exactly those neighbours, so the pass's work is ∝ its own capacity K_g, not K.

A group is ``(name, row_phases, neighbour_phases)``, decided from the config (:func:`pair_groups`);
its sub-list ``SphNeighbors.groups[name]`` is a :class:`GroupList`: the rows of the row phases that
have any neighbour of the neighbour phases (``rows [M_g]``, relative to ``start_g``, the first row
of the row phases) and, for each, exactly those neighbours in slot order (``idx [M_g, K_g]``,
padded with N; the package's row compaction, :mod:`.compact`). Sub-lists are rebuilt with the main
list (inside its compiled update), so the Verlet test of the main list covers them (they are
subsets of it). A row with more than K_g such neighbours, or more than M_g rows with any, sets the
overflow bit ``SPH_GROUP_ROWS``; the reallocation grows that group's capacity.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .capacity import GROWTH, SPH_HEADROOM, _round_up
from .compact import _compact
from .lists import SPH_GROUP_ROWS, _flag

ROW_HEADROOM = 1.25  # default M_g: 1.25 × the rows that can touch (default_row_capacity)
ROW_GROWTH = 1.5  # M_g after an overflow: the rows seen × ROW_GROWTH (an interface spreads)


def pair_groups(cfg) -> tuple:
    """The static groups of a scene: ``((name, row_phases, neighbour_phases), ...)``.

    With water and a solid: ``fluid_solid`` (fluid rows, solid and support neighbours: the
    interface stage's fluid rows) and ``solid_fluid`` (the reverse); with rigid bodies and water
    ``rigid_fluid`` (the rigid loads' fluid pass). None otherwise, so scenes without those pairings
    carry and build nothing more. The conditions are the stages' own (``stages.interface.active``,
    ``stages.rigid``'s ``with_fluid``), plus non-empty phases."""
    fm = cfg.physics.fluid
    if fm is None or cfg.n_fluid == 0:
        return ()
    out = []
    if cfg.physics.solid is not None and cfg.n_solid_all > 0:
        out.append(("fluid_solid", ("fluid",), ("solid", "support")))
        out.append(("solid_fluid", ("solid", "support"), ("fluid",)))
    if cfg.physics.rigid is not None and cfg.n_rigid > 0:
        out.append(("rigid_fluid", ("rigid",), ("fluid",)))
    return tuple(out)


def group_names(cfg) -> tuple:
    """Names of :func:`pair_groups` (the keys of ``SphNeighbors.groups``), in order."""
    return tuple(name for name, _, _ in pair_groups(cfg))


def group_rows(cfg, name: str) -> tuple:
    """(start, stop) in the SPH arrays of the rows of group ``name``."""
    for g, rows, _ in pair_groups(cfg):
        if g == name:
            return cfg.phase_range(*rows)
    raise KeyError(f"neighbour group {name!r}: the scene's groups are {group_names(cfg)}")


class GroupList(NamedTuple):
    """One phase-group sub-list, compacted over its rows as well as its slots.

    rows  [M_g]      int32 the group rows (0 = the first row of the row phases) that have at least
                     one group neighbour, ascending, padded with R_g (the row count)
    idx   [M_g, K_g] int32 their group neighbours, in the main list's slot order, padded with N;
                     a padding row holds only N

    Why the rows too: at an interface only the rows near the other phase have a group neighbour
    (the copper's surface rows, the water touching it: ~10 % of the rows in awj_impact), and a
    pass over all R_g rows spent the rest on empty rows (the two interface passes took 0.47 and
    0.31 ms of a 3 ms jet step, thread time)."""

    rows: jnp.ndarray
    idx: jnp.ndarray


def _group_mask(cfg, group, idx):
    """The group rows of the main list ``idx`` [N, K] and which of their slots hold a neighbour of
    the group's phases: ``(sub [R_g, K], mask [R_g, K])``."""
    _, rows, nbr_phases = group
    a, b = cfg.phase_range(*rows)
    sub = idx[a:b]
    mask = jnp.zeros(sub.shape, bool)
    for p in nbr_phases:
        lo, hi = cfg.phase_range(p)
        if hi > lo:
            mask = mask | ((sub >= lo) & (sub < hi))
    return sub, mask


def _group_list(cfg, group, idx, capacity: int, row_capacity: int):
    """Sub-list of ``group`` from the main list ``idx`` [N, K]: ``(GroupList [M_g = row_capacity,
    K_g = capacity], count [R_g])``, count the group-neighbour count of every group row."""
    sub, mask = _group_mask(cfg, group, idx)
    n, r_g = idx.shape[0], sub.shape[0]
    count = jnp.sum(mask, axis=1, dtype=jnp.int32)
    # the rows with a group neighbour, in order (padding R_g); a padding row reads row R_g - 1 with
    # an all-False mask, so it holds only N
    active = jnp.nonzero(count > 0, size=row_capacity, fill_value=r_g)[0].astype(jnp.int32)
    safe = jnp.minimum(active, r_g - 1)
    real = (active < r_g)[:, None]
    sub_idx, _ = _compact(mask[safe] & real, sub[safe], capacity, n)
    return GroupList(active, sub_idx), count


def _build_groups(cfg, idx, caps: dict):
    """Every group's sub-list at capacities ``caps`` (name -> (K_g, M_g)): ``(groups dict, counts
    dict)``. Jit-safe."""
    groups, counts = {}, {}
    for g in pair_groups(cfg):
        groups[g[0]], counts[g[0]] = _group_list(cfg, g, idx, *caps[g[0]])
    return groups, counts


@functools.partial(jax.jit, static_argnames=("cfg",))
def _group_counts(cfg, idx):
    """Each group row's count of group neighbours in ``idx`` (host helper): name -> [R_g]."""
    return {g[0]: jnp.sum(_group_mask(cfg, g, idx)[1], axis=1, dtype=jnp.int32) for g in pair_groups(cfg)}


def group_needs(cfg, idx_all) -> dict:
    """name -> (the largest count of a group row's group neighbours, the number of group rows
    with any) in a list ``idx_all`` holding every pair (host side; (0, 0) for a group without
    rows)."""
    out = {}
    for k, v in _group_counts(cfg, idx_all).items():
        out[k] = (int(jnp.max(v)), int(jnp.sum(v > 0))) if v.shape[0] else (0, 0)
    return out


def seen_needs_max(names, seen_needs: list) -> tuple:
    """``(need, need_rows)``: name -> the largest K_g and M_g need over ``seen_needs`` (dicts as
    :func:`group_needs` returns; 0 where a dict lacks the name)."""
    need = {k: max([0] + [n.get(k, (0, 0))[0] for n in seen_needs]) for k in names}
    need_rows = {k: max([0] + [n.get(k, (0, 0))[1] for n in seen_needs]) for k in names}
    return need, need_rows


def group_capacities(nbrs) -> dict:
    """name -> K_g of a list's sub-lists."""
    return {k: int(v.idx.shape[-1]) for k, v in nbrs.groups.items()}


def group_row_capacities(nbrs) -> dict:
    """name -> M_g, the rows a sub-list holds."""
    return {k: int(v.rows.shape[-1]) for k, v in nbrs.groups.items()}


def default_capacity(occupancy: int, headroom: float = SPH_HEADROOM) -> int:
    """K_g for a group whose rows have at most ``occupancy`` group neighbours now: as for K,
    ``ceil(headroom × occupancy) + 2`` rounded up to ``K_MULTIPLE``."""
    return _round_up(int(math.ceil(headroom * occupancy)) + 2)


def _surface_rows(cfg, position, phases) -> int:
    """How many particles fit within the search radius of the surface of the bounding box of
    ``phases`` (host side): (box surface / dx^(d−1)) × ceil(cutoff / dx). An interface between two
    phases lies on the surface of each one's region, so no more rows than this can see the other
    phase at lattice spacing, whatever the phases do later."""
    a, b = cfg.phase_range(*phases)
    if b <= a:
        return 0
    p = np.asarray(position[a:b], float)
    ext = np.maximum(p.max(axis=0) - p.min(axis=0), cfg.dx)
    dim = p.shape[1]
    if dim == 2:  # the box's perimeter
        area = 2.0 * (ext[0] + ext[1])
    else:
        area = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2])
    return int(math.ceil(area / cfg.dx ** (dim - 1) * math.ceil(cfg.cutoff / cfg.dx)))


def default_row_capacity(cfg, group, position, need_rows: int) -> int:
    """M_g for ``group`` at ``position`` with ``need_rows`` rows in contact now: ``ROW_HEADROOM`` ×
    the larger of that and the surface bound of the smaller of its two phase regions
    (:func:`_surface_rows`: the rows that touch lie within the search radius of both regions'
    surfaces; it covers an interface that has not formed yet, the jet above the copper), rounded
    up to ``K_MULTIPLE``; at most R_g (all the rows: no overflow possible). A region that grows
    past its box (a spreading film) can overflow M_g: the chunk is then recomputed with more."""
    _, rows, nbr_phases = group
    a, b = cfg.phase_range(*rows)
    bound = min(_surface_rows(cfg, position, rows), _surface_rows(cfg, position, nbr_phases))
    return min(_round_up(int(math.ceil(ROW_HEADROOM * max(need_rows, bound)))), b - a)


def with_groups(cfg, nbrs, caps: dict | None = None, headroom: float = SPH_HEADROOM, row_caps: dict | None = None):
    """``nbrs`` (an SphNeighbors) with its sub-lists built from its ``idx`` (host side, at
    allocation): at ``caps`` (name -> K_g) and ``row_caps`` (name -> M_g); missing names or None:
    the defaults (:func:`default_capacity` over the current occupancy, :func:`default_row_capacity`),
    each raised to what ``idx`` needs. A list whose ``idx`` dropped pairs (an overflowed
    allocation) keeps its overflow code."""
    if not pair_groups(cfg):
        return nbrs._replace(groups={})
    caps, row_caps = dict(caps or {}), dict(row_caps or {})
    need = group_needs(cfg, nbrs.idx)
    # a group with no pair yet (the jet still above the copper) would get the bare minimum and
    # overflow, recompiling the first chunk, when the phases meet: it starts at a flat interface's
    # occupancy instead, half a kernel support, π (2h/dx)² / 2 (10 at h = 1.25 dx)
    contact = int(math.ceil(0.5 * math.pi * (2.0 * cfg.h / cfg.dx) ** 2))
    full = {}
    for g in pair_groups(cfg):
        name = g[0]
        n_k, n_rows = need[name]
        k_g = int(caps[name]) if caps.get(name) is not None else default_capacity(n_k if n_k else contact, headroom)
        m_g = (int(row_caps[name]) if row_caps.get(name) is not None
               else default_row_capacity(cfg, g, nbrs.reference, n_rows))
        full[name] = (max(k_g, n_k, 1), max(m_g, n_rows, 1))
    groups, _ = _build_groups_jit(cfg, nbrs.idx, tuple(sorted(full.items())))
    return nbrs._replace(groups=groups)


@functools.partial(jax.jit, static_argnames=("cfg", "caps"))
def _build_groups_jit(cfg, idx, caps: tuple):
    return _build_groups(cfg, idx, dict(caps))


def rebuild_groups(cfg, idx, groups: dict):
    """Jit-safe: the sub-lists rebuilt from a fresh main list ``idx`` at the capacities of
    ``groups`` (the previous sub-lists), and ``[] int32`` SPH_GROUP_ROWS where a row has more group
    neighbours than K_g or more rows than M_g have any."""
    if not groups:
        return groups, jnp.zeros((), jnp.int32)
    new, counts = _build_groups(cfg, idx, {k: (v.idx.shape[-1], v.rows.shape[-1]) for k, v in groups.items()})
    over = functools.reduce(jnp.logical_or, [jnp.any(c > new[k].idx.shape[-1]) | (jnp.sum(c > 0) > new[k].rows.shape[-1])
                                             for k, c in counts.items()])
    return new, _flag(over, SPH_GROUP_ROWS)


def grown_capacities(nbrs, seen_needs: list, growth: float = GROWTH) -> tuple:
    """After an overflow (host side): ``(caps, row_caps)``, each group's K_g and M_g grown to
    ``growth`` × its need where one of ``seen_needs`` (dicts as :func:`group_needs` returns)
    exceeds it (M_g: ROW_GROWTH). If the list's code has SPH_GROUP_ROWS but no position checked
    needs more than a capacity (the overflowing build lay between them), every group grows both, so
    a recompute always makes progress."""
    caps, row_caps = group_capacities(nbrs), group_row_capacities(nbrs)
    need, need_rows = seen_needs_max(caps, seen_needs)
    out = {k: (_round_up(int(math.ceil(growth * need[k]))) if need[k] > c else c) for k, c in caps.items()}
    out_rows = {k: (_round_up(int(math.ceil(ROW_GROWTH * need_rows[k]))) if need_rows[k] > c else c)
                for k, c in row_caps.items()}
    code = int(np.bitwise_or.reduce(np.asarray(nbrs.overflow, np.int64).ravel(), initial=0))
    if code & SPH_GROUP_ROWS and out == caps and out_rows == row_caps:
        out = {k: _round_up(int(math.ceil(growth * (c + 1)))) for k, c in caps.items()}
        out_rows = {k: _round_up(int(math.ceil(ROW_GROWTH * (c + 1)))) for k, c in row_caps.items()}
    return out, out_rows
