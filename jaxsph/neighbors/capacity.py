"""Capacity policy of the lists: the default row capacity K (a headroom over the occupancy, rounded
up to K_MULTIPLE), the candidate/cell capacity headroom, the growth after an overflow, and the
slots the dynamic-wall rows use (:func:`wall_capacity`). The builders apply these rules when they
allocate (host side) and reallocate after an overflow.
"""
from __future__ import annotations

import jax.numpy as jnp

SPH_HEADROOM = 1.1  # default SPH–SPH K: ceil(SPH_HEADROOM × occupancy) + 2, rounded up to K_MULTIPLE
POINT_HEADROOM = 1.2  # default SPH-to-points Kc: ceil(POINT_HEADROOM × occupancy) + 2
DEM_HEADROOM = 1.5  # default DEM–DEM K: ceil(DEM_HEADROOM × occupancy) + 4 (piles gather contacts)
GROWTH = 1.15  # after an overflow: the needs seen × GROWTH (SPH–SPH and SPH-to-points)
DEM_GROWTH = 1.5  # the same for the DEM–DEM list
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


def _wall_rows_need(wall_count) -> int:
    """The K whose wall_capacity(K) = K/2 holds the wall rows' counts ``wall_count`` (or None)."""
    return 0 if wall_count is None or wall_count.shape[0] == 0 else 2 * int(jnp.max(wall_count))


def occupancy(idx) -> int:
    """Largest number of real neighbours in any row of an SPH–SPH list (host side)."""
    return int(jnp.max(jnp.sum(idx < idx.shape[0], axis=1)))
