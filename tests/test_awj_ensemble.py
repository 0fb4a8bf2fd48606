"""Release-position ensemble of the jet case (issue #12 item 5): awj_impact with a Type 1 abrasive,
members over the abrasive's offset across the jet, one vmapped rollout (jaxsph.ensemble), float64.

Scene: jaxsph.scenes.awj_study.TINY (tests/test_inlet.py's small jet: 6 columns at dx = 0.06 mm onto
1.44 mm x 0.36 mm of copper; the abrasive 0.3 mm above the copper, contact at ~0.6 µs) with
refill_rows = 1, so the buffer is refilled (slots jump from the parking lot to the inlet, a forced
neighbour rebuild) every row, ~140 steps at 200 m/s. Three members: offsets −o and +o at V = 200 m/s
and offset 0 at V = 240 m/s (params batched, dt shared), so the third member refills at other steps
than the first two and the shared rebuild decision (lax.pmax over "members") must rebuild every member's
lists at each member's refill. 8 frames x 50 steps = 400 steps (0.85 µs): approach, contact,
first plastic strain.

References: each member's own driver.run from the same prepared state and lists (equal to
round-off: the batch only rebuilds some lists earlier, which reorders pair sums); the mirror
symmetry of the scene about the jet axis (offsets ±o give mirrored runs); a brute-force pair
search at the final positions.

Pool growth (test_an_ensemble_whose_pool_runs_dry_grows_every_member): tests/test_pool_growth.py's
small jet without an abrasive, built with 2 parked slots and a refill every row (6 slots), so the
fast member's first refill (~step 60 at 240 m/s) runs its pool dry; the ensemble against the same
members built with the grown pool from t = 0.
"""
import numpy as np
import pytest

from jaxsph import boundaries, driver, ensemble, integrate
from jaxsph.scenes import awj_study
from jaxsph.scenes import awj_impact as A
from jaxsph.state import PARKED

from conftest import SMALL_JET
from test_neighbors import brute_pairs, list_pairs

NF, SPF = 8, 50
OVER = dict(awj_study.TINY, refill_rows=1, dtype="float64")
V0, V_FAST = 200.0, 240.0


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def jet_ensemble():
    o = 0.8 * awj_study.max_offset(**OVER)
    cfg, params, states = awj_study.build_members([-o, o], **OVER)
    cfg3, params3, state3 = A.build(abrasive="dem", offset=0.0, jet_speed=V_FAST, dt=float(params.dt), **OVER)
    assert cfg3 == cfg  # the jet speed is a param: one compiled program for all members
    pbatch = ensemble.stack([params, params, params3])
    traces = integrate.trace_count()
    batch, nbrs = ensemble.prepare(cfg, pbatch, ensemble.stack(states + [state3]), params_axis=0, headroom=1.4)
    save = A.make_save(cfg, fields=False)
    kw = dict(n_frames=NF, steps_per_frame=SPF, save_fn=save)
    res = ensemble.run_ensemble(cfg, pbatch, batch, nbrs, params_axis=0, **kw)
    singles = [driver.run(cfg, p, ensemble.member(batch, i), nbrs=ensemble.member(nbrs, i), frames_per_chunk=NF,
                          progress=False, **kw) for i, p in enumerate((params, params, params3))]
    return dict(cfg=cfg, params=params, offsets=(-o, o, 0.0), states=states + [state3], res=res, singles=singles,
                traces=integrate.trace_count() - traces)


def test_members_share_one_config_and_compile_once(jet_ensemble):
    """The members have one config (same particle counts) and the batch ran without reallocating;
    the rollout was traced twice: once vmapped, once for the three single runs (0 if another
    module compiled the same program first)."""
    e = jet_ensemble
    cfg, res = e["cfg"], e["res"]
    assert (cfg.n_fluid, cfg.n_solid, cfg.n_support, cfg.n_dem) == (546, 144, 48, 1)  # the tiny jet's layout
    assert res.recomputed == 0 and res.n_devices == 1 and res.padded == 0
    assert all(s.recomputed_chunks == 0 for s in e["singles"])
    assert e["traces"] <= 2


