"""The water-jet case's outputs as the paper's figures (sec. 4.3, Figs. 7–9), host side.

Everything here reads the frames dict that ``driver.run(..., save_fn=awj_impact.make_save(cfg,
fields=True))`` returns (numpy or jax arrays, leading axis F frames; "time" [F] in s at the end of
each frame, so t = 0 is not among them) and the scene's ``cfg``; nothing is traced or compiled:

* :func:`surface_profile`: the copper's initial top row, where it is now (Fig. 8's profile);
  :func:`crater_width` (:func:`dent_width` of it): the width of its region pushed in by more than
  10 % of the crater depth;
* :func:`pair_counts`, :func:`pair_count_series`: the particle pairs a link-list search stores
  (Fig. 9's Niac1 for Type 1, Niac2 for Type 2);
* :func:`figure_snapshots` (Fig. 7), :func:`figure_surface` (Fig. 8), :func:`figure_abrasive_speed`,
  :func:`figure_pair_counts` (Fig. 9): ``matplotlib.figure.Figure`` objects (no pyplot state;
  matplotlib is imported inside them, as in :mod:`jaxsph.plotting`).

Pool roles (``frames["role"]`` [F, N] int32): -1 for the non-fluid particles, and over the fluid
slots ``state.FREE`` 0, ``BUFFER`` 1 (the inlet's rows above its plane, moving at V), ``PARKED`` 2
(mass 0: outside the domain, waiting for a refill). Parked slots are never drawn nor counted.
"""
from __future__ import annotations

import numpy as np

from ..kernels import SUPPORT
from ..state import BUFFER, PARKED

DEFAULT_TIMES_US = (30.0, 60.0, 90.0, 120.0)  # the paper's Fig. 7 snapshots [µs]


# ---- checks ---------------------------------------------------------------------------------

def _require(frames, keys, where):
    missing = [k for k in keys if k not in frames]
    if missing:
        raise ValueError(f"frames: {where} needs {missing}, missing (have {sorted(frames)}; "
                         f"record them with awj_impact.make_save(cfg, fields=True))")


def _array(name, value, shape, dtype=float):
    """``value`` as a numpy array of ``shape`` (None: any size along that axis); ValueError naming
    ``name``, its shape and the expected one otherwise."""
    a = np.asarray(value, dtype)
    if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: shape {a.shape}, must be {want}")
    return a


def _positions(name, value, cfg):
    """[N, 2] positions of a State (its ``.position``) or an array [N, 2] [m]."""
    return _array(name, getattr(value, "position", value), (cfg.n_sph, 2))


# ---- surface profile ------------------------------------------------------------------------

def top_row(cfg, state0_positions) -> np.ndarray:
    """Indices (into the SPH arrays, sorted by initial x) of the copper's initial top row: the free
    copper particles (phase "solid", not its support) within dx/4 of ``cfg.extra("y_top")``, the
    row awj_impact.crater_depth reads. ``state0_positions``: the built state or its positions
    [N, 2] [m]."""
    p0 = _positions("state0_positions", state0_positions, cfg)
    s0, s1 = cfg.phases["solid"]
    y_top = cfg.extra("y_top")
    top = s0 + np.nonzero(np.abs(p0[s0:s1, 1] - y_top) < 0.25 * cfg.dx)[0]
    if len(top) == 0:
        raise ValueError(f"state0_positions: no solid particle within dx/4 = {0.25 * cfg.dx} m of y_top = {y_top} m")
    return top[np.argsort(p0[top, 0], kind="stable")]


def surface_profile(cfg, state0_positions, positions):
    """The copper's surface: ``(x, dy)`` of its initial top row (:func:`top_row`), both [T] in m,
    sorted by initial x: x where the particle is now, dy = y − y0 its vertical displacement
    (negative: pushed in). ``positions``: a frame's positions [N, 2] [m] (or a State)."""
    top = top_row(cfg, state0_positions)
    p0 = _positions("state0_positions", state0_positions, cfg)
    p = _positions("positions", positions, cfg)
    return p[top, 0], p[top, 1] - p0[top, 1]


