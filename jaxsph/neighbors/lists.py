"""The list types: one per search (:class:`SphNeighbors`, :class:`PointNeighbors`,
:class:`DemNeighbors`) and what a scene carries (:class:`SceneNeighbors`). All are pytrees of
arrays with static capacities (their shapes), so a list is a carry of the compiled step."""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp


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


class SceneNeighbors(NamedTuple):
    """The lists of a scene, one value whatever the scene (what ``allocate`` returns and the step
    carries): SPH–SPH at 2h, SPH-to-disk at 2h_c (coupling, solid–abrasive contact) and disk–disk
    (pair contacts); each ``None`` when the scene has no use for it (all three for e.g. one dry
    disk)."""

    sph: Optional[SphNeighbors]
    points: Optional[PointNeighbors]
    dem: Optional[DemNeighbors]
