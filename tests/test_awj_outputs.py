"""The water-jet case's outputs (scenes/awj_outputs.py) and `jaxsph run`'s figure of it.

References: the pair counts against an independent all-pairs O(N²) count (numpy distance matrix)
and, on a square lattice, the exact count Σ_(a,b) (n − |a|)(n − |b|) over the lattice offsets
within the cutoff; the surface profile against displacements imposed on the built state; the
figures against the frames they draw (how many particles, the disk's radius). No run: the frames
are the built state's, so the file takes a few seconds (two float64 builds)."""
import io

import numpy as np
import pytest

from jaxsph import cli
from jaxsph.kernels import SUPPORT
from jaxsph.scenes import awj_impact as A
from jaxsph.scenes import awj_outputs as O
from jaxsph.state import BUFFER, PARKED

SMALL = dict(dx=0.12e-3, width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3, release_height=0.4e-3,
             dtype="float64")
TIMES_US = (30.0, 60.0, 90.0, 120.0)


@pytest.fixture(scope="module", params=["dem", "rigid"])
def scene(request):
    cfg, params, state = A.build(abrasive=request.param, **SMALL)
    return cfg, state


def brute_pairs(points, cutoff):
    p = np.asarray(points)
    d2 = np.sum((p[:, None] - p[None]) ** 2, axis=-1)
    return int(np.sum(np.triu(d2 < cutoff * cutoff, k=1)))


def synthetic_frames(cfg, state, times_us=TIMES_US, seed=0):
    """Frames as make_save(cfg, fields=True) records them: the built state, moved a little, with
    random speeds and plastic strains; the roles those of the built pool (parked slots at their lot)."""
    rng = np.random.default_rng(seed)
    n, f = cfg.n_sph, len(times_us)
    p0 = np.asarray(state.position)
    role = np.full(n, -1, np.int32)
    role[slice(*cfg.phases["fluid"])] = np.asarray(state.pool.role)
    s0, s1 = cfg.solid_range
    eps = np.zeros((f, n))
    eps[:, s0:s1] = rng.uniform(0.0, 0.2, (f, s1 - s0))
    centre = np.asarray(A.abrasive_state(state)[0])
    return dict(time=np.asarray(times_us) * 1e-6,
                position=p0 + rng.normal(0.0, 0.05 * cfg.dx, (f, n, 2)),
                velocity=rng.normal(0.0, 50.0, (f, n, 2)), density=np.full((f, n), 1000.0),
                role=np.tile(role, (f, 1)), plastic_strain=eps,
                abrasive_position=centre + np.outer(np.arange(f), [0.0, -0.5 * cfg.dx]),
                abrasive_velocity=np.tile([0.0, -170.0], (f, 1)), abrasive_distance=np.linspace(3e-4, 0.0, f))


# ---- pair counts ----------------------------------------------------------------------------

@pytest.mark.parametrize("cutoff", [0.03, 0.1, 0.25])
def test_count_pairs_within_equals_all_pairs(cutoff):
    rng = np.random.default_rng(1)
    p = np.concatenate([rng.uniform(0.0, 1.0, (300, 2)), rng.normal(0.5, 0.02, (100, 2))])  # a dense cluster too
    assert O.count_pairs_within(p, cutoff) == brute_pairs(p, cutoff)  # exact (integers)


def test_count_pairs_within_on_a_lattice():
    """n × n lattice of spacing dx, cutoff 2h = 2.5 dx (h = 1.25 dx): the pairs at offsets (a, b)
    with a² + b² < 6.25 number (n − |a|)(n − |b|) each (20 neighbours per inner particle)."""
    n, dx = 15, 0.06e-3
    g = np.arange(n) * dx
    p = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2) + 0.3e-3
    exact = sum((n - abs(a)) * (n - abs(b)) for a in range(-2, 3) for b in range(-2, 3)
                if 0 < a * a + b * b < 6.25) // 2
    # the same in closed form: offsets (1, 0), (0, 1); (1, ±1); (2, 0), (0, 2); (2, ±1), (±1, 2)
    assert exact == 2 * n * (n - 1) + 2 * (n - 1) ** 2 + 2 * n * (n - 2) + 4 * (n - 1) * (n - 2)
    assert O.count_pairs_within(p, 2.5 * dx) == exact


