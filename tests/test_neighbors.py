"""Neighbour searches against brute force, the Verlet-skin rebuild rule, overflow detection and
the host driver's overflow recovery.

Reference for every pair set: an all-pairs numpy search (non-periodic distances), r < 2h + skin
for SPH–SPH (self excluded) and r < 2h_c + skin for SPH-to-points.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import neighbors
from jaxsph.config import Physics, SceneConfig

from conftest import jittered_block

BOX = 1.5
H = 0.06  # cutoff 2h + 0.25h = 0.135 -> 11 cells per side
H_C = 0.08  # point radius 2h_c + skin = 0.175
N_LATTICE = 16  # 16 x 16 lattice at spacing 0.05 on [0.1, 0.9]^2
CANDIDATES = 120  # SPH–SPH candidate slots per particle where a test fixes them


def _cfg(n):
    return SceneConfig(name="nbr", n_fluid=n, n_wall=0, dx=0.05, h=H, box=(BOX, BOX), h_c=H_C, n_points=1,
                       physics=Physics(walls=None, gravity=False), dtype="float64")


def brute_pairs(pos, radius):
    pos = np.asarray(pos)
    d2 = np.sum((pos[:, None, :] - pos[None, :, :]) ** 2, axis=-1)
    i, j = np.nonzero((d2 < radius * radius) & ~np.eye(len(pos), dtype=bool))
    return set(zip(i.tolist(), j.tolist()))


def brute_wall_pairs(pos, cfg, builder="strips"):
    """All-pairs reference of a scene with dynamic walls: a pair with one wall particle within the
    wall cutoff 2h + wall skin (strip builder; jax-md's uses one radius, 2h + skin), any other
    within 2h + skin, and no wall–wall pair (wall rows list only their non-wall neighbours)."""
    pos = np.asarray(pos)
    a, b = cfg.wall_range
    wall = (np.arange(len(pos)) >= a) & (np.arange(len(pos)) < b)
    d2 = np.sum((pos[:, None, :] - pos[None, :, :]) ** 2, axis=-1)
    wall_cut = cfg.wall_cutoff if builder == "strips" else cfg.cutoff
    radius = np.where(wall[:, None] | wall[None, :], wall_cut, cfg.cutoff)
    i, j = np.nonzero((d2 < radius * radius) & ~np.eye(len(pos), dtype=bool) & ~(wall[:, None] & wall[None, :]))
    return set(zip(i.tolist(), j.tolist()))


def brute_point_pairs(points, pos, radius):
    d2 = np.sum((np.asarray(points)[:, None, :] - np.asarray(pos)[None, :, :]) ** 2, axis=-1)
    m, i = np.nonzero(d2 < radius * radius)
    return set(zip(m.tolist(), i.tolist()))


def list_pairs(idx, pad):
    """(row, neighbour) pairs of a Dense list, padding excluded; also checks rows hold no duplicates.
    A phase-group sub-list (``groups.GroupList``) counts its rows by their ids."""
    if hasattr(idx, "rows"):
        row_ids, idx = np.asarray(idx.rows), np.asarray(idx.idx)
        r_g = row_ids.max() if (row_ids == row_ids.max()).sum() > 1 else None  # the padding id, if padded
        assert list(row_ids[row_ids != r_g]) == sorted(set(row_ids[row_ids != r_g].tolist())), "rows not ascending"
        assert (idx[row_ids == r_g] == pad).all() if r_g is not None else True, "a padding row holds pairs"
        return {(int(row_ids[i]), j) for i, j in list_pairs(idx, pad)}
    idx = np.asarray(idx)
    rows, cols = np.nonzero(idx != pad)
    pairs = list(zip(rows.tolist(), idx[rows, cols].tolist()))
    assert len(pairs) == len(set(pairs)), "duplicate neighbour in a row"
    return set(pairs)


def lattice(n=N_LATTICE, spacing=0.05, x0=0.1):
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.stack([x0 + (i.ravel() + 0.5) * spacing, x0 + (j.ravel() + 0.5) * spacing], axis=1)


def cluster(n=31, centre=1.295, radius=0.02):
    """n particles within 0.02 m of (1.295, 1.295), all in one search cell: every one of them has
    n - 1 neighbours, and their cell holds n particles."""
    ang = np.linspace(0, 2 * np.pi, n - 1, endpoint=False)
    return np.concatenate([[[centre, centre]], centre + radius * np.stack([np.cos(ang), np.sin(ang)], 1)])


@functools.lru_cache(maxsize=None)
def _jit_update(cfg):
    """The jitted update_sph of ``cfg``, one per cfg: a fresh jax.jit(partial(...)) compiles again
    even for the same cfg and shapes."""
    return jax.jit(functools.partial(neighbors.update_sph, cfg))


@pytest.fixture(scope="module")
def jittered():
    """The 16 x 16 lattice with uniform jitter of ±0.2 spacing, its config and its list."""
    pos = jittered_block()
    cfg = _cfg(len(pos))
    return cfg, pos, neighbors.allocate_sph(cfg, jnp.asarray(pos))


def test_sph_pairs_random_positions():
    """225 uniform random positions over the box, including both box edges (the strips are cut at
    the edge: none may be missing there, nor wrap to the far side), plus the 31-particle
    cluster (so that the list's shapes match the compressing-block test's and compile once)."""
    rng = np.random.default_rng(3)
    pos = rng.uniform(0.0, BOX, (225, 2))
    pos[:10, 0] = rng.uniform(0.0, 0.02, 10)  # particles at the left edge ...
    pos[10:20, 0] = rng.uniform(BOX - 0.02, BOX - 1e-9, 10)  # ... and the right edge
    near = np.linalg.norm(pos - 1.295, axis=1) < 0.3
    pos[near, 0] -= 0.6  # keep the random particles out of the cluster's reach
    pos = np.concatenate([pos, cluster()])
    cfg = _cfg(len(pos))
    nbrs = neighbors.allocate_sph(cfg, jnp.asarray(pos), capacity=1)  # K = occupancy (30, the cluster's)
    ref = brute_pairs(pos, cfg.cutoff)
    assert cfg.cutoff == pytest.approx(2 * H + 0.25 * H, rel=1e-15)
    assert list_pairs(nbrs.idx, len(pos)) == ref
    assert len([p for p in ref if p[0] < 225]) > 900  # ~4.5 neighbours per random particle: not trivial
    assert not bool(neighbors.overflowed(nbrs))
    assert neighbors.occupancy(nbrs.idx) == max(np.bincount([i for i, _ in ref], minlength=len(pos))) == 30


def test_sph_pairs_jittered_lattice(jittered):
    cfg, pos, nbrs = jittered
    assert list_pairs(nbrs.idx, len(pos)) == brute_pairs(pos, cfg.cutoff)
    assert not bool(neighbors.overflowed(nbrs))


def test_point_pairs(jittered):
    """SPH-to-points list: for random points, every SPH particle within 2h_c + skin, pad = N."""
    cfg, pos, _ = jittered
    rng = np.random.default_rng(11)
    points = rng.uniform(0.0, BOX, (60, 2))
    pn = neighbors.allocate_points(cfg, jnp.asarray(pos), jnp.asarray(points))
    radius = 2 * H_C + cfg.verlet_skin
    ref = brute_point_pairs(points, pos, radius)
    assert list_pairs(pn.idx, len(pos)) == ref
    assert len(ref) > 100
    assert not bool(neighbors.overflowed(pn))
    # moving the points by more than skin/2 rebuilds the list (jit-safe update) at the new positions
    moved = np.clip(points + rng.uniform(-0.1, 0.1, points.shape), 0.0, BOX - 1e-9)
    pn2 = jax.jit(functools.partial(neighbors.update_points, cfg))(jnp.asarray(pos), jnp.asarray(moved), pn)
    assert list_pairs(pn2.idx, len(pos)) == brute_point_pairs(moved, pos, radius)


def test_verlet_skin_rule(jittered):
    """Verlet skin: a move of every particle by < skin/2 keeps the list (no rebuild) and it still
    holds every pair within the kernel support 2h (relative moves < skin); so does a move of one
    particle by 0.55 skin (relative moves < skin: the list is still valid); a move by > skin of
    one particle rebuilds, and the rebuilt list is the brute-force one at the new positions."""
    cfg, pos, nbrs = jittered
    update = _jit_update(cfg)
    skin = cfg.verlet_skin
    rng = np.random.default_rng(5)
    angle = rng.uniform(0, 2 * np.pi, len(pos))
    small = pos + 0.45 * skin * np.stack([np.cos(angle), np.sin(angle)], 1)
    kept = update(jnp.asarray(small), nbrs)
    assert int(kept.rebuilds) == 0
    np.testing.assert_array_equal(np.asarray(kept.idx), np.asarray(nbrs.idx))
    assert brute_pairs(small, 2 * H) <= list_pairs(kept.idx, len(pos))

    one = pos.copy()
    one[37] += np.array([0.55 * skin, 0.0])
    kept1 = update(jnp.asarray(one), nbrs)
    assert int(kept1.rebuilds) == 0
    assert brute_pairs(one, 2 * H) <= list_pairs(kept1.idx, len(pos))

    big = pos.copy()
    big[37] += np.array([1.05 * skin, 0.0])
    rebuilt = update(jnp.asarray(big), nbrs)
    assert int(rebuilt.rebuilds) == 1
    assert list_pairs(rebuilt.idx, len(pos)) == brute_pairs(big, cfg.cutoff)
    assert not bool(neighbors.overflowed(rebuilt))
    # a large random move: rebuild, still exact
    far = np.clip(pos + rng.uniform(-0.05, 0.05, pos.shape), 0.0, BOX - 1e-9)
    rebuilt2 = update(jnp.asarray(far), rebuilt)
    assert int(rebuilt2.rebuilds) == 2
    assert list_pairs(rebuilt2.idx, len(pos)) == brute_pairs(far, cfg.cutoff)


def test_verlet_relative_moves(jittered):
    """The list is kept while nearby particles move together (neighbors.stale._sph_list_stale): a
    translation of every particle by 2 skin keeps it; for random smooth displacement fields (a
    translation up to 2 skin plus a wave of up to 1.5 skin) a kept list always holds every
    pair within 2h (brute force), and some of them are kept although particles moved > skin/2."""
    cfg, pos, nbrs = jittered
    update = _jit_update(cfg)
    skin = cfg.verlet_skin
    moved = pos + np.array([2.0 * skin, -1.5 * skin])
    kept = update(jnp.asarray(moved), nbrs)
    assert int(kept.rebuilds) == 0
    assert brute_pairs(moved, 2 * H) <= list_pairs(kept.idx, len(pos))
    rng = np.random.default_rng(17)
    kept_far = 0
    for _ in range(12):
        shift = rng.uniform(-2, 2, 2) * skin
        k = rng.uniform(2, 12, 2) * rng.choice([-1, 1], 2)
        amp = rng.uniform(0, 1.5) * skin
        wave = amp * np.sin(pos @ k + rng.uniform(0, 2 * np.pi))[:, None] * rng.normal(size=2) / np.sqrt(2)
        new = pos + shift + wave + rng.uniform(-0.1, 0.1, pos.shape) * skin
        out = update(jnp.asarray(new), nbrs)
        if int(out.rebuilds) == 0:
            assert brute_pairs(new, 2 * H) <= list_pairs(out.idx, len(pos))
            kept_far += np.max(np.linalg.norm(new - pos, axis=1)) > 0.5 * skin
        else:
            assert list_pairs(out.idx, len(pos)) == brute_pairs(new, cfg.cutoff)
    assert kept_far >= 3


@pytest.fixture(scope="module")
def compressing_block():
    """15 x 15 lattice (interior occupancy 20 at cutoff 2.7 spacings) plus the 31-particle cluster
    in one far cell (occupancy 30, which sets K). The test gives the list CANDIDATES candidate
    slots, above what the lattice needs after a 0.8 compression (~72): compressing the lattice then
    overflows the neighbour rows, not the candidate buffer."""
    rng = np.random.default_rng(9)
    block = lattice(15) + rng.uniform(-1e-4, 1e-4, (225, 2))
    pos = np.concatenate([block, cluster()])
    cfg = _cfg(len(pos))
    compressed = pos.copy()
    compressed[:225] = 0.475 + 0.8 * (block - 0.475)
    return cfg, pos, compressed


def test_overflow_flag_when_block_compresses(compressing_block):
    """Tight capacity K = current occupancy (30); compressing the block by 0.8 raises the lattice's
    occupancy (brute force) above K: update_sph inside jit must set the overflow flag (no silent drop)."""
    cfg, pos, compressed = compressing_block
    nbrs = neighbors.allocate_sph(cfg, jnp.asarray(pos), capacity=1, cell_capacity=CANDIDATES)  # K: the occupancy
    k = nbrs.idx.shape[1]
    assert k == 30 and not bool(neighbors.overflowed(nbrs))
    need = max(np.bincount([i for i, _ in brute_pairs(compressed, cfg.cutoff)]))
    assert need > k
    out = _jit_update(cfg)(jnp.asarray(compressed), nbrs)
    assert bool(neighbors.overflowed(out))
    assert not bool(out.cells.did_buffer_overflow)  # it is the row capacity that ran out
    assert int(out.overflow) == neighbors.SPH_ROWS  # the overflow code names it too
    # decoded on the host, the need computed at the list's last build (the compressed block)
    assert neighbors.describe_overflow(cfg, out) == f"SPH–SPH list: a row needs {need} neighbours, capacity K = 30"
    assert neighbors.describe_overflow(cfg, nbrs) == ""


# ---- host driver recovery ------------------------------------------------------------

def test_run_recovers_from_overflow(dam_break_runs):
    """integrate.run of 200 dam-break steps from K = the initial occupancy (20): the collapsing
    column overflows the neighbour rows (and may overflow the candidate buffer, sized from the
    start positions); each overflowed chunk is recomputed with larger capacities (both grow) and the run
    completes. Reference: the same run started with the capacities the recovery ended with,
    which never overflows. No pair is ever dropped, so the final states agree to 1e-12 relative
    (only the order of exactly-zero padded terms in the pair sums differs).
    (At the first commit the recovery grew K only, and run() recomputed this chunk forever.)"""
    r = dam_break_runs
    tight, ample = r["tight"], r["ample"]
    k0 = r["nb_tight"].sph.idx.shape[1]
    assert k0 == neighbors.occupancy(r["nb_tight"].sph.idx)  # tight: K = the initial occupancy
    assert tight.recomputed_chunks >= 1
    assert tight.nbrs.sph.idx.shape[1] > k0
    assert tight.nbrs.sph.cells.cell_capacity > r["nb_tight"].sph.cells.cell_capacity  # the candidates grew too
    assert ample.recomputed_chunks == 0
    assert int(r["nbrs0"].sph.rebuilds) == int(tight.nbrs.sph.rebuilds) + 1  # rebuilt at t = 0
    assert list_pairs(r["nbrs0"].sph.idx, r["cfg"].n_sph) == list_pairs(r["nb_tight"].sph.idx, r["cfg"].n_sph)
    assert int(tight.state.step) == int(ample.state.step) == 200
    assert len(tight.frames["time"]) == 8
    assert int(ample.nbrs.sph.rebuilds) > int(r["nbrs0"].sph.rebuilds)  # the list was rebuilt along the way
    assert not bool(neighbors.overflowed(tight.nbrs)) and not bool(neighbors.overflowed(ample.nbrs))
    for field in ("position", "velocity", "density"):
        a, b = np.asarray(getattr(tight.state, field)), np.asarray(getattr(ample.state, field))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)), err_msg=field)
    np.testing.assert_allclose(tight.frames["position"], ample.frames["position"], rtol=0, atol=1e-12)


def test_jax_md_builder_gives_the_same_pairs(jittered):
    """cfg.sph_search = "jax_md" (jax-md's cell list, the design's original builder): the same pair
    sets as brute force at allocation and after a Verlet rebuild, and an overflow when a cell
    fills beyond its capacity, recovered by reallocate_sph."""
    cfg_s, pos, _ = jittered
    cfg = cfg_s.replace(sph_search="jax_md")
    nbrs = neighbors.allocate_sph(cfg, jnp.asarray(pos))
    assert list_pairs(nbrs.idx, len(pos)) == brute_pairs(pos, cfg.cutoff)
    rng = np.random.default_rng(8)
    far = np.clip(pos + rng.uniform(-0.05, 0.05, pos.shape), 0.0, BOX - 1e-9)
    rebuilt = _jit_update(cfg)(jnp.asarray(far), nbrs)
    assert int(rebuilt.rebuilds) == 1 and not bool(neighbors.overflowed(rebuilt))
    assert list_pairs(rebuilt.idx, len(pos)) == brute_pairs(far, cfg.cutoff)
    squeezed = far.copy()
    squeezed[:40] = cluster(40)  # 40 particles into one cell: more than its capacity
    over = _jit_update(cfg)(jnp.asarray(squeezed), rebuilt)
    assert bool(neighbors.overflowed(over))
    fresh = neighbors.reallocate_sph(cfg, over, jnp.asarray(squeezed), [far, squeezed])
    assert not bool(neighbors.overflowed(fresh))
    assert list_pairs(fresh.idx, len(pos)) == brute_pairs(squeezed, cfg.cutoff)
    with pytest.raises(ValueError, match="sph_search"):
        cfg_s.replace(sph_search="octree")


def test_wall_rows_list_their_non_wall_neighbours(dam_break_small):
    """Dynamic-wall rows hold only their non-wall neighbours (wall–wall pairs add exactly nothing
    to a wall's density rate), in the first wall_capacity(K) slots; every other row holds all its
    pairs (brute force; pairs with a wall particle out to the wall cutoff 2h + 0.4 h with the strip
    builder), at allocation and after a jit rebuild, for both builders."""
    cfg, _, state = dam_break_small
    n, (a, b) = cfg.n_sph, cfg.wall_range
    pos = np.asarray(state.position)
    assert cfg.wall_cutoff == pytest.approx(2.4 * cfg.h, rel=1e-12) and cfg.cutoff == pytest.approx(2.25 * cfg.h)

    rng = np.random.default_rng(4)
    moved = pos.copy()
    moved[:cfg.n_fluid] += rng.uniform(-0.3, 0.3, (cfg.n_fluid, 2)) * cfg.dx  # fluid only: walls stay
    for c in (cfg, cfg.replace(sph_search="jax_md")):
        nbrs = neighbors.allocate_sph(c, jnp.asarray(pos), capacity=32)  # room for the random moves
        k = nbrs.idx.shape[1]
        assert neighbors.wall_capacity(k) < k
        rebuilt = _jit_update(c)(
            jnp.asarray(moved), nbrs._replace(reference=nbrs.reference + 1.0))
        assert int(rebuilt.rebuilds) == 1
        for lst, p in ((nbrs, pos), (rebuilt, moved)):
            assert not bool(neighbors.overflowed(lst))
            assert list_pairs(lst.idx, n) == brute_wall_pairs(p, cfg, c.sph_search)
            assert np.all(np.asarray(lst.idx)[a:b, neighbors.wall_capacity(k):] == n)


def test_wall_row_overflow_is_flagged_and_recovered(dam_break_small):
    """A wall particle with more non-wall neighbours than wall_capacity(K) (28 fluid particles
    crowded onto it; K = 48 itself suffices) raises the overflow flag; reallocate_sph grows K to twice
    that need, and the new list holds all the pairs again."""
    cfg, _, state = dam_break_small
    n, (a, b) = cfg.n_sph, cfg.wall_range
    pos = np.asarray(state.position)
    nbrs = neighbors.allocate_sph(cfg, jnp.asarray(pos), capacity=48)
    k = nbrs.idx.shape[1]
    walls = pos[a:b]
    j = a + int(np.argmin(np.linalg.norm(walls - np.array([2.5, walls[:, 1].max()]), axis=1)))
    crowd = pos.copy()
    ang = np.linspace(0, 2 * np.pi, 28, endpoint=False)
    crowd[:28] = pos[j] + np.array([0.0, 0.6 * cfg.dx]) + 0.15 * cfg.cutoff * np.stack([np.cos(ang), np.sin(ang)], 1)
    count = len({i for i in range(28) if np.linalg.norm(crowd[i] - crowd[j]) < cfg.wall_cutoff})
    assert count > neighbors.wall_capacity(k)
    over = _jit_update(cfg)(
        jnp.asarray(crowd), nbrs._replace(reference=nbrs.reference + 1.0))
    assert max(np.bincount([i for i, _ in brute_wall_pairs(crowd, cfg)])) <= k  # the rows fit in K
    assert bool(neighbors.overflowed(over)) and int(over.overflow) & neighbors.SPH_WALL_ROWS
    wall_need = max(np.bincount([i for i, _ in brute_wall_pairs(crowd, cfg) if a <= i < b]))
    assert (f"SPH–SPH list: a dynamic-wall row needs {wall_need} non-wall neighbours, capacity "
            f"wall_capacity(K) = {neighbors.wall_capacity(k)} (K = {k})") in neighbors.describe_overflow(cfg, over)
    fresh = neighbors.reallocate_sph(cfg, over, jnp.asarray(crowd), [pos, crowd])
    assert not bool(neighbors.overflowed(fresh))
    assert neighbors.wall_capacity(fresh.idx.shape[1]) >= count
    assert list_pairs(fresh.idx, n) == brute_wall_pairs(crowd, cfg)


def test_wall_skin_keeps_the_list_while_fluid_slides_over_walls(dam_break_small):
    """Walls never move, so a pair with a wall particle, listed out to 2h + wall skin, is missed
    only once the other particle alone has moved by the wall skin (neighbors.stale._sph_list_stale).
    All fluid sliding by 0.9 wall skin (1.44 skin: the classic and the old relative test would
    rebuild) keeps the list, and it still holds every pair within 2h (brute force); by 1.05 wall
    skin it rebuilds. Random smooth displacement fields of the fluid (translation up to 0.9 wall
    skin plus a wave): a kept list always holds every pair within 2h, and some are kept although
    fluid next to the walls moved more than the skin."""
    cfg, _, state = dam_break_small
    n, nf = cfg.n_sph, cfg.n_fluid
    pos = np.asarray(state.position)
    # K = 32 as test_wall_rows_list_their_non_wall_neighbours: the same list and compiled update
    nbrs = neighbors.allocate_sph(cfg, jnp.asarray(pos), capacity=32)
    update = _jit_update(cfg)
    skin, wall_skin = cfg.verlet_skin, cfg.verlet_wall_skin
    assert wall_skin == pytest.approx(1.6 * skin)

    def moved_by(shift):
        p = pos.copy()
        p[:nf] += shift
        return p

    def within_support(p):  # every pair within 2h that a list must hold (no wall–wall pair)
        return brute_wall_pairs(p, cfg.replace(skin=1e-12, wall_skin=1e-12))

    slid = moved_by(np.array([0.9 * wall_skin, 0.0]))
    kept = update(jnp.asarray(slid), nbrs)
    assert int(kept.rebuilds) == 0
    assert within_support(slid) <= list_pairs(kept.idx, n)
    assert int(update(jnp.asarray(moved_by(np.array([1.05 * wall_skin, 0.0]))), nbrs).rebuilds) == 1
    rng = np.random.default_rng(21)
    kept_far = 0
    for _ in range(10):
        shift = rng.uniform(-0.9, 0.9, 2) * wall_skin
        k = rng.uniform(2, 8, 2) * rng.choice([-1, 1], 2)
        wave = rng.uniform(0, 0.5) * skin * np.sin(pos[:nf] @ k)[:, None] * rng.normal(size=2) / np.sqrt(2)
        new = pos.copy()
        new[:nf] += shift + wave
        new[:nf, 1] = np.maximum(new[:nf, 1], pos[:nf, 1].min() - 0.2 * cfg.dx)  # not through the bed
        out = update(jnp.asarray(new), nbrs)
        if int(out.rebuilds) == 0:
            assert within_support(new) <= list_pairs(out.idx, n)
            kept_far += np.max(np.linalg.norm(new[:nf] - pos[:nf], axis=1)) > skin
        else:
            assert not bool(neighbors.overflowed(out))
            assert list_pairs(out.idx, n) == brute_wall_pairs(new, cfg)
    assert kept_far >= 3


def test_allocate_at_honours_both_capacities():
    """neighbors.allocate_at (ensembles: every member's list at common capacities) builds the lists
    at exactly the (K, cell capacity) it is given when they exceed the need; the cell capacity was
    once passed into allocate_sph's ``headroom`` slot and ignored."""
    from jaxsph.scenes import dam_break

    cfg, _, state = dam_break.build(dx=0.05, dtype="float64")
    caps = neighbors.capacities(neighbors.allocate(cfg, state))
    bigger = tuple(c + 8 for c in caps)
    assert neighbors.capacities(neighbors.allocate_at(cfg, state, bigger)) == bigger


def test_allocate_returns_scene_neighbours_for_every_scene(dam_break_small):
    """neighbors.allocate returns one type, SceneNeighbors(sph, points, dem), each list None when
    unused: the SPH-only dam break (the SPH–SPH list alone), the coupled sedimentation scene
    (SPH–SPH and SPH-to-disk lists) and one dry disk (no list at all, which once was None)."""
    from jaxsph.config import DemModel
    from jaxsph.scenes import sedimentation
    from jaxsph.state import make_dem_state, make_state

    cfg, _, state = dam_break_small
    nbrs = neighbors.allocate(cfg, state)
    assert isinstance(nbrs, neighbors.SceneNeighbors)
    assert isinstance(nbrs.sph, neighbors.SphNeighbors) and nbrs.points is None and nbrs.dem is None
    assert neighbors.sph_part(nbrs) is nbrs.sph
    assert neighbors.capacities(nbrs) == (nbrs.sph.idx.shape[1], nbrs.sph.cells.cell_capacity)

    cfg, _, state = sedimentation.build(dx=2.0e-3, dtype="float64")
    nbrs = neighbors.allocate(cfg, state)
    assert isinstance(nbrs, neighbors.SceneNeighbors)
    assert isinstance(nbrs.sph, neighbors.SphNeighbors) and isinstance(nbrs.points, neighbors.PointNeighbors)
    assert nbrs.dem is None and not bool(neighbors.overflowed(nbrs))

    dry = SceneConfig(name="dry", n_fluid=0, n_wall=0, dx=0.01, h=0.01, box=(1.0, 1.0), n_points=1,
                      physics=Physics(fluid=None, walls=None, dem=DemModel()), dtype="float64")
    disk = make_dem_state(np.array([[0.5, 0.5]]), 0.01, 2500.0, dtype="float64")
    state = make_state(np.zeros((0, 2)), 0.0, np.zeros(0), np.zeros(0), dtype="float64", dem=disk)
    nbrs = neighbors.allocate(dry, state)
    assert nbrs == neighbors.SceneNeighbors(None, None, None)
    assert neighbors.capacities(nbrs) == () and not bool(neighbors.overflowed(nbrs))
    assert neighbors.update(dry, state.position, disk.position, nbrs) == nbrs


# ---- overflow codes and their messages ------------------------------------------------------

def test_point_and_dem_overflow_codes_name_the_list_need_and_capacity(jittered):
    """Points allocated far from the fluid (Kc = 1) and then moved into it overflow the
    SPH-to-points rows; disks allocated apart (K = 1) and then piled into one cell overflow the
    DEM–DEM rows and cells. Each list's code holds its own bits (OR-ed over a scene), and
    describe_overflow names the list, the need (brute force) and the capacity."""
    from jaxsph.config import DemModel
    from jaxsph.neighbors import cells as C, dem as D

    cfg, pos, _ = jittered
    rng = np.random.default_rng(2)
    far = 1.2 + rng.uniform(0.0, 0.2, (6, 2))  # no SPH particle within reach
    pn = neighbors.allocate_points(cfg, jnp.asarray(pos), jnp.asarray(far), capacity=1)
    assert pn.idx.shape[1] == 1 and int(pn.overflow) == 0
    inside = 0.5 + rng.uniform(-0.05, 0.05, (6, 2))
    moved = jax.jit(functools.partial(neighbors.update_points, cfg))(jnp.asarray(pos), jnp.asarray(inside), pn)
    assert int(moved.overflow) == neighbors.POINT_ROWS
    need = max(np.bincount([m for m, _ in brute_point_pairs(inside, pos, 2 * H_C + cfg.verlet_skin)]))
    assert neighbors.describe_overflow(cfg, moved) == (
        f"SPH-to-points list: a point needs {need} SPH neighbours, capacity Kc = 1")

    dem_cfg = SceneConfig(name="disks", n_fluid=0, n_wall=0, dx=0.01, h=0.01, box=(1.0, 1.0), n_points=12,
                          physics=Physics(fluid=None, walls=None, dem=DemModel(pair_cutoff=0.03)), dtype="float64")
    apart = lattice(4, 0.2, 0.1)[:12]
    dn = neighbors.allocate_dem(dem_cfg, jnp.asarray(apart), capacity=1)
    assert dn.idx.shape[1] == 1 and int(dn.overflow) == 0
    piled = 0.5 + rng.uniform(-0.01, 0.01, (12, 2))
    over = jax.jit(functools.partial(neighbors.update_dem, dem_cfg))(jnp.asarray(piled), dn)
    assert int(over.overflow) == neighbors.DEM_ROWS | neighbors.DEM_CELLS
    scene = neighbors.SceneNeighbors(None, moved, over)
    assert int(neighbors.overflow_code(scene)) == neighbors.POINT_ROWS | neighbors.DEM_ROWS | neighbors.DEM_CELLS
    k_need = max(np.bincount([i for i, _ in brute_pairs(piled, dem_cfg.dem_cutoff)]))
    cell_need = C._cell_occupancy(D._dem_search(dem_cfg), jnp.asarray(piled))
    assert neighbors.describe_overflow(dem_cfg, over) == (
        f"DEM–DEM list: a disk needs {k_need} neighbours, capacity K = 1; "
        f"DEM–DEM list: a cell needs {cell_need} disk slots, cell capacity = {dn.cells.cell_capacity}")


def test_allocate_at_too_few_candidate_slots_is_named(dam_break_small):
    """A scene's lists allocated at a candidate capacity below the need (allocate_at with a
    capacities tuple) carry the SPH_CELLS bit from the start, and describe_overflow says how many
    candidate slots a particle needs."""
    from jaxsph.neighbors import strips

    cfg, _, state = dam_break_small
    k, _ = neighbors.capacities(neighbors.allocate(cfg, state))
    nbrs = neighbors.allocate_at(cfg, state, (k, 10))
    assert neighbors.capacities(nbrs) == (k, 10) and int(neighbors.overflow_code(nbrs)) == neighbors.SPH_CELLS
    need = strips._sph_candidates(strips._sph_grid(cfg), state.position)
    assert neighbors.describe_overflow(cfg, nbrs, [state]) == (
        f"SPH–SPH list: a particle needs {need} candidate slots, candidate capacity = 10")


def test_run_names_the_overflow_it_cannot_fix(dam_break_runs, monkeypatch, caplog):
    """driver.run logs each recomputation with the decoded overflow, and when it may recompute
    no more (MAX_RECOMPUTES = 0 here) its SimulationError names the list, the need and the
    capacity (the tight dam-break list: K = the initial occupancy, rows overflow first). Both runs
    reuse the compiled rollouts of dam_break_runs."""
    import logging

    from jaxsph import driver

    r = dam_break_runs
    k0 = r["nb_tight"].sph.idx.shape[1]
    kw = dict(n_frames=8, steps_per_frame=25, frames_per_chunk=2, progress=False)
    with caplog.at_level(logging.INFO, logger="jaxsph.driver"):
        again = driver.run(r["cfg"], r["params"], r["state0"], nbrs=r["nb_tight"], **kw)
    assert again.recomputed_chunks == r["tight"].recomputed_chunks
    logged = [m for m in caplog.messages if "recomputing the chunk" in m]
    assert len(logged) == again.recomputed_chunks and "SPH–SPH list: a row needs" in logged[0]
    assert f"capacity K = {k0}" in logged[0]
    monkeypatch.setattr(driver, "MAX_RECOMPUTES", 0)
    with pytest.raises(driver.SimulationError, match=rf"still overflowing .*: SPH–SPH list: a row needs \d+ "
                                                        rf"neighbours, capacity K = {k0}"):
        driver.run(r["cfg"], r["params"], r["state0"], nbrs=r["nb_tight"], **kw)


# ---- phase-group sub-lists -------------------------------------------------------------------

def brute_group_pairs(pos, cfg, name):
    """All-pairs reference of one phase group: (row relative to the group's first row, neighbour)
    for every pair within 2h + skin of a row of the group's row phases with a particle of its
    neighbour phases (no wall is in a group)."""
    _, rows, nbr_phases = next(g for g in neighbors.pair_groups(cfg) if g[0] == name)
    a, b = cfg.phase_range(*rows)
    keep = np.zeros(len(pos), bool)
    for p in nbr_phases:
        lo, hi = cfg.phase_range(p)
        keep[lo:hi] = True
    pos = np.asarray(pos)
    d2 = np.sum((pos[a:b, None, :] - pos[None, :, :]) ** 2, axis=-1)
    other = np.arange(len(pos))[None, :] != np.arange(a, b)[:, None]
    i, j = np.nonzero((d2 < cfg.cutoff ** 2) & keep[None, :] & other)
    return set(zip(i.tolist(), j.tolist()))


def _slab():
    from test_fluid_solid import water_on_slab

    return water_on_slab()


def test_phase_groups_are_declared_from_the_scene(dam_break_small):
    """Water with a solid: the interface groups both ways; a rigid body in water: rigid_fluid;
    a scene without those pairings (dam break, dry impact, rings) has none and carries no sub-list."""
    cfg, _, state = _slab()
    assert neighbors.pair_groups(cfg) == (("fluid_solid", ("fluid",), ("solid", "support")),
                                          ("solid_fluid", ("solid", "support"), ("fluid",)))
    cfg_db, _, state_db = dam_break_small
    assert neighbors.pair_groups(cfg_db) == ()
    nb = neighbors.allocate(cfg_db, state_db)
    assert nb.sph.groups == {} and len(neighbors.capacities(nb)) == 2
    from jaxsph import scenes

    for scene, kw in (("abrasive_impact", {}), ("colliding_rings", {})):
        assert neighbors.pair_groups(scenes.build(scene, **kw)[0]) == ()


@pytest.mark.parametrize("builder", ["strips", "jax_md"])
def test_group_sub_lists_hold_exactly_the_group_pairs(builder):
    """Each sub-list holds, per row, exactly the row's neighbours of the group's phases (brute
    force), in the main list's slot order, right after allocation and after a jit Verlet rebuild
    at moved positions, with either SPH–SPH builder; K_g is below K."""
    cfg, _, state = _slab()
    cfg = cfg.replace(sph_search=builder)
    n = cfg.n_sph
    pos = np.asarray(state.position)
    rng = np.random.default_rng(11)
    moved = pos.copy()
    f0, f1 = cfg.fluid_range
    s0, s1 = cfg.solid_range
    moved[f0:f1] += rng.uniform(-0.3, 0.3, (f1 - f0, 2)) * cfg.dx
    moved[s0:s1] += rng.uniform(-0.1, 0.1, (s1 - s0, 2)) * cfg.dx
    default = neighbors.allocate(cfg, state).sph
    k = default.idx.shape[1]
    caps = neighbors.capacities(neighbors.SceneNeighbors(default, None, None))
    names = neighbors.group_names(cfg)
    assert len(caps) == 2 + 2 * len(names) and all(c < k for c in caps[2:2 + len(names)])
    # this slab is small enough for the default M_g (the surface bound) to be every row; a list with
    # M_g a little above the rows that touch in either configuration exercises the row compaction
    need_rows = {g: max(len({i for i, _ in brute_group_pairs(p, cfg, g)}) for p in (pos, moved)) for g in names}
    assert all(default.groups[g].rows.shape[0] >= need_rows[g] for g in names)
    nbrs = neighbors.allocate_sph(cfg, state.position, k, cell_capacity=default.cells.cell_capacity,
                                  group_rows={g: need_rows[g] + 3 for g in names})
    rebuilt = _jit_update(cfg)(jnp.asarray(moved), nbrs._replace(reference=nbrs.reference + 1.0))
    assert int(rebuilt.rebuilds) == 1
    for lst, p in ((nbrs, pos), (rebuilt, moved)):
        assert not bool(neighbors.overflowed(lst))
        main = np.asarray(lst.idx)
        for name, _, _ in neighbors.pair_groups(cfg):
            g = lst.groups[name]
            rows, sub = np.asarray(g.rows), np.asarray(g.idx)
            a, b = neighbors.group_rows(cfg, name)
            want = brute_group_pairs(p, cfg, name)
            assert want  # the interface exists
            assert list_pairs(g, n) == want
            # the rows: exactly those with a group neighbour, ascending, then padding R_g; fewer than R_g
            touching = sorted({i for i, _ in want})
            assert list(rows[:len(touching)]) == touching and (rows[len(touching):] == b - a).all()
            assert len(rows) < b - a
            for slot, i in enumerate(touching):  # slot order: the main row's entries of those phases, in order
                got = sub[slot][sub[slot] < n]
                assert list(got) == [j for j in main[a + i] if (i, j) in want]


def test_group_overflow_is_decoded_and_recovered():
    """A sub-list allocated too small for a moved state (too few slots K_g, or too few rows M_g)
    overflows with SPH_GROUP_ROWS alone (K suffices); describe_overflow names the group, the need
    and the capacity; reallocate grows that capacity only (K and the cell capacity stay) and the
    new sub-lists hold every group pair. allocate_at round-trips the capacities (ensembles,
    checkpoints)."""
    cfg, _, state = _slab()
    n = cfg.n_sph
    pos = np.asarray(state.position)
    nbrs = neighbors.allocate(cfg, state).sph
    k, cells = nbrs.idx.shape[1], nbrs.cells.cell_capacity
    caps = neighbors.group_names(cfg)
    # the fluid pressed 0.6 dx into the slab: the fluid rows near it get more solid neighbours
    pressed = pos.copy()
    f0, f1 = cfg.fluid_range
    pressed[f0:f1, 1] -= 0.6 * cfg.dx
    need = max(np.bincount([i for i, _ in brute_group_pairs(pressed, cfg, "fluid_solid")]))
    small = neighbors.allocate_sph(cfg, jnp.asarray(pos), k, cell_capacity=cells,
                                   group_capacity={"fluid_solid": need - 1})
    assert small.groups["fluid_solid"].idx.shape[1] < need
    over = _jit_update(cfg)(jnp.asarray(pressed), small._replace(reference=small.reference + 1.0))
    assert int(over.overflow) == neighbors.SPH_GROUP_ROWS
    k_g = small.groups["fluid_solid"].idx.shape[1]
    msg = neighbors.describe_overflow(cfg, over)
    assert (f"SPH–SPH list: a row of group fluid_solid (fluid rows) needs {need} solid+support neighbours, "
            f"capacity K_g = {k_g}") == msg
    fresh = neighbors.reallocate_sph(cfg, over, jnp.asarray(pressed), [pos, pressed])
    assert not bool(neighbors.overflowed(fresh))
    assert fresh.idx.shape[1] == k and fresh.cells.cell_capacity == cells
    assert fresh.groups["fluid_solid"].idx.shape[1] >= need
    assert fresh.groups["solid_fluid"].idx.shape == small.groups["solid_fluid"].idx.shape
    for name in caps:
        assert list_pairs(fresh.groups[name], n) == brute_group_pairs(pressed, cfg, name)
    # M_g: too few rows for the solid rows that touch the pressed fluid -> the same bit, named
    # as a row capacity, and the reallocation grows M_g of that group only
    rows_need = len({i for i, _ in brute_group_pairs(pressed, cfg, "solid_fluid")})
    few = neighbors.allocate_sph(cfg, jnp.asarray(pos), k, cell_capacity=cells, group_rows={"solid_fluid": rows_need - 1})
    assert few.groups["solid_fluid"].rows.shape[0] == rows_need - 1
    over = _jit_update(cfg)(jnp.asarray(pressed), few._replace(reference=few.reference + 1.0))
    assert int(over.overflow) == neighbors.SPH_GROUP_ROWS
    assert neighbors.describe_overflow(cfg, over) == (
        f"SPH–SPH list: group solid_fluid needs {rows_need} solid+support rows with fluid neighbours, "
        f"row capacity M_g = {rows_need - 1}")
    grown = neighbors.reallocate_sph(cfg, over, jnp.asarray(pressed), [pos, pressed])
    assert not bool(neighbors.overflowed(grown))
    assert grown.groups["solid_fluid"].rows.shape[0] >= rows_need
    assert grown.groups["fluid_solid"].rows.shape == few.groups["fluid_solid"].rows.shape
    assert list_pairs(grown.groups["solid_fluid"], n) == brute_group_pairs(pressed, cfg, "solid_fluid")
    scene = neighbors.SceneNeighbors(fresh, None, None)
    again = neighbors.allocate_at(cfg, state._replace(position=jnp.asarray(pressed)), neighbors.capacities(scene))
    assert neighbors.capacity_key(again) == neighbors.capacity_key(scene)
