"""Phase-group sub-lists of the SPH–SPH list: for a pair pass whose neighbour phases are a small
minority of its rows' slots (the fluid rows' solid neighbours at an interface), a compacted list
holding exactly those neighbours, so the pass's work is ∝ its own capacity K_g, not K.

A group is ``(name, row_phases, neighbour_phases)``, decided from the config (:func:`pair_groups`);
its sub-list ``SphNeighbors.groups[name]`` is ``[R_g, K_g]`` int32, padded with N: row i is the
main list's row ``start_g + i`` (``start_g`` the first row of the row phases) with only the
neighbours of the neighbour phases, in slot order (the package's row compaction, :mod:`.compact`).
Sub-lists are rebuilt with the main list (inside its compiled update), so the Verlet test of the
main list covers them (they are subsets of it). A row with more than K_g such neighbours sets the
overflow bit ``SPH_GROUP_ROWS``; the reallocation grows that group's capacity.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .capacity import GROWTH, SPH_HEADROOM, _round_up
from .compact import _compact
from .lists import SPH_GROUP_ROWS, _flag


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


def _group_list(cfg, group, idx, capacity: int):
    """Sub-list of ``group`` from the main list ``idx`` [N, K]: ``(sub [R_g, capacity], count [R_g])``."""
    _, rows, nbr_phases = group
    a, b = cfg.phase_range(*rows)
    sub = idx[a:b]
    mask = jnp.zeros(sub.shape, bool)
    for p in nbr_phases:
        lo, hi = cfg.phase_range(p)
        if hi > lo:
            mask = mask | ((sub >= lo) & (sub < hi))
    return _compact(mask, sub, capacity, idx.shape[0])


def _build_groups(cfg, idx, caps: dict):
    """Every group's sub-list at capacities ``caps`` (name -> K_g): ``(groups dict, counts dict)``.
    Jit-safe."""
    groups, counts = {}, {}
    for g in pair_groups(cfg):
        groups[g[0]], counts[g[0]] = _group_list(cfg, g, idx, caps[g[0]])
    return groups, counts


@functools.partial(jax.jit, static_argnames=("cfg",))
def _group_counts(cfg, idx):
    """Each group row's count of group neighbours in ``idx`` (host helper): name -> [R_g]."""
    return {g[0]: _group_list(cfg, g, idx, 1)[1] for g in pair_groups(cfg)}


def group_needs(cfg, idx_all) -> dict:
    """name -> the largest count of a group row's group neighbours in a list ``idx_all`` holding
    every pair (host side; 0 for a group without rows)."""
    return {k: int(jnp.max(v)) if v.shape[0] else 0 for k, v in _group_counts(cfg, idx_all).items()}


def group_capacities(nbrs) -> dict:
    """name -> K_g of a list's sub-lists."""
    return {k: int(v.shape[-1]) for k, v in nbrs.groups.items()}


def default_capacity(occupancy: int, headroom: float = SPH_HEADROOM) -> int:
    """K_g for a group whose rows have at most ``occupancy`` group neighbours now: as for K,
    ``ceil(headroom × occupancy) + 2`` rounded up to ``K_MULTIPLE``."""
    return _round_up(int(math.ceil(headroom * occupancy)) + 2)


def with_groups(cfg, nbrs, caps: dict | None = None, headroom: float = SPH_HEADROOM):
    """``nbrs`` (an SphNeighbors) with its sub-lists built from its ``idx`` (host side, at
    allocation): at ``caps`` (name -> K_g; missing names or None: the default headroom over the
    current occupancy), each raised to what ``idx`` needs. A list whose ``idx`` dropped pairs (an
    overflowed allocation) keeps its overflow code."""
    if not pair_groups(cfg):
        return nbrs._replace(groups={})
    caps = dict(caps or {})
    need = group_needs(cfg, nbrs.idx)
    # a group with no pair yet (the jet still above the copper) would get the bare minimum and
    # overflow, recompiling the first chunk, when the phases meet: it starts at a flat interface's
    # occupancy instead, half a kernel support, π (2h/dx)² / 2 (10 at h = 1.25 dx)
    contact = int(math.ceil(0.5 * math.pi * (2.0 * cfg.h / cfg.dx) ** 2))
    full = {k: max(int(caps[k]) if caps.get(k) is not None else default_capacity(n if n else contact, headroom), n, 1)
            for k, n in need.items()}
    groups, _ = _build_groups_jit(cfg, nbrs.idx, tuple(sorted(full.items())))
    return nbrs._replace(groups=groups)


@functools.partial(jax.jit, static_argnames=("cfg", "caps"))
def _build_groups_jit(cfg, idx, caps: tuple):
    return _build_groups(cfg, idx, dict(caps))


def rebuild_groups(cfg, idx, groups: dict):
    """Jit-safe: the sub-lists rebuilt from a fresh main list ``idx`` at the capacities of
    ``groups`` (the previous sub-lists), and ``[] int32`` SPH_GROUP_ROWS where a row overflowed."""
    if not groups:
        return groups, jnp.zeros((), jnp.int32)
    new, counts = _build_groups(cfg, idx, {k: v.shape[-1] for k, v in groups.items()})
    over = functools.reduce(jnp.logical_or, [jnp.any(c > new[k].shape[-1]) for k, c in counts.items()])
    return new, _flag(over, SPH_GROUP_ROWS)


def grown_capacities(nbrs, seen_needs: list, growth: float = GROWTH) -> dict:
    """After an overflow (host side): each group's K_g, grown to ``growth`` × its need where one of
    ``seen_needs`` (dicts as :func:`group_needs` returns) exceeds it. If the list's code has
    SPH_GROUP_ROWS but no position checked needs more than a capacity (the overflowing build lay
    between them), every group grows to ``growth`` × (K_g + 1), so a recompute always makes progress."""
    caps = group_capacities(nbrs)
    need = {k: max([c] + [n.get(k, 0) for n in seen_needs]) for k, c in caps.items()}
    out = {k: (_round_up(int(math.ceil(growth * need[k]))) if need[k] > c else c) for k, c in caps.items()}
    code = int(np.bitwise_or.reduce(np.asarray(nbrs.overflow, np.int64).ravel(), initial=0))
    if code & SPH_GROUP_ROWS and out == caps:
        out = {k: _round_up(int(math.ceil(growth * (c + 1)))) for k, c in caps.items()}
    return out