def test_refills_happen_at_different_steps_and_every_member_rebuilds(jet_ensemble):
    """Each member refilled its buffer (one row of slots crosses the inlet plane per refill), the
    fast jet at other steps than the others; every member's lists were rebuilt at least as often as alone (one shared
    decision: the same count for all members), far fewer times than there are steps (not a
    rebuild per step, which a batched lax.cond predicate would give), and at the final positions
    the SPH–SPH list holds every pair within 2h (brute force)."""
    e = jet_ensemble
    cfg, res = e["cfg"], e["res"]
    inflow = np.asarray(res.frames["pool_inflow"])  # [member, frame]
    assert np.all(inflow[:, -1] >= 2 * cfg.physics.inlet.columns)  # >= 2 refills of one row each
    assert not np.array_equal(inflow[0], inflow[2])  # the fast jet refills at other steps
    np.testing.assert_array_equal(inflow[0], inflow[1])
    rebuilds = np.asarray(res.nbrs.sph.rebuilds)
    single = [int(s.nbrs.sph.rebuilds) for s in e["singles"]]
    print(f"SPH-SPH rebuilds: batched {rebuilds.tolist()}, single {single}; inflow {inflow[:, -1].tolist()}")
    assert len(set(rebuilds.tolist())) == 1
    assert rebuilds[0] >= max(single) and rebuilds[0] < NF * SPF // 4
    assert rebuilds[0] > single[0] or rebuilds[0] > single[2]  # the members' refills differ: extra rebuilds
    for i in range(3):
        s, nb = ensemble.member(res.state, i), ensemble.member(res.nbrs, i)
        pos = np.asarray(s.position)
        have = list_pairs(nb.sph.idx, cfg.n_sph)
        want = brute_pairs(pos, 2 * cfg.h)
        assert want <= have, f"member {i}: {len(want - have)} pairs within 2h missing"


def test_members_equal_their_single_runs(jet_ensemble):
    """Every member's final positions, velocities and densities (all particles) and its abrasive
    and plastic-strain frames equal its own driver.run to 1e-10 relative (measured ~1e-15)."""
    e = jet_ensemble
    res = e["res"]
    worst = 0.0
    for i, single in enumerate(e["singles"]):
        out = ensemble.member(res.state, i)
        for key in ("position", "velocity", "density"):
            worst = max(worst, rel(getattr(out, key), getattr(single.state, key)))
        for key in ("abrasive_position", "abrasive_velocity", "max_plastic_strain", "target_plastic_work", "pool_inflow"):
            worst = max(worst, rel(res.frames[key][i], single.frames[key]))
        np.testing.assert_array_equal(np.asarray(out.pool.role), np.asarray(single.state.pool.role))
    print(f"max relative member-vs-single difference: {worst:.2e}")
    assert worst <= 1e-10


def test_impact_metrics_against_offset(jet_ensemble):
    """Every member hit the copper (first contact within the run, below the jet speed, plastic
    strain > 0.05) and the runs at ±o are mirror images: equal impact speed, crater depth and peak
    plastic strain, opposite lateral velocity, to 1e-9 relative (mirror symmetry of the scene
    about the jet axis; measured ~1e-14)."""
    e = jet_ensemble
    cfg, res = e["cfg"], e["res"]
    m = [awj_study.member_metrics(cfg, e["states"][i], ensemble.member(res.state, i), ensemble.member(res.frames, i))
         for i in range(3)]
    for i, mi in enumerate(m):
        print(f"offset {e['offsets'][i] * 1e3:+.4f} mm: {mi}")
        assert 0.3 < mi["contact_time_us"] < 0.8
        assert 150.0 < mi["contact_speed_m_per_s"] < 245.0
        assert mi["max_plastic_strain"] > 0.05 and mi["crater_depth_um"] > 1.0
    for key in ("contact_speed_m_per_s", "crater_depth_um", "max_plastic_strain", "plastic_work_J_per_m"):
        assert m[0][key] == pytest.approx(m[1][key], rel=1e-9), key
    vx = [mi["final_velocity_m_per_s"][0] for mi in m]
    assert vx[0] == pytest.approx(-vx[1], rel=1e-9) and abs(vx[0]) > 0.1  # pushed off-axis, mirrored
    assert m[2]["contact_time_us"] < m[0]["contact_time_us"]  # the faster jet arrives earlier


