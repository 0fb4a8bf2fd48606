"""Release-position ensemble of the jet case (awj_impact, Type 1 abrasive): the abrasive's offset
across the jet vmapped in one compiled rollout (member axis sharded over the visible devices), its
impact speed, crater depth and peak plastic strain against the offset, the batched wall time
against the members one after another, and the largest difference of a member from its own
single run (driver.run). One JSON object per line: one per member, then "awj_ensemble_vs_single",
then "awj_ensemble_timing". The batch rebuilds every member's lists when any member needs it, so
its summation order differs from a single run's; over a long float32 jet that rounding grows
(the contact is chaotic), so the vs-single record also gives the largest absolute difference of
each impact metric (contact time and speed, crater depth, peak ε_p) beside the state's.

    python scripts/awj_ensemble.py [--size tiny|ci|full] [--members 8] [--t-end 0.9e-6] [--frames 18]
                                   [--dtype float32] [--span 0.8] [--repeats 1] [--devices 1]

--size tiny: tests/test_inlet.py's small jet with the abrasive 0.3 mm above the copper (contact at
~0.6 µs); ci: the validation's dx = 0.12 mm; full: the paper's dx = 0.06 mm (hours on a CPU).
--devices N asks XLA for N host devices (set before JAX starts) and shards the members over them.

An inlet pool that runs dry in any member grows every member's (ensemble.run_ensemble with
make_save=, recomputed from t = 0); the single runs, the metrics and the timing then start from the
members grown to that pool (ensemble.grow_pool, the same states the batch finally ran from), and
"awj_ensemble_vs_single" counts the growths (grown_pools).
"""
from __future__ import annotations