def dent_width(x, dy, fraction: float = 0.1) -> float:
    """Width [m] of a surface dent: along a row of points (in row order, e.g. :func:`top_row`'s) now at
    ``x`` [T], displaced by ``dy`` [T] (negative: pushed in), the deepest point's contiguous run of
    points with −dy > ``fraction`` × D (D = −min dy, the depth), from the crossing of
    dy = −fraction × D at its one end to that at its other, each linearly interpolated in x between
    the last point inside and the first outside (the run's end point where it reaches an end of the
    row); the absolute difference of the two. The row order, not x, decides what is contiguous, so
    a surface that folds (a particle pushed under its neighbour) still gives one run. 0 without a
    dent (D <= 0)."""
    x = _array("x", x, (None,))
    dy = _array("dy", dy, (len(x),))
    if not (isinstance(fraction, (int, float)) and 0.0 < fraction < 1.0):
        raise ValueError(f"fraction = {fraction!r}: must lie in (0, 1) (of the crater depth)")
    if len(x) == 0 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(dy))):
        raise ValueError(f"x, dy: {len(x)} points, must be at least one, all finite")
    depth = -float(dy.min())
    if depth <= 0.0:
        return 0.0
    level = -fraction * depth
    inside = dy < level
    k = int(np.argmin(dy))
    lo, hi = k, k
    while lo > 0 and inside[lo - 1]:
        lo -= 1
    while hi < len(x) - 1 and inside[hi + 1]:
        hi += 1

    def cross(i, j):  # i inside, j outside: where dy passes the level between them
        w = (dy[i] - level) / (dy[i] - dy[j])
        return x[i] + w * (x[j] - x[i])

    left = cross(lo, lo - 1) if lo > 0 else x[lo]
    right = cross(hi, hi + 1) if hi < len(x) - 1 else x[hi]
    return float(abs(right - left))


def crater_width(cfg, state0_positions, positions, fraction: float = 0.1) -> float:
    """The crater's width [m]: :func:`dent_width` of :func:`surface_profile` (the copper's initial top
    row, in its initial order, where it is now): the region displaced downward by more than
    ``fraction`` × the crater depth (awj_impact.crater_depth's), in the current x of its particles."""
    x, dy = surface_profile(cfg, state0_positions, positions)
    return dent_width(x, dy, fraction)


# ---- pair counts ----------------------------------------------------------------------------

def count_pairs_within(points, cutoff: float) -> int:
    """Unordered pairs {i, j}, i ≠ j, of ``points`` [n, 2] with |x_i − x_j| < ``cutoff`` [m], by cell
    binning (cells of side ``cutoff``, the 3 × 3 block around each cell); O(n × occupancy)."""
    p = _array("points", points, (None, 2))
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff = {cutoff!r}: must be a finite number > 0 [m]")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"points: {int(np.sum(~np.isfinite(p)))} non-finite coordinates")
    n = len(p)
    if n < 2:
        return 0
    cell = np.floor((p - p.min(axis=0)) / cutoff).astype(np.int64) + 1  # >= 1: the block never wraps
    nx = int(cell[:, 0].max()) + 2
    key = cell[:, 1] * nx + cell[:, 0]
    order = np.argsort(key, kind="stable")
    key, p = key[order], p[order]
    c2 = cutoff * cutoff
    count = 0
    for oy in (-1, 0, 1):
        for ox in (-1, 0, 1):
            other = key + oy * nx + ox
            lo, hi = np.searchsorted(key, other, "left"), np.searchsorted(key, other, "right")
            length = hi - lo
            i = np.repeat(np.arange(n), length)
            j = lo[i] + np.arange(len(i)) - np.repeat(np.cumsum(length) - length, length)
            keep = j > i  # each unordered pair once (its other order comes from the opposite offset)
            i, j = i[keep], j[keep]
            count += int(np.sum(np.sum((p[i] - p[j]) ** 2, axis=1) < c2))
    return count


def live_mask(cfg, role, buffer: bool = True) -> np.ndarray:
    """[N] bool: the SPH particles that take part in pair sums: every non-fluid particle and the
    fluid slots that are not parked (with ``buffer`` False, not in the inlet's buffer either)."""
    role = _array("role", role, (cfg.n_sph,), np.int64)
    live = role != PARKED
    if not buffer:
        live &= role != BUFFER
    return live


