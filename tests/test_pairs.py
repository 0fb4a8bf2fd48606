"""The pair layer (jaxsph/pairs.py) and the stage list (physics.STAGES), float64.

Reference for the pass test: the same kernel sum by brute force over all particle pairs in numpy
(no neighbour list, no padding, no blocks), counting only the declared neighbour phases."""
import jax
import numpy as np
import pytest

from jaxsph import config, integrate, neighbors, pairs, physics, scenes
from jaxsph.kernels import SUPPORT, get_kernel

_SMALL_IMPACT = dict(width=1.44e-3, height=0.72e-3, dtype="float64")


@pytest.fixture(scope="module")
def rigid_impact():
    """A small Type 2 impact (phases solid, support, rigid) with its SPH list, the abrasive moved
    onto the copper so that rigid–solid pairs exist."""
    cfg, params, state = scenes.build("abrasive_impact", abrasive="rigid", **_SMALL_IMPACT)
    r0, r1 = cfg.phases["rigid"]
    pos = np.asarray(state.position).copy()
    pos[r0:r1, 1] -= 2.2 * cfg.dx  # into contact range
    state = state._replace(position=jax.numpy.asarray(pos))
    return cfg, state, neighbors.allocate(cfg, state)


@pytest.mark.parametrize("neighbours", [("rigid",), ("solid", "support"), ("solid", "support", "rigid")])
@pytest.mark.parametrize("block", [64, 512])
def test_pass_sums_only_its_neighbour_phases(rigid_impact, neighbours, block):
    """Σ_{b≠a} m_b W_ab over the declared phases, for the solid rows, from a PairPass in blocks of 64
    (several blocks and a tail) or 512 rows, against brute force (1e-12 relative)."""
    cfg, state, nbrs = rigid_impact
    kernel = get_kernel(cfg.kernel)

    def terms(blk):
        return [blk.m_b * kernel.w(blk.geom.r2, cfg.h, cfg.dim)]

    pp = pairs.PairPass("test_sum", ("solid",), neighbours, terms, block=block)
    cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)
    (got,) = pairs.run_pass(cfg, kernel, pp, cols, {}, neighbors.sph_part(nbrs).idx)
    pos, mass = np.asarray(state.position), np.asarray(state.mass)
    keep = np.zeros(len(pos), bool)
    for p in neighbours:
        a, b = cfg.phases[p]
        keep[a:b] = True
    s0, s1 = cfg.phases["solid"]
    r2 = ((pos[s0:s1, None, :] - pos[None, :, :]) ** 2).sum(-1)
    w = np.asarray(kernel.w(r2, cfg.h, cfg.dim)) * (r2 < (SUPPORT * cfg.h) ** 2)
    w[np.arange(s1 - s0), np.arange(s0, s1)] = 0.0  # the lists hold the other particles, not a itself
    want = (w * (mass * keep)[None, :]).sum(1)
    assert want.max() > 0
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-12 * want.max())


def test_pass_rows_must_be_contiguous_phases(rigid_impact):
    cfg, _, _ = rigid_impact
    assert pairs.phase_rows(cfg, ("solid", "support")) == cfg.solid_range
    with pytest.raises(ValueError, match="contiguous"):
        pairs.phase_rows(cfg, ("solid", "rigid"))


@pytest.mark.parametrize("scene, kw, expected", [
    ("dam_break", {"dx": 0.1}, ("fluid", "gravity")),
    ("sedimentation", {}, ("porosity", "fluid", "dem_contacts", "coupling", "newton_euler", "gravity")),
    ("abrasive_impact", {}, ("solid", "dem_contacts", "penalty_contact", "newton_euler", "supports")),
    ("abrasive_impact", {"abrasive": "rigid"}, ("solid", "rigid_loads", "newton_euler", "supports")),
    ("colliding_rings", {}, ("solid",)),
])
def test_a_scene_traces_only_the_stages_it_declares(scene, kw, expected):
    cfg, _, _ = scenes.build(scene, **kw)
    assert physics.active_stages(cfg) == expected
    with pytest.raises(ValueError, match="not active"):
        physics.make_stages(cfg, ("interface",))


def test_phase_ranges_follow_the_phase_table(rigid_impact):
    cfg, _, _ = rigid_impact
    start = 0
    for name, field, _ in config.PHASE_TABLE:
        n = getattr(cfg, field)
        assert cfg.phase_range(name) == (start, start + n)
        assert (name in cfg.phases) == (n > 0)
        start += n
    assert start == cfg.n_sph
    assert list(cfg.phases) == [p for p, _, _ in config.PHASE_TABLE if p in cfg.phases]
    with pytest.raises(ValueError, match="unknown"):
        cfg.phase_range("inlet")