def test_pair_counts_leave_parked_slots_out(scene):
    """Random positions over the scene's box (roles shuffled, parked slots among them), then the built
    state itself (its parked slots packed on their lot): against the all-pairs count of the live set."""
    cfg, state = scene
    rng = np.random.default_rng(2)
    n = cfg.n_sph
    f0, f1 = cfg.phases["fluid"]
    role = np.full(n, -1)
    role[f0:f1] = rng.choice([0, BUFFER, PARKED], f1 - f0)
    box = np.array(cfg.box) * 0.3  # dense enough that most particles have neighbours
    p = rng.uniform(0.0, 1.0, (n, 2)) * box
    centre = 0.5 * box
    for buffer in (True, False):
        live = (role != PARKED) & ((role != BUFFER) | buffer)
        got = O.pair_counts(cfg, p, role, centre, buffer=buffer)
        assert got["sph"] == brute_pairs(p[live], SUPPORT * cfg.h)
        want_dem = int(np.sum(np.linalg.norm(p[live] - centre, axis=1) < SUPPORT * cfg.h_c)) if cfg.n_dem else 0
        assert got["sph_dem"] == want_dem and got["total"] == got["sph"] + want_dem
        if cfg.n_dem:
            assert want_dem > 0
    assert np.sum(role == PARKED) > 0
    # the built state: parked slots on their lot (a dense lattice, many pairs) must not count
    p0 = np.asarray(state.position)
    role0 = np.full(n, -1)
    role0[f0:f1] = np.asarray(state.pool.role)
    live0 = role0 != PARKED
    c0 = np.asarray(A.abrasive_state(state)[0])
    got0 = O.pair_counts(cfg, p0, role0, c0)
    assert got0["sph"] == brute_pairs(p0[live0], SUPPORT * cfg.h) < brute_pairs(p0, SUPPORT * cfg.h)
    series = O.pair_count_series(cfg, synthetic_frames(cfg, state))
    assert series["total"].shape == (4,) and np.all(series["total"] > 0)


def test_pair_counts_bad_input(scene):
    cfg, state = scene
    p = np.asarray(state.position)
    role = np.full(cfg.n_sph, -1)
    with pytest.raises(ValueError, match=r"position: shape \(3, 2\), must be \(%d, 2\)" % cfg.n_sph):
        O.pair_counts(cfg, p[:3], role, p[0])
    with pytest.raises(ValueError, match=r"cutoff = -1.0: must be a finite number > 0"):
        O.count_pairs_within(p, -1.0)
    if cfg.n_dem:
        with pytest.raises(ValueError, match="abrasive_position = None"):
            O.pair_counts(cfg, p, role)


# ---- surface profile ------------------------------------------------------------------------

def test_surface_profile_is_zero_initially_and_follows_an_imposed_displacement(scene):
    cfg, state = scene
    p0 = np.asarray(state.position)
    top = O.top_row(cfg, state)
    s0, s1 = cfg.phases["solid"]
    nx = int(round(SMALL["width"] / cfg.dx))
    assert len(top) == nx and np.all((top >= s0) & (top < s1))
    np.testing.assert_allclose(p0[top, 1], cfg.extra("y_top"), rtol=0, atol=1e-12 * cfg.extra("y_top"))
    x, dy = O.surface_profile(cfg, state, p0)
    assert np.all(dy == 0.0) and np.all(np.diff(x) > 0)  # reference: the state it was taken from
    # imposed: a Gaussian dent on every copper particle and a sideways shift of 0.1 dx
    x_axis = cfg.extra("x_axis")
    bump = lambda xx: -3e-6 * np.exp(-((xx - x_axis) / 0.2e-3) ** 2)  # noqa: E731
    p = p0.copy()
    p[s0:s1, 1] += bump(p0[s0:s1, 0])
    p[s0:s1, 0] += 0.1 * cfg.dx
    x, dy = O.surface_profile(cfg, p0, p)
    np.testing.assert_allclose(dy, bump(p0[top, 0]), rtol=0, atol=1e-18)  # reference: the imposed dent
    np.testing.assert_allclose(x, p0[top, 0] + 0.1 * cfg.dx, rtol=1e-15)
    with pytest.raises(ValueError, match=r"positions: shape \(5, 2\)"):
        O.surface_profile(cfg, p0, p[:5])