def pair_counts(cfg, position, role, abrasive_position=None, buffer: bool = True) -> dict:
    """The particle pairs of one frame that a link-list search stores (the paper's Niac, Fig. 9).

    Counted: ``"sph"``, the unordered pairs of live SPH particles (:func:`live_mask`: every phase —
    water, copper, its support, a Type 2 body's particles — with parked fluid slots left out and,
    with ``buffer`` True, the inlet buffer's rows in) closer than 2h (the cubic spline's support,
    r < 2h strictly); ``"sph_dem"``, for a Type 1 scene (``cfg.n_dem`` > 0), the live SPH particles of
    every phase closer than 2 h_c to the disk's centre (what the SPH-to-points list of
    neighbors/points.py holds: the fluid among them enter eqs. 4–5 and 24–30, the copper eq. 23),
    else 0; ``"total"`` their sum. A Type 2 body's particle pairs (with water, copper and each other)
    are in "sph". Pairs the DEM–DEM search would hold: none (one disk).

    Args:
      position: [N, 2] SPH positions [m] (N = cfg.n_sph).
      role: [N] int pool role (-1 non-fluid, 0 free, 1 buffer, 2 parked), frames["role"][k].
      abrasive_position: [2] the disk's centre [m]; required with a DEM disk.
    Returns: dict of ints.
    """
    p = _array("position", position, (cfg.n_sph, 2))
    live = live_mask(cfg, role, buffer)
    out = dict(sph=count_pairs_within(p[live], SUPPORT * cfg.h), sph_dem=0)
    if cfg.n_dem:
        if abrasive_position is None:
            raise ValueError("abrasive_position = None: a scene with a DEM disk (Type 1) needs the disk's centre")
        c = _array("abrasive_position", abrasive_position, (2,))
        r_c = SUPPORT * cfg.h_c
        out["sph_dem"] = int(np.sum(np.sum((p[live] - c) ** 2, axis=1) < r_c * r_c))
    out["total"] = out["sph"] + out["sph_dem"]
    return out


def pair_count_series(cfg, frames, buffer: bool = True) -> dict:
    """:func:`pair_counts` of every frame: ``{"sph", "sph_dem", "total"}`` -> [F] int arrays."""
    _require(frames, ("position", "role") + (("abrasive_position",) if cfg.n_dem else ()), "pair_count_series")
    n = len(np.asarray(frames["time"]))
    rows = [pair_counts(cfg, frames["position"][k], frames["role"][k],
                        frames["abrasive_position"][k] if cfg.n_dem else None, buffer) for k in range(n)]
    return {key: np.array([r[key] for r in rows], np.int64) for key in ("sph", "sph_dem", "total")}


# ---- frames at given times ------------------------------------------------------------------

def frame_index(frames, t_us: float) -> int:
    """Index of the frame nearest to ``t_us`` [µs]; ValueError if none lies within one frame
    interval of it."""
    t = np.asarray(frames["time"], float) * 1e6
    k = int(np.argmin(np.abs(t - t_us)))
    step = float(np.min(np.diff(t))) if len(t) > 1 else float(t[0])
    if abs(t[k] - t_us) > step * (1 + 1e-9):
        raise ValueError(f"times_us = {t_us!r}: must lie within one frame ({step:.4g} µs) of a frame time "
                         f"({t[0]:.4g} … {t[-1]:.4g} µs)")
    return k


# ---- figures --------------------------------------------------------------------------------

def _marker_area(fig, ax, dx, xlim, ylim):
    """Marker area [pt²] whose diameter is ``dx`` [m] on ``ax`` with these limits (equal aspect:
    the tighter axis sets the scale)."""
    box = ax.get_position()
    axes_pt = 72.0 * np.array([box.width * fig.get_figwidth(), box.height * fig.get_figheight()])
    pt_per_m = float(np.min(axes_pt / np.array([xlim[1] - xlim[0], ylim[1] - ylim[0]])))
    return float(np.clip((dx * pt_per_m) ** 2, 0.05, 200.0))


def _phase_speed(frames, k):
    v = np.asarray(frames["velocity"][k], float)
    return np.linalg.norm(v, axis=-1)


