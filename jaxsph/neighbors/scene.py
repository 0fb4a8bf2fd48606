"""The lists a scene carries, as one value: allocate (host), update (jit-safe), reallocate after an
overflow (host), and their capacities."""
from __future__ import annotations

from .dem import allocate_dem, reallocate_dem, update_dem
from .groups import group_capacities, group_names, group_row_capacities
from .lists import SceneNeighbors, SphNeighbors
from .points import allocate_points, reallocate_points, update_points
from .sph import allocate_sph, reallocate_sph, update_sph


def _dem_position(state):
    return state.dem.position


def _needs_points(cfg) -> bool:
    """The SPH-to-disk search at 2 h_c: porosity coupling or solid–abrasive contact."""
    return cfg.physics.coupling is not None or cfg.dem_solid_contact


def allocate(cfg, state, capacity: int | None = None) -> SceneNeighbors:
    """The neighbour lists ``cfg`` needs, built on the host, as one :class:`SceneNeighbors`: the
    SPH–SPH list when the scene has SPH particles (``capacity``: its K), the SPH-to-disk list when
    disks couple to the fluid or touch a solid, the DEM–DEM list with pair contacts; the others
    ``None`` (all three for e.g. one disk without fluid)."""
    sph = allocate_sph(cfg, state.position, capacity) if cfg.n_sph else None
    pts = allocate_points(cfg, state.position, _dem_position(state)) if _needs_points(cfg) else None
    dem = allocate_dem(cfg, _dem_position(state)) if cfg.dem_pair_contacts else None
    return SceneNeighbors(sph, pts, dem)


def capacities(nbrs) -> tuple:
    """(K, cell capacity) of each list present, in the order sph, points, dem; the SPH–SPH list's
    are followed by its phase groups' K_g, then their M_g (each in ``groups.pair_groups`` order)."""
    if isinstance(nbrs, SceneNeighbors):
        return sum((capacities(x) for x in nbrs if x is not None), ())
    caps = (int(nbrs.idx.shape[-1]), int(nbrs.cells.cell_capacity))
    if isinstance(nbrs, SphNeighbors):
        caps = caps + tuple(group_capacities(nbrs).values()) + tuple(group_row_capacities(nbrs).values())
    return caps


def allocate_at(cfg, state, caps: tuple) -> SceneNeighbors:
    """Like :func:`allocate` with the capacities ``caps`` (as :func:`capacities` returns them; each
    raised to what ``state`` needs)."""
    caps = list(caps)

    def caps_kw():  # by keyword: allocate_sph / allocate_points take headroom before cell_capacity
        return dict(capacity=caps.pop(0), cell_capacity=caps.pop(0))

    def sph_kw():
        kw = caps_kw()
        kw["group_capacity"] = {name: caps.pop(0) for name in group_names(cfg)}
        kw["group_rows"] = {name: caps.pop(0) for name in group_names(cfg)}
        return kw

    sph = allocate_sph(cfg, state.position, **sph_kw()) if cfg.n_sph else None
    pts = allocate_points(cfg, state.position, _dem_position(state), **caps_kw()) if _needs_points(cfg) else None
    dem = allocate_dem(cfg, _dem_position(state), **caps_kw()) if cfg.dem_pair_contacts else None
    return SceneNeighbors(sph, pts, dem)


def update(cfg, position, dem_position, nbrs: SceneNeighbors, axis_name=None) -> SceneNeighbors:
    """Jit-safe Verlet update of every list ``allocate`` built (``axis_name``: the vmap axis of an
    ensemble, see :func:`.stale._across_members`)."""
    return SceneNeighbors(
        None if nbrs.sph is None else update_sph(cfg, position, nbrs.sph, axis_name),
        None if nbrs.points is None else update_points(cfg, position, dem_position, nbrs.points, axis_name),
        None if nbrs.dem is None else update_dem(cfg, dem_position, nbrs.dem, axis_name))


def sph_part(nbrs: SceneNeighbors):
    """The SPH–SPH list of a scene's lists (``None`` without SPH particles)."""
    return nbrs.sph


def reallocate(cfg, nbrs: SceneNeighbors, state, seen_states) -> SceneNeighbors:
    """Grow whichever list overflowed so it covers every state in ``seen_states``; every list is
    rebuilt at ``state`` (the others at their current capacities)."""
    sph, pts, dem = nbrs
    if sph is not None:
        sph = (reallocate_sph(cfg, sph, state.position, [s.position for s in seen_states]) if bool(sph.overflow)
               else allocate_sph(cfg, state.position, sph.idx.shape[1], cell_capacity=sph.cells.cell_capacity,
                                 group_capacity=group_capacities(sph), group_rows=group_row_capacities(sph)))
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
    if isinstance(nbrs, SceneNeighbors):
        return sum((capacity_key(x) for x in nbrs if x is not None), ())
    key = (nbrs.idx.shape, nbrs.cells.cell_capacity)
    if isinstance(nbrs, SphNeighbors) and nbrs.groups:
        key = key + (tuple((k, v.idx.shape) for k, v in nbrs.groups.items()),)
    return key
