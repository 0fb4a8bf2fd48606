"""Neighbour searches.

Three searches:

* **SPH–SPH** at radius 2h + skin: a Dense list ``idx [N, K]`` (padded with N)
  built from the cell-sorted particle order on a grid of cells of side >= (2h + skin)/2
  (:mod:`.strips`; no jax-md). It is rebuilt inside the compiled step only when a pair
  within 2h could be missing (Verlet skin, on relative displacements: :mod:`.stale`).
  ``cfg.sph_search = "jax_md"`` builds it on jax-md's cell list instead (:mod:`.jax_md_sph`).
* **SPH-to-points** at radius 2h_c + skin: for a point set (DEM particle
  centres) the SPH particles within reach, ``idx [M, Kc]`` (padded with N; :mod:`.points`).
  jax-md has no cross list, so we query a jax-md cell list of the SPH positions (cell size
  >= 2h_c + skin) with the points' cells and their 3^d neighbours (:mod:`.cells`).
* **DEM–DEM** on a jax-md cell list of the disks (:mod:`.dem`).

A scene carries one :class:`SceneNeighbors` ``(sph, points, dem)``, each list ``None`` when
unused (:mod:`.scene`: allocate, update, reallocate, capacities).

Overflow (more neighbours than the capacity K, or more candidates than a cell
buffer holds) never drops a pair silently: it sets a bit of the list's int32 overflow code
(one bit per list and capacity: ``SPH_ROWS``, ``SPH_WALL_ROWS``, ``SPH_CELLS``, ``POINT_ROWS``,
``POINT_CELLS``, ``DEM_ROWS``, ``DEM_CELLS``, ``SPH_GROUP_ROWS``) that the host checks once per scan chunk
(:func:`overflowed`), and the driver recomputes the chunk with more capacity (:mod:`.capacity`:
the headroom and growth rules); :func:`describe_overflow` names the list, the need and the
capacity.

Layout choice (measured on a 2-core CPU, see docs/design.md §4): Dense [N, K]
with every scalar field gathered into its own [N, K] array. The gathers live
in the terms' helpers, so a Sparse layout could be swapped in here alone.

Phase-group sub-lists (:mod:`.groups`): for the pairings where a pass's neighbour phases are a
minority of its rows' slots (fluid rows at a solid, solid rows, rigid rows), ``SphNeighbors.groups``
holds compacted ``[R_g, K_g]`` lists of exactly those neighbours, rebuilt with the main list
(:func:`pair_groups` decides them from the config; none for scenes without such pairings).

Modules: ``compact`` (row compaction shared by every search), ``cells`` (the jax-md cell-list
query; the only importer of ``jax_md.partition``), ``strips`` (the SPH–SPH strip builder and the
wall-skin split), ``jax_md_sph`` (the alternative SPH–SPH builder), ``sph`` (the SPH–SPH entry
points), ``points``, ``dem``, ``stale`` (when a list must be rebuilt), ``groups`` (the phase-group
sub-lists), ``capacity``, ``lists``
(the list types and overflow bits), ``overflow`` (overflowed, describe_overflow), ``scene``.
"""
from .capacity import CELL_HEADROOM, K_MULTIPLE, occupancy, wall_capacity
from .groups import group_names, group_rows, pair_groups
from .dem import allocate_dem, reallocate_dem, update_dem
from .lists import (DEM_CELLS, DEM_ROWS, POINT_CELLS, POINT_ROWS, SPH_CELLS, SPH_GROUP_ROWS, SPH_ROWS, SPH_WALL_ROWS,
                    DemNeighbors, PointNeighbors, SceneNeighbors, SphNeighbors)
from .points import allocate_points, reallocate_points, update_points
from .overflow import describe_overflow, overflow_code, overflowed
from .scene import allocate, allocate_at, capacities, capacity_key, reallocate, sph_part, update
from .sph import allocate_sph, reallocate_sph, update_sph
from .strips import STRIP_REACH, StripCells

__all__ = [
    "CELL_HEADROOM", "K_MULTIPLE", "STRIP_REACH",
    "SPH_ROWS", "SPH_WALL_ROWS", "SPH_CELLS", "SPH_GROUP_ROWS", "POINT_ROWS", "POINT_CELLS", "DEM_ROWS", "DEM_CELLS",
    "DemNeighbors", "PointNeighbors", "SceneNeighbors", "SphNeighbors", "StripCells",
    "allocate", "allocate_at", "allocate_dem", "allocate_points", "allocate_sph", "capacities",
    "capacity_key", "describe_overflow", "group_names", "group_rows", "pair_groups", "occupancy", "overflow_code",
    "overflowed", "reallocate",
    "reallocate_dem", "reallocate_points", "reallocate_sph", "sph_part", "update", "update_dem",
    "update_points", "update_sph", "wall_capacity",
]