def figure_snapshots(cfg, frames, times_us=DEFAULT_TIMES_US, title: str | None = None, vmax=None):
    """Fig. 7: one panel per time of ``times_us`` [µs] (the nearest frame, :func:`frame_index`).
    Water (free and buffer slots; parked slots are not drawn) coloured by its speed |v| [m/s]
    (viridis, 0 … ``vmax``, default the largest water speed drawn), the copper by its speed (the
    "copper" map, 0 … its largest speed drawn), the support grey, a Type 2 body's particles red, a
    Type 1 disk as a red circle of its radius at ``frames["abrasive_position"]``. Axes in mm; the
    view is the live particles' extent over the panels."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from .. import plotting

    _require(frames, ("time", "position", "velocity", "role"), "figure_snapshots")
    times_us = tuple(float(t) for t in np.atleast_1d(times_us))
    if not times_us:
        raise ValueError("times_us = (): must name at least one time [µs]")
    ks = [frame_index(frames, t) for t in times_us]
    phases = cfg.phases
    f0, f1 = phases["fluid"]
    s0, s1 = phases["solid"]
    live = [live_mask(cfg, frames["role"][k]) for k in ks]
    pos = [np.asarray(frames["position"][k], float) * 1e3 for k in ks]  # mm
    speed = [_phase_speed(frames, k) for k in ks]
    allp = np.concatenate([p[m] for p, m in zip(pos, live)])
    pad = 2 * cfg.dx * 1e3
    xlim = (allp[:, 0].min() - pad, allp[:, 0].max() + pad)
    ylim = (allp[:, 1].min() - pad, allp[:, 1].max() + pad)
    water = [s[f0:f1][m[f0:f1]] for s, m in zip(speed, live)]
    v_w = vmax if vmax is not None else max(float(np.max(w, initial=0.0)) for w in water) or 1.0
    v_s = max(float(np.max(s[s0:s1], initial=0.0)) for s in speed) or 1.0
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    n = len(ks)
    fig = Figure(figsize=(3.2 * n + 1.6, 3.2 * min(max(aspect, 0.4), 2.5) + 0.8), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    sc_w = sc_s = None
    for ax, k, p, s, m in zip(axes, ks, pos, speed, live):
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        size = _marker_area(fig, ax, cfg.dx * 1e3, xlim, ylim)
        for name, (a, b) in phases.items():
            sel = np.arange(a, b)[m[a:b]]
            if name == "fluid":
                plotting.plot_particles(p[sel], s[sel], ax=ax, cmap="viridis", size=size, vmin=0.0, vmax=v_w,
                                        colorbar=False)
                sc_w = ax.collections[-1]
            elif name == "solid":
                plotting.plot_particles(p[sel], s[sel], ax=ax, cmap="copper", size=size, vmin=0.0, vmax=v_s,
                                        colorbar=False)
                sc_s = ax.collections[-1]
            elif name == "rigid":
                plotting.plot_particles(p[sel], "C3", ax=ax, size=size)
            else:
                plotting.plot_particles(p[sel], plotting.WALL_COLOR, ax=ax, size=size)
        if cfg.n_dem and "abrasive_position" in frames:
            c = np.asarray(frames["abrasive_position"][k], float) * 1e3
            ax.add_patch(Circle(tuple(c), cfg.extra("radius", 2 * cfg.dx) * 1e3, facecolor="C3", edgecolor="k",
                                lw=0.8, zorder=3))
        ax.set_title(f"t = {float(frames['time'][k]) * 1e6:.4g} µs")
        ax.set_xlabel("x [mm]")
    axes[0].set_ylabel("y [mm]")
    if sc_w is not None:
        fig.colorbar(sc_w, ax=axes.tolist(), label="water |v| [m/s]", shrink=0.8)
    if sc_s is not None:
        fig.colorbar(sc_s, ax=axes.tolist(), label="copper |v| [m/s]", shrink=0.8)
    if title is not None:
        fig.suptitle(title)
    return fig


def figure_surface(cfg, frames, state0, time_us=None, title: str | None = None):
    """Fig. 8 at ``time_us`` [µs] (default the last frame): (left) the copper's surface profile,
    :func:`surface_profile`'s dy [µm] against x − x_axis [mm]; (right) the plastic strain ε_p of
    the copper (phase "solid", where it is now) [mm], with the largest ε_p in the title.
    ``state0``: the built state (or its positions [N, 2]) whose top row is the profile."""
    from matplotlib.figure import Figure

    from .. import plotting

    _require(frames, ("time", "position", "plastic_strain"), "figure_surface")
    k = len(np.asarray(frames["time"])) - 1 if time_us is None else frame_index(frames, float(time_us))
    p = _positions("frames['position'][k]", frames["position"][k], cfg)
    x, dy = surface_profile(cfg, state0, p)
    x_axis = cfg.extra("x_axis", 0.0)
    s0, s1 = cfg.phases["solid"]
    eps = _array("frames['plastic_strain'][k]", frames["plastic_strain"][k], (cfg.n_sph,))[s0:s1]
    t_us = float(frames["time"][k]) * 1e6
    fig = Figure(figsize=(12, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2, width_ratios=(1, 1.6))
    ax1.plot((x - x_axis) * 1e3, dy * 1e6, ".-", ms=3)
    ax1.axhline(0.0, color="0.6", lw=0.8)
    ax1.set_xlabel("x − x_axis [mm]")
    ax1.set_ylabel("surface displacement dy [µm]")
    ax1.set_title(f"surface at t = {t_us:.4g} µs (deepest {-dy.min() * 1e6:.3g} µm)")
    q = p[s0:s1] * 1e3
    xlim = (q[:, 0].min() - cfg.dx * 1e3, q[:, 0].max() + cfg.dx * 1e3)
    ylim = (q[:, 1].min() - cfg.dx * 1e3, q[:, 1].max() + cfg.dx * 1e3)
    ax2.set_xlim(*xlim)
    ax2.set_ylim(*ylim)
    plotting.plot_particles(q, eps, ax=ax2, cmap="jet", size=_marker_area(fig, ax2, cfg.dx * 1e3, xlim, ylim),
                            vmin=0.0, vmax=max(float(eps.max()), 1e-12), label="plastic strain ε_p",
                            title=f"ε_p at t = {t_us:.4g} µs (max {float(eps.max()):.3g})")
    ax2.set_xlabel("x [mm]")
    ax2.set_ylabel("y [mm]")
    if title is not None:
        fig.suptitle(title)
    return fig


def figure_abrasive_speed(runs, paper: bool = False):
    """The abrasive's speed |v| [m/s] against t [µs]: ``runs`` is one frames dict or label -> frames
    (e.g. {"Type 1 (dem)": f1, "Type 2 (rigid)": f2}); ``paper`` adds the paper's point (170 m/s at
    30 µs, sec. 4.3)."""
    from matplotlib.figure import Figure

    runs = {"abrasive": runs} if "time" in runs else dict(runs)
    if not runs:
        raise ValueError("runs = {}: must hold at least one frames dict")
    fig = Figure(figsize=(6.5, 4), layout="constrained")
    ax = fig.subplots()
    for label, f in runs.items():
        _require(f, ("time", "abrasive_velocity"), f"figure_abrasive_speed[{label!r}]")
        v = _array(f"runs[{label!r}]['abrasive_velocity']", f["abrasive_velocity"], (None, 2))
        ax.plot(np.asarray(f["time"], float) * 1e6, np.linalg.norm(v, axis=1), label=label)
    if paper:
        ax.plot([30.0], [170.0], "ko", mfc="none", label="paper: 170 m/s at 30 µs")
    ax.set_xlabel("t [µs]")
    ax.set_ylabel("abrasive speed |v| [m/s]")
    ax.legend()
    return fig


def figure_pair_counts(t, n1, n2):
    """Fig. 9: the pair counts Niac1 (Type 1), Niac2 (Type 2) [F] over t [F] [s] (top) and their
    difference Niac2 − Niac1 (bottom); e.g. :func:`pair_count_series`' "total" of each run, on the
    same frame times."""
    from matplotlib.figure import Figure

    t = _array("t", t, (None,))
    n1 = _array("n1", n1, (len(t),))
    n2 = _array("n2", n2, (len(t),))
    fig = Figure(figsize=(6.5, 6), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t_us = t * 1e6
    ax1.plot(t_us, n1, label="Niac1 (Type 1: DEM disk)")
    ax1.plot(t_us, n2, label="Niac2 (Type 2: rigid SPH body)")
    ax1.set_ylabel("particle pairs")
    ax1.legend()
    ax2.plot(t_us, n2 - n1, "k")
    ax2.axhline(0.0, color="0.6", lw=0.8)
    ax2.set_xlabel("t [µs]")
    ax2.set_ylabel("Niac2 − Niac1")
    return fig