def test_dent_width_of_a_triangular_dent():
    """A V-shaped dent dy = −D max(0, 1 − |x − c| / a) on a lattice (c and c ± a on lattice points):
    the profile is linear between neighbouring points where it crosses −0.1 D, so the interpolated
    width is exact: 2 × 0.9 a; at fraction 0.5, 2 × 0.5 a."""
    dx = 0.06e-3
    x = np.arange(41) * dx
    c, a, depth = x[20], 7 * dx, 12e-6
    dy = -depth * np.maximum(0.0, 1.0 - np.abs(x - c) / a)
    assert O.dent_width(x, dy) == pytest.approx(1.8 * a, rel=1e-12)
    assert O.dent_width(x, dy, fraction=0.5) == pytest.approx(a, rel=1e-12)
    # a second, shallower dent beyond the first's run is not part of it
    dy2 = dy - 0.5 * depth * np.maximum(0.0, 1.0 - np.abs(x - x[36]) / (2 * dx))
    assert O.dent_width(x, dy2) == pytest.approx(1.8 * a, rel=1e-12)
    # a dent reaching the row's end stops at its last point; no dent: 0
    assert O.dent_width(x[:24], dy[:24]) == pytest.approx(x[23] - (c - 0.9 * a), rel=1e-12)
    assert O.dent_width(x, np.zeros_like(x)) == 0.0
    assert O.dent_width(x, np.abs(dy)) == 0.0  # raised, not pushed in
    with pytest.raises(ValueError, match=r"fraction = 1.5: must lie in \(0, 1\)"):
        O.dent_width(x, dy, fraction=1.5)
    with pytest.raises(ValueError, match=r"dy: shape \(3,\), must be \(41\)"):
        O.dent_width(x, dy[:3])
    assert O.dent_width(x[::-1], dy[::-1]) == pytest.approx(1.8 * a, rel=1e-12)  # either direction
    # a fold: the deepest point pushed under its left neighbour (x no longer sorted); the row order
    # still makes one run, and the crossings (outside the fold) do not move
    xf = x.copy()
    xf[20] = x[19] - 0.3 * dx
    assert O.dent_width(xf, dy) == pytest.approx(1.8 * a, rel=1e-12)