def test_the_interface_stage_alone_conserves_momentum():
    """Stage ``interface`` alone on the water-on-slab scene at a state with random velocities:
    Σ m a over fluid and solid rows vanishes (each pair's two terms are equal and opposite),
    1e-12 of Σ |m a| (a conservation law of the pair bracket)."""
    from test_fluid_solid import water_on_slab

    cfg, params, state = water_on_slab()
    state, nbrs = integrate.prepare(cfg, params, state)
    rng = np.random.default_rng(1)
    state = state._replace(velocity=state.velocity + 0.05 * rng.standard_normal(state.velocity.shape))
    acc_f, _, acc_s, _ = jax.jit(physics.make_interface_rhs(cfg))(params, state, nbrs)
    m = np.asarray(state.mass)
    f0, f1 = cfg.fluid_range
    s0, s1 = cfg.solid_range
    mom = (m[f0:f1, None] * np.asarray(acc_f)).sum(0) + (m[s0:s1, None] * np.asarray(acc_s)).sum(0)
    scale = np.abs(m[f0:f1, None] * np.asarray(acc_f)).sum() + np.abs(m[s0:s1, None] * np.asarray(acc_s)).sum()
    assert scale > 0
    assert np.abs(mom).max() < 1e-12 * scale, (mom, scale)


def _group_scenes():
    from test_fluid_solid import water_on_slab
    from test_rigid import rigid_disk_in_water

    cfg, _, state = water_on_slab()
    cfg_r, _, state_r = rigid_disk_in_water(walls=True, gravity=True, speed=0.5)
    return [(cfg, state), (cfg_r, state_r)]


def test_a_pass_on_its_group_sub_list_sums_what_the_main_list_does():
    """For every phase group of water on a slab and of a rigid disk in water (fluid_solid,
    solid_fluid, rigid_fluid): a pass with the group reads [M_g, K_g] slots (K_g < K; M_g < R_g rows
    at the slab's interface) and gives the same Σ m_b (W_ab, v_ab·∇W_ab) on every row as the pass
    over the main list (0 on the rows it skips), to round-off (float64, blocks of 64 with a tail);
    without the SphNeighbors it names the missing group."""
    names = set()
    for cfg, state in _group_scenes():
        full = neighbors.allocate(cfg, state).sph
        # M_g just above the rows that touch (the default covers every row of these small scenes)
        need = neighbors.groups.group_needs(cfg, full.idx)
        nbrs = neighbors.allocate_sph(cfg, state.position, full.idx.shape[1], cell_capacity=full.cells.cell_capacity,
                                      group_rows={g: n_rows + 3 for g, (_, n_rows) in need.items()})
        kernel = get_kernel(cfg.kernel)
        vel = state.velocity + 0.1 * np.sin(np.arange(state.velocity.size)).reshape(state.velocity.shape)
        cols = pairs.Columns(cfg, state.position, vel, state.mass)

        def terms(blk):
            return [blk.m_b * kernel.w(blk.geom.r2, cfg.h, cfg.dim),
                    blk.m_b * pairs.dot(blk.dv, blk.geom.dx) * blk.geom.grad]

        for name, rows, nbr_phases in neighbors.pair_groups(cfg):
            names.add(name)
            assert nbrs.groups[name].idx.shape[1] < nbrs.idx.shape[1]
            rows = tuple(p for p in rows if p in cfg.phases)
            a, b = cfg.phase_range(*rows)
            if name != "rigid_fluid":
                assert nbrs.groups[name].rows.shape[0] < b - a, name
            main = pairs.PairPass("main", rows, nbr_phases, terms, block=64)
            sub = pairs.PairPass("sub", rows, nbr_phases, terms, block=64, group=name)
            want = jax.jit(lambda nb, pp=main: pairs.run_pass(cfg, kernel, pp, cols, {}, nb))(nbrs.idx)
            got = jax.jit(lambda nb, pp=sub: pairs.run_pass(cfg, kernel, pp, cols, {}, nb))(nbrs)
            for w, g in zip(want, got):
                w, g = np.asarray(w), np.asarray(g)
                assert np.max(np.abs(w)) > 0, name
                np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-13 * np.max(np.abs(w)), err_msg=name)
            with pytest.raises(ValueError, match=f"no neighbour group '{name}'"):
                pairs.run_pass(cfg, kernel, sub, cols, {}, nbrs.idx)
    assert names == {"fluid_solid", "solid_fluid", "rigid_fluid"}


def test_a_pass_must_match_its_group():
    """A pass naming a group with other rows, or with neighbour phases the group does not hold, is
    refused at trace time."""
    cfg, state = _group_scenes()[0]
    nbrs = neighbors.allocate(cfg, state).sph
    kernel = get_kernel(cfg.kernel)
    cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)

    def terms(blk):
        return [blk.m_b]

    for rows, nbr in ((("fluid",), ("fluid",)), (("solid", "support"), ("solid", "support"))):
        pp = pairs.PairPass("bad", rows, nbr, terms, group="fluid_solid")
        with pytest.raises(ValueError, match="group 'fluid_solid' has rows"):
            pairs.run_pass(cfg, kernel, pp, cols, {}, nbrs)
