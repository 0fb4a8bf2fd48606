"""The list types: one per search (:class:`SphNeighbors`, :class:`PointNeighbors`,
:class:`DemNeighbors`) and what a scene carries (:class:`SceneNeighbors`). All are pytrees of
arrays with static capacities (their shapes), so a list is a carry of the compiled step."""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp

# ---- overflow codes --------------------------------------------------------------------
# Each list carries an int32 ``overflow`` code: 0 while every build since allocation fitted, else a
# bit per capacity that ran out. The bits are distinct across the lists, so the codes of a scene's
# lists OR into one code that still names each (``overflow.overflow_code``; decoded on the host by
# ``overflow.describe_overflow``).
SPH_ROWS = 1 << 0  # SPH–SPH: a (non-wall) row has more neighbours than K
SPH_WALL_ROWS = 1 << 1  # SPH–SPH: a dynamic-wall row has more non-wall neighbours than wall_capacity(K)
SPH_CELLS = 1 << 2  # SPH–SPH: more candidates than the strips' candidate capacity (jax-md: a full cell)
POINT_ROWS = 1 << 3  # SPH-to-points: a point has more SPH neighbours than Kc
POINT_CELLS = 1 << 4  # SPH-to-points: a cell of the SPH particles' cell list is full
DEM_ROWS = 1 << 5  # DEM–DEM: a disk has more neighbours than K
DEM_CELLS = 1 << 6  # DEM–DEM: a cell of the disks' cell list is full
SPH_GROUP_ROWS = 1 << 7  # SPH–SPH: a phase-group sub-list row has more group neighbours than K_g, or more rows than M_g have any


def _flag(condition, bit: int):
    """[] int32: ``bit`` where ``condition`` ([] bool) holds, else 0."""
    return jnp.where(condition, jnp.int32(bit), jnp.int32(0)).astype(jnp.int32)


class SphNeighbors(NamedTuple):
    """SPH–SPH Dense list at radius 2h + skin.

    idx        [N, K] int32 neighbour ids (self excluded), padded with N; dynamic-wall rows hold
               only their non-wall neighbours, in the first ``wall_capacity(K)`` slots
    cells      :class:`StripCells`: the candidate capacity of the builds and their overflow bit
    reference  [N, d] positions at the last build (Verlet criterion)
    overflow   []     int32 code: SPH_ROWS | SPH_WALL_ROWS | SPH_CELLS | SPH_GROUP_ROWS, the
                      capacities that ran out since allocation (0: none)
    rebuilds   []     int32: how many times the list was rebuilt since allocation
    groups     dict   name -> ``groups.GroupList`` (rows [M_g], idx [M_g, K_g]), the phase-group
                      sub-list (:mod:`.groups`) of each group of ``groups.pair_groups(cfg)``: the
                      rows with any neighbour of the group's neighbour phases (row i = main row
                      start_g + i) and only those neighbours, in slot order, padded with N;
                      rebuilt with ``idx``. Empty for scenes without such groups.
    """

    idx: jnp.ndarray
    cells: object
    reference: jnp.ndarray
    overflow: jnp.ndarray
    rebuilds: jnp.ndarray
    groups: dict = {}  # never mutated: replaced with ``_replace``


class PointNeighbors(NamedTuple):
    """SPH particles within 2h_c + skin of each point.

    idx            [M, Kc] int32 SPH indices, padded with N
    cells          jax-md CellList of the SPH positions (cell size >= 2h_c + skin)
    ref_sph        [N, d]  SPH positions at the last build
    ref_points     [M, d]  point positions at the last build
    overflow       []      int32 code: POINT_ROWS | POINT_CELLS, what ran out since allocation
    """

    idx: jnp.ndarray
    cells: object
    ref_sph: jnp.ndarray
    ref_points: jnp.ndarray
    overflow: jnp.ndarray


class DemNeighbors(NamedTuple):
    """DEM disks within ``dem.pair_cutoff`` + skin of each disk (self excluded).

    idx        [M, K] int32 disk ids, padded with M. The tangential spring history
               ``state.dem.pair_spring [M, K]`` is aligned with these slots (``dem.realign_springs``).
    cells      jax-md CellList of the disk positions at the last build
    reference  [M, 2] disk positions at the last build
    overflow   []     int32 code: DEM_ROWS | DEM_CELLS, what ran out since allocation
    """

    idx: jnp.ndarray
    cells: object
    reference: jnp.ndarray
    overflow: jnp.ndarray


class SceneNeighbors(NamedTuple):
    """The lists of a scene, one value whatever the scene (what ``allocate`` returns and the step
    carries): SPH–SPH at 2h, SPH-to-disk at 2h_c (coupling, solid–abrasive contact) and disk–disk
    (pair contacts); each ``None`` when the scene has no use for it (all three for e.g. one dry
    disk)."""

    sph: Optional[SphNeighbors]
    points: Optional[PointNeighbors]
    dem: Optional[DemNeighbors]