def test_crater_width_of_an_imposed_dent(scene):
    """The built scene's copper pushed in by a V-shaped dent centred on a top-row particle (float64):
    the width is 1.8 a, whatever the copper's sideways shift."""
    cfg, state = scene
    p0 = np.asarray(state.position)
    top = O.top_row(cfg, state)
    s0, s1 = cfg.phases["solid"]
    c, a = p0[top[len(top) // 2], 0], 3 * cfg.dx
    p = p0.copy()
    p[s0:s1, 1] -= 5e-6 * np.maximum(0.0, 1.0 - np.abs(p0[s0:s1, 0] - c) / a)
    p[s0:s1, 0] += 0.2 * cfg.dx
    assert O.crater_width(cfg, state, p) == pytest.approx(1.8 * a, rel=1e-9)
    assert O.crater_width(cfg, state, p0) == 0.0
    assert A.crater_depth(cfg, state, state._replace(position=p)) == pytest.approx(5e-6, rel=1e-9)


# ---- figures --------------------------------------------------------------------------------

def _points(ax):
    return sum(len(c.get_offsets()) for c in ax.collections)


def _circles(ax):
    from matplotlib.patches import Circle

    return [p for p in ax.patches if isinstance(p, Circle)]


def _png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    return buf.getvalue()


def test_figures_draw_the_live_particles_and_the_disk(scene):
    cfg, state = scene
    frames = synthetic_frames(cfg, state)
    live = int(np.sum(frames["role"][0] != PARKED))
    assert live < cfg.n_sph  # there are parked slots to leave out
    fig = O.figure_snapshots(cfg, frames, TIMES_US, title=cfg.extra("abrasive"))
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(axes) == 4 and all(_points(ax) == live for ax in axes)
    r = cfg.extra("radius")
    for ax, k in zip(axes, range(4)):
        circles = _circles(ax)
        if cfg.n_dem:
            assert len(circles) == 1
            assert circles[0].get_radius() == pytest.approx(r * 1e3, rel=1e-12)  # the disk's radius [mm]
            np.testing.assert_allclose(circles[0].center, frames["abrasive_position"][k] * 1e3, rtol=1e-12)
        else:
            assert not circles
    assert _png(fig)[:4] == b"\x89PNG"
    fig = O.figure_surface(cfg, frames, state, time_us=120.0)
    assert _png(fig)[:4] == b"\x89PNG"
    fig = O.figure_abrasive_speed({"a": frames, "b": frames}, paper=True)
    line = fig.axes[0].lines[0]
    np.testing.assert_allclose(line.get_ydata(), 170.0, rtol=1e-12)  # |v| of the frames' (0, -170) m/s
    t = frames["time"]
    fig = O.figure_pair_counts(t, np.array([10, 12, 14, 13]), np.array([11, 15, 14, 20]))
    np.testing.assert_allclose(fig.axes[1].lines[0].get_ydata(), [1, 3, 0, 7], rtol=0)  # Niac2 − Niac1
    assert _png(fig)[:4] == b"\x89PNG"


def test_figure_bad_input(scene):
    cfg, state = scene
    frames = synthetic_frames(cfg, state)
    with pytest.raises(ValueError, match=r"times_us = 200.0: must lie within one frame \(30 µs\)"):
        O.figure_snapshots(cfg, frames, (30.0, 200.0))
    with pytest.raises(ValueError, match=r"n2: shape \(3,\), must be \(4\)"):
        O.figure_pair_counts(frames["time"], np.zeros(4), np.zeros(3))
    with pytest.raises(ValueError, match=r"frames: figure_surface needs \['plastic_strain'\], missing"):
        O.figure_surface(cfg, {k: v for k, v in frames.items() if k != "plastic_strain"}, state)


def test_cli_figure_leaves_parked_slots_out_and_draws_the_disk(scene):
    """`jaxsph run awj_impact`'s PNG: the last frame without its parked slots; the DEM disk (from
    awj_impact's "abrasive_position", its frames have no "dem_position") as a circle of radius R."""
    cfg, state = scene
    frames = synthetic_frames(cfg, state)
    fig = cli.figure(cfg, frames, {"abrasive_distance": frames["abrasive_distance"]}, title=cfg.name)
    ax = fig.axes[0]
    assert _points(ax) == int(np.sum(frames["role"][-1] != PARKED))
    circles = _circles(ax)
    if cfg.n_dem:
        assert len(circles) == 1 and circles[0].get_radius() == pytest.approx(cfg.extra("radius"), rel=1e-12)
        np.testing.assert_allclose(circles[0].center, frames["abrasive_position"][-1], rtol=1e-12)
    else:
        assert not circles


def test_the_run_figure_is_fig7_at_the_times_the_frames_cover(scene):
    # `jaxsph run awj_impact` draws the scene's own figure (awj_impact.figure, found by the CLI as
    # the scene module's `figure`): one panel per time of 30/60/90/120 µs inside the frames
    cfg, state = scene
    frames = synthetic_frames(cfg, state, times_us=(5.0, 30.0, 55.0, 60.0, 65.0))
    fig = A.figure(cfg, frames, {}, title="t")
    assert [ax.get_title() for ax in fig.axes if ax.get_title()] == ["t = 30 µs", "t = 60 µs"]
    early = synthetic_frames(cfg, state, times_us=(5.0, 10.0))
    assert [ax.get_title() for ax in A.figure(cfg, early, {}).axes if ax.get_title()] == ["t = 10 µs"]


@pytest.mark.parametrize("speed", [0.05, 200.0])
def test_water_hammer_pressure_meets_the_jump_conditions_and_the_acoustic_limit(speed):
    """awj_impact.water_hammer_pressure (validate's first-impact reference): at a small jet speed it is the
    acoustic impedance match ρ0 c0 V Z / (Z + ρ0 c0) (Z = ρ_c c_L of the copper; the shock's correction
    is ~s1 V / c0 = 1e-4 at 0.05 m/s); at 200 m/s it lies above that (a shock into the water: U_s > c0)
    and satisfies p = Z (V − u) with u the water's particle-velocity jump from its own Hugoniot."""
    import math

    cfg, params, _ = A.build(abrasive="none", dx=0.24e-3, jet_speed=speed, dtype="float64")
    p = A.water_hammer_pressure(cfg, params)
    rho0, c0 = float(params.fluid.eos.rho0), float(params.fluid.eos.c0)
    sp = params.solid
    rho_c = float(sp.eos.rho0)
    z = math.sqrt(rho_c * (rho_c * float(sp.eos.c0) ** 2 + 4.0 / 3.0 * float(sp.shear_modulus)))
    acoustic = rho0 * c0 * speed * z / (z + rho0 * c0)
    if speed < 1.0:
        assert p == pytest.approx(acoustic, rel=1e-3)
    else:
        assert 1.05 * acoustic < p < 1.5 * acoustic, (p, acoustic)
        assert 0.0 < speed - p / z < speed  # the interface moves slower than the jet
