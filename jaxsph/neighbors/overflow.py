"""Overflow: whether a list ran out of capacity (:func:`overflowed`, jit-safe; the bits of the lists'
int32 codes, :mod:`.lists`) and, on the host, what ran out (:func:`describe_overflow`: the list,
the need and the capacity, the need computed from positions as the reallocation does)."""
from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from .capacity import wall_capacity
from .cells import _self_list_need_at
from .dem import _dem_search
from .jax_md_sph import _jax_md_needs
from .groups import group_capacities, group_row_capacities, pair_groups, seen_needs_max
from .lists import (DEM_CELLS, DEM_ROWS, POINT_CELLS, POINT_ROWS, SPH_CELLS, SPH_GROUP_ROWS, SPH_ROWS, SPH_WALL_ROWS,
                    DemNeighbors, PointNeighbors, SceneNeighbors, SphNeighbors)
from .points import _point_needs
from .sph import group_needs_at
from .strips import _strip_needs

SPH_LIST, POINT_LIST, DEM_LIST = "SPH–SPH list", "SPH-to-points list", "DEM–DEM list"


def overflow_code(nbrs) -> jnp.ndarray:
    """[] int32: the OR of the overflow codes of a :class:`SceneNeighbors`' lists (or one list's
    code); 0 when nothing ran out. Batched lists give one code per member."""
    if isinstance(nbrs, SceneNeighbors):
        codes = [x.overflow for x in nbrs if x is not None]
        return functools.reduce(jnp.bitwise_or, codes, jnp.zeros((), jnp.int32))
    return nbrs.overflow


def overflowed(nbrs) -> jnp.ndarray:
    """True if a list (or its cell list) ran out of capacity since allocation: any list of a
    :class:`SceneNeighbors`, or one list."""
    return overflow_code(nbrs) != 0


def _scene(nbrs) -> SceneNeighbors:
    if isinstance(nbrs, SceneNeighbors):
        return nbrs
    if isinstance(nbrs, SphNeighbors):
        return SceneNeighbors(nbrs, None, None)
    if isinstance(nbrs, PointNeighbors):
        return SceneNeighbors(None, nbrs, None)
    if isinstance(nbrs, DemNeighbors):
        return SceneNeighbors(None, None, nbrs)
    raise TypeError(f"describe_overflow: not a neighbour list: {type(nbrs).__name__}")


def _code(lst) -> int:
    return int(np.bitwise_or.reduce(np.asarray(lst.overflow, np.int64).ravel(), initial=0))


def _clause(list_name: str, what: str, need: int, unit: str, cap_name: str, cap: int, note: str = "") -> str:
    """``"<list>: <what> needs <need> <unit>, <cap_name> = <cap>"``; when the positions checked need
    no more than the capacity (the overflowing build lay between them), says so."""
    if need > cap:
        return f"{list_name}: {what} needs {need} {unit}, {cap_name} = {cap}{note}"
    return (f"{list_name}: {what} needed more {unit} than its {cap_name} = {cap}{note} at a build between the "
            f"positions checked (at most {need} there)")


def describe_overflow(cfg, nbrs, states=None) -> str:
    """What ran out, decoded from the overflow codes of ``nbrs`` (one scene's :class:`SceneNeighbors`,
    not a batch, or one list; host side): one clause per set bit naming the list, the need and the
    capacity, e.g. ``"SPH–SPH list: a row needs 53 neighbours, capacity K = 48"``, joined by ``"; "``.

    The needs are computed on the host at the positions of ``states`` (e.g. a chunk's start and
    its overflowed end; the largest over them), by default at each list's last build positions.
    ``""`` when nothing overflowed."""
    nbrs = _scene(nbrs)
    states = None if states is None else list(states)
    clauses = []
    sph, pts, dem = nbrs
    if sph is not None and _code(sph):
        code = _code(sph)
        k, cell_cap = int(sph.idx.shape[-1]), int(sph.cells.cell_capacity)
        positions = [sph.reference] if states is None else [s.position for s in states]
        if cfg.sph_search == "jax_md":
            needs = [_jax_md_needs(cfg, cell_cap, p) for p in positions]
        else:
            needs = [_strip_needs(cfg, p) for p in positions]
        rows, walls, cells = (max(n[i] for n in needs) for i in range(3))
        if code & SPH_ROWS:
            clauses.append(_clause(SPH_LIST, "a row", rows, "neighbours", "capacity K", k))
        if code & SPH_WALL_ROWS:
            clauses.append(_clause(SPH_LIST, "a dynamic-wall row", walls, "non-wall neighbours",
                                   "capacity wall_capacity(K)", wall_capacity(k), f" (K = {k})"))
        if code & SPH_GROUP_ROWS:  # the groups whose need exceeds K_g or M_g; all if none does (a build between)
            gneeds = [group_needs_at(cfg, p) for p in positions]
            caps, row_caps = group_capacities(sph), group_row_capacities(sph)
            need, need_rows = seen_needs_max(caps, gneeds)
            over_k = [g for g in caps if need[g] > caps[g]]
            over_m = [g for g in caps if need_rows[g] > row_caps[g]]
            if not over_k and not over_m:
                over_k = list(caps)
            for name, rows_g, nbr_phases in pair_groups(cfg):
                if name in over_k:
                    clauses.append(_clause(SPH_LIST, f"a row of group {name} ({'+'.join(rows_g)} rows)", need[name],
                                           f"{'+'.join(nbr_phases)} neighbours", "capacity K_g", caps[name]))
                if name in over_m:
                    clauses.append(_clause(SPH_LIST, f"group {name}", need_rows[name],
                                           f"{'+'.join(rows_g)} rows with {'+'.join(nbr_phases)} neighbours",
                                           "row capacity M_g", row_caps[name]))
        if code & SPH_CELLS:
            if cfg.sph_search == "jax_md":
                clauses.append(_clause(SPH_LIST, "a cell", cells, "particle slots", "cell capacity", cell_cap))
            else:
                clauses.append(_clause(SPH_LIST, "a particle", cells, "candidate slots", "candidate capacity",
                                       cell_cap))
    if pts is not None and _code(pts):
        code = _code(pts)
        k, cell_cap = int(pts.idx.shape[-1]), int(pts.cells.cell_capacity)
        pairs = ([(pts.ref_sph, pts.ref_points)] if states is None
                 else [(s.position, s.dem.position) for s in states])
        needs = [_point_needs(cfg, cell_cap, a, b) for a, b in pairs]
        rows, cells = (max(n[i] for n in needs) for i in range(2))
        if code & POINT_ROWS:
            clauses.append(_clause(POINT_LIST, "a point", rows, "SPH neighbours", "capacity Kc", k))
        if code & POINT_CELLS:
            clauses.append(_clause(POINT_LIST, "a cell", cells, "SPH particle slots", "cell capacity", cell_cap))
    if dem is not None and _code(dem):
        code = _code(dem)
        k, cell_cap = int(dem.idx.shape[-1]), int(dem.cells.cell_capacity)
        positions = [dem.reference] if states is None else [s.dem.position for s in states]
        needs = [_self_list_need_at(cfg, _dem_search(cfg), cell_cap, p)[:2] for p in positions]
        rows, cells = (max(n[i] for n in needs) for i in range(2))
        if code & DEM_ROWS:
            clauses.append(_clause(DEM_LIST, "a disk", rows, "neighbours", "capacity K", k))
        if code & DEM_CELLS:
            clauses.append(_clause(DEM_LIST, "a cell", cells, "disk slots", "cell capacity", cell_cap))
    return "; ".join(clauses)