def test_bad_ensemble_inputs_are_refused():
    with pytest.raises(ValueError, match=r"members = 0: must be an integer >= 1"):
        awj_study.offsets(0, **OVER)
    with pytest.raises(ValueError, match=r"span = 1.5: must be a number in \[0, 1\]"):
        awj_study.offsets(3, span=1.5, **OVER)
    with pytest.raises(ValueError, match=r"headroom = 0.5: must be a finite number >= 1"):
        ensemble.with_headroom((24, 70), 0.5)
    assert ensemble.with_headroom((24, 70), 1.4) == (40, 104)


GROW = dict(SMALL_JET, abrasive="none", reserve=-354, refill_rows=1)  # 2 parked slots, 6 per refill
GROW_NF, GROW_SPF = 2, 60


# slow (39 s of CI): the single run's pool growth stays fast in tests/test_pool_growth.py, and so does
# the ensemble's refused growth (test_an_ensemble_growth_refused_names_why)
@pytest.mark.slow
def test_an_ensemble_whose_pool_runs_dry_grows_every_member():
    """Two members (240 and 200 m/s, params batched): the fast one's pool runs dry, so both members'
    start states are grown to one pool of boundaries.grown_size (114 -> 171 slots) and the rollout is
    recomputed from t = 0 (grown_pools == 1, one compile more); member by member it equals the
    ensemble built with that pool from the start, at the same capacities: the same slots in the same
    roles and the pool's series exactly, positions, velocities, densities and every frame to 1e-10
    relative (the first rates were evaluated on lists of the old box: round-off; measured 2e-16)."""
    cfg0, params, slow = A.build(**GROW)
    cfg_fast, params_fast, fast = A.build(jet_speed=V_FAST, dt=float(params.dt), **GROW)
    assert cfg_fast == cfg0
    pbatch = ensemble.stack([params_fast, params])
    kw = dict(n_frames=GROW_NF, steps_per_frame=GROW_SPF, params_axis=0)

    def make_save(cfg):
        return A.make_save(cfg, fields=False)

    batch, nbrs = ensemble.prepare(cfg0, pbatch, ensemble.stack([fast, slow]), params_axis=0)
    traces = integrate.trace_count()
    res = ensemble.run_ensemble(cfg0, pbatch, batch, nbrs, make_save=make_save, **kw)
    traces = integrate.trace_count() - traces
    cfg = res.cfg
    assert res.grown_pools == 1 and cfg.n_fluid == boundaries.grown_size(cfg0) > cfg0.n_fluid
    assert traces <= 2 + res.recomputed  # the built pool's program and the grown pool's (0 if compiled before)
    role = np.asarray(res.state.pool.role)
    assert role.shape == (2, cfg.n_fluid)
    assert np.any(role[0, cfg0.n_fluid:] != PARKED)  # the fast member's refill took new slots
    assert np.all(role[1, cfg0.n_fluid:] == PARKED)  # the slow one's shortfall did not decide the growth

    grown = [boundaries.grow_pool(cfg0, p, s, cfg.n_fluid) for p, s in ((params_fast, fast), (params, slow))]
    assert all(c == cfg for c, _ in grown)  # the growth rule's geometry follows the final size only
    ref_batch, ref_nbrs = ensemble.prepare(cfg, pbatch, ensemble.stack([s for _, s in grown]), params_axis=0,
                                           caps=ensemble.capacities(res.nbrs))
    ref = ensemble.run_ensemble(cfg, pbatch, ref_batch, ref_nbrs, save_fn=make_save(cfg), **kw)
    assert ref.grown_pools == 0 and ref.cfg == cfg
    worst = 0.0
    for i in range(2):
        a, b = ensemble.member(res.state, i), ensemble.member(ref.state, i)
        np.testing.assert_array_equal(np.asarray(a.pool.role), np.asarray(b.pool.role))
        for name in ("position", "velocity", "density"):
            worst = max(worst, rel(getattr(a, name), getattr(b, name)))
        for name in ("time", "pool_free", "pool_buffer", "pool_parked", "pool_inflow", "pool_outflow"):
            np.testing.assert_array_equal(res.frames[name][i], ref.frames[name][i], err_msg=name)
        for name in res.frames:
            worst = max(worst, rel(res.frames[name][i], ref.frames[name][i]))
    print(f"grown ensemble vs the one built with the grown pool: max relative difference {worst:.2e}")
    assert worst <= 1e-10