import argparse
import json
import os


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="tiny")
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--t-end", type=float, default=0.9e-6, help="end time [s]")
    ap.add_argument("--frames", type=int, default=18)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--span", type=float, default=0.8, help="offsets from -span to +span x the largest one")
    ap.add_argument("--repeats", type=int, default=1, help="timed repeats of each way (the minimum is reported)")
    ap.add_argument("--headroom", type=float, default=1.4, help="neighbour capacities x the worst member's needs")
    ap.add_argument("--devices", type=int, default=1, help="XLA host devices (CPU) to shard the members over")
    a = ap.parse_args(argv)
    for name in ("members", "frames", "repeats", "devices"):
        if getattr(a, name) < 1:
            raise ValueError(f"--{name} = {getattr(a, name)}: must be an integer >= 1")
    if not a.t_end > 0:
        raise ValueError(f"--t-end = {a.t_end}: must be > 0 [s]")
    if a.devices > 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_force_host_platform_device_count={a.devices}").strip()
    import jax

    if a.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxsph import boundaries, driver, ensemble, integrate
    from jaxsph.scenes import awj_study
    from jaxsph.scenes import awj_impact as A

    def make_save(cfg):  # the scalar frames of each config (a pool that grows changes the config)
        return A.make_save(cfg, fields=False)

    over = dict(awj_study.size_overrides(a.size), dtype=a.dtype)
    offs = awj_study.offsets(a.members, a.span, **over)
    cfg, params, states = awj_study.build_members(offs, **over)
    n_frames, spf = A.run_plan(cfg, params, t_end=a.t_end, n_frames=a.frames)
    batch0 = ensemble.stack(states)
    batch, nbrs = ensemble.prepare(cfg, params, batch0, headroom=a.headroom)
    kw = dict(n_frames=n_frames, steps_per_frame=spf)
    traces = integrate.trace_count()
    res = ensemble.run_ensemble(cfg, params, batch, nbrs, make_save=make_save, **kw)
    caps = ensemble.capacities(res.nbrs)
    if res.grown_pools:  # the members grown to the pool the batch finally ran with (one growth to it is the same)
        states = [boundaries.grow_pool(cfg, params, s, res.cfg.n_fluid)[1] for s in states]
        cfg, batch, nbrs = ensemble.grow_pool(cfg, params, batch, nbrs, n_fluid=res.cfg.n_fluid)
    if res.recomputed or res.grown_pools:  # the lists the batch finally ran with, for the single runs and the timing
        nbrs, _ = ensemble.allocate_neighbors(cfg, batch, caps)
    for i, o in enumerate(offs):
        m = awj_study.member_metrics(cfg, states[i], ensemble.member(res.state, i), ensemble.member(res.frames, i))
        print(json.dumps(dict(case="awj_ensemble_member", size=a.size, offset_mm=float(o) * 1e3, **m)), flush=True)

    # the members alone (driver.run from the same prepared state and lists) against the batch
    worst, worst_key = 0.0, ""
    rebuilds_single = []
    metric_diff = {}  # the impact metrics of each member against its single run: largest |difference|
    for i in range(a.members):
        # (of the batch's final config, in which no member ran dry: the single runs do not grow)
        single = driver.run(cfg, params, ensemble.member(batch, i), nbrs=ensemble.member(nbrs, i),
                            frames_per_chunk=n_frames, progress=False, make_save=make_save, **kw)
        rebuilds_single.append(int(single.nbrs.sph.rebuilds))
        out = ensemble.member(res.state, i)
        mb = awj_study.member_metrics(cfg, states[i], out, ensemble.member(res.frames, i))
        ms = awj_study.member_metrics(cfg, states[i], single.state, single.frames)
        for key in ("contact_time_us", "contact_speed_m_per_s", "crater_depth_um", "max_plastic_strain"):
            metric_diff[key] = max(metric_diff.get(key, 0.0), abs(mb[key] - ms[key]))
        for key in ("position", "velocity", "density"):
            x, y = (np.asarray(v, np.float64) for v in (getattr(out, key), getattr(single.state, key)))
            d = float(np.max(np.abs(x - y)) / np.max(np.abs(y)))
            if d > worst:
                worst, worst_key = d, f"state.{key}"
        for key in ("abrasive_velocity", "abrasive_position", "max_plastic_strain", "target_plastic_work"):
            x, y = np.asarray(res.frames[key][i], np.float64), np.asarray(single.frames[key], np.float64)
            d = float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300))
            if d > worst:
                worst, worst_key = d, f"frames.{key}"
    refills = int(np.sum(np.diff(np.asarray(res.frames["pool_buffer"][0])) > 0))
    print(json.dumps(dict(case="awj_ensemble_vs_single", size=a.size, dtype=a.dtype, members=a.members,
                          max_rel_diff=worst, where=worst_key, max_abs_metric_diff=metric_diff,
                          capacities=list(caps), recomputed=res.recomputed,
                          grown_pools=res.grown_pools,
                          rebuilds_batched=np.asarray(res.nbrs.sph.rebuilds).tolist(),
                          rebuilds_single=rebuilds_single, refill_frames=refills,
                          rollout_traces=integrate.trace_count() - traces)), flush=True)

    timing = ensemble.time_ensemble(cfg, params, batch, nbrs, repeats=a.repeats, save_fn=make_save(cfg), **kw)
    steps = n_frames * spf
    n = cfg.n_sph
    print(json.dumps(dict(case="awj_ensemble_timing", size=a.size, dtype=a.dtype, backend=jax.default_backend(),
                          devices=timing["n_devices"], members=a.members, particles=n, n_fluid_slots=cfg.n_fluid,
                          steps=steps, t_end_us=steps * float(params.dt) * 1e6,
                          batched_s=timing["batched_s"], sequential_s=timing["sequential_s"],
                          batched_over_sequential=timing["batched_s"] / timing["sequential_s"],
                          particle_steps_per_s_batched=a.members * n * steps / timing["batched_s"],
                          particle_steps_per_s_sequential=a.members * n * steps / timing["sequential_s"])),
          flush=True)


if __name__ == "__main__":
    main()
