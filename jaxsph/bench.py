"""Throughput benchmark: one JSON line per dam-break size and per solid case.

``--cases`` picks the dam break (below) and/or the all-SPH solid scenes of :data:`SCENE_CASES`
(:func:`measure_scene`: the abrasive impact as Type 1 and Type 2, the colliding rings, the water
jet's first steps as Type 1 and Type 2; their particle-steps count every moving SPH particle,
parked inlet slots included), the baseline the pair-layer issue is judged by.

For each size (number of FLUID particles n; dam_break dx = sqrt(2/n) in units of L, so
5000 -> 0.02, 20000 -> 0.01, 80000 -> 0.005) the scene is built and prepared, then

1. a first rollout chunk of ``steps`` steps runs from rest (T = 0 -> 1 by default, with
   T = t sqrt(2g/L)); its wall time, compilation included, is ``compile_s``;
2. a second, identical-length chunk continues from its result (T = 1 -> 2: the collapsing
   column and the surge along the bed) and is timed as the steady state, ``wall_s``.

``particle_steps_per_s`` = fluid particles × steps / wall_s. The split of a step:
``forces_ms_per_step`` is the jitted right-hand side alone (``physics.make_rhs``) at the final
state, averaged over ~20 standalone calls (dispatch and transfers included), ``rhs_ms`` the same
right-hand side per call inside one compiled loop (as the rollout runs it), and ``stage_ms`` each
named stage timed alone that way on its real input (:func:`stage_profile`); ``rebuild_ms`` is one forced neighbour-list rebuild
(:func:`forced_rebuild_ms`: ``neighbors.update_sph`` with the Verlet reference moved away), in the same loop. ``rebuilds`` counts
the list rebuilds during the timed chunk.

Run ``python scripts/bench.py --sizes 5000,20000,80000`` or ``jaxsph bench``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

DEFAULT_SIZES = "5000,20000"  # 80000 via --sizes: minutes on a CPU
CASE = "dam_break"
# The solid path's cases (issue #11 compares the pair layer against them): scene, overrides. Their
# throughput counts every SPH particle that moves (solid, rigid), not the supports.
SCENE_CASES = {
    "abrasive_impact_dem": ("abrasive_impact", {"abrasive": "dem"}),
    "abrasive_impact_rigid": ("abrasive_impact", {"abrasive": "rigid"}),
    "colliding_rings": ("colliding_rings", {}),
    "awj_impact_dem": ("awj_impact", {"abrasive": "dem"}),  # the jet's first 2 × SCENE_STEPS steps
    "awj_impact_rigid": ("awj_impact", {"abrasive": "rigid"}),
}
SCENE_STEPS = 200  # steps per chunk of a solid case (the impact's contact starts within them)
MAX_RETRIES = 3  # chunk recomputations after a neighbour-list overflow


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--sizes", default=DEFAULT_SIZES,
                        help=f"comma-separated fluid particle counts (default {DEFAULT_SIZES}; e.g. "
                             "5000,20000,80000)")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per chunk (default: the steps covering one unit of T = t sqrt(2g/L), "
                             "so the timed chunk covers T = 1..2)")
    parser.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    parser.add_argument("--h-factors", default=None,
                        help="comma-separated h/dx values to measure (default: the scene's, 1.5); "
                             "e.g. 1.25,1.5 to compare the paper's h with the validated default")
    parser.add_argument("--cases", default=CASE,
                        help=f"comma-separated cases: {CASE} (--sizes apply) and/or the all-SPH solid scenes "
                             f"{', '.join(SCENE_CASES)} (at their default size, or --set)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a solid case's scene default (repeatable), e.g. dx=5e-3 for a quick run")
    parser.add_argument("--force-calls", type=int, default=20, help="calls averaged for forces_ms_per_step")
    parser.add_argument("--rebuild-calls", type=int, default=10, help="calls averaged for rebuild_ms")
    return parser


def dx_for(n_fluid: int) -> float:
    """dam_break spacing (units of L) giving about n_fluid fluid particles: (1/dx)(2/dx) = n."""
    if n_fluid <= 0:
        raise ValueError(f"size {n_fluid}: must be a positive particle count")
    return math.sqrt(2.0 / n_fluid)


def _save_time_only(params, state):
    """Frames carry only "time" (added by rollout): no per-frame output cost in the benchmark."""
    return {}


def _block(tree):
    import jax

    return jax.block_until_ready(tree)


def _chunk(cfg, params, state, nbrs, steps):
    """One rollout chunk with the driver's overflow policy: on overflow, reallocate at the
    chunk's start with capacities covering both ends and recompute (up to MAX_RETRIES times).
    Returns (state, nbrs, seconds of the last attempt, attempts, overflowed, the list the last
    attempt started from)."""
    from . import integrate, neighbors

    for attempt in range(MAX_RETRIES + 1):
        t0 = time.perf_counter()
        new_state, new_nbrs, _ = _block(integrate.rollout(cfg, params, state, nbrs, 1, steps, _save_time_only))
        elapsed = time.perf_counter() - t0
        if not bool(neighbors.overflowed(new_nbrs)):
            return new_state, new_nbrs, elapsed, attempt + 1, False, nbrs
        if attempt == MAX_RETRIES:
            break
        nbrs = nbrs._replace(sph=neighbors.reallocate_sph(cfg, nbrs.sph, state.position,
                                                          [state.position, new_state.position]))
    return new_state, new_nbrs, elapsed, MAX_RETRIES + 1, True, nbrs


def _mean_ms(fn, args, calls):
    _block(fn(*args))  # compile + warm up
    t0 = time.perf_counter()
    for _ in range(calls):
        _block(fn(*args))
    return 1e3 * (time.perf_counter() - t0) / calls


def measure(n_fluid: int, steps: int | None = None, dtype: str = "float32", force_calls: int = 20,
            rebuild_calls: int = 10, h_factor: float | None = None) -> dict:
    """Benchmark record for a dam break with about ``n_fluid`` fluid particles."""
    import jax

    from . import diagnostics, integrate
    from .compilation import jit_tuned
    from .physics import make_rhs
    from .scenes import dam_break

    dx = dx_for(n_fluid)
    overrides = {} if h_factor is None else {"h_factor": h_factor}
    cfg, params, state = dam_break.build(dx=dx, dtype=dtype, **overrides)
    dt = float(params.dt)
    ts = dam_break.time_scale(cfg)
    if steps is None:
        steps = max(1, int(round(ts / dt)))  # one unit of T per chunk
    state, nbrs = integrate.prepare(cfg, params, state)
    _block(state)

    # 1: from rest, compile + run
    state, nbrs, compile_s, tries1, over1, _ = _chunk(cfg, params, state, nbrs, steps)
    t_start = float(state.time)
    rebuilds0 = int(nbrs.sph.rebuilds)
    # 2: identical length, continuing: the steady state
    start = state
    state, nbrs, wall_s, tries2, over2, start_nbrs = _chunk(cfg, params, state, nbrs, steps)
    if tries2 > 1 and not over2:
        # The last attempt ran with a new capacity, so its time includes a compile: time it again.
        t0 = time.perf_counter()
        state, nbrs, _ = _block(integrate.rollout(cfg, params, start, start_nbrs, 1, steps, _save_time_only))
        wall_s = time.perf_counter() - t0
    # After a reallocation the counter restarts at 0.
    rebuilds = int(nbrs.sph.rebuilds) - rebuilds0 if tries2 == 1 else int(nbrs.sph.rebuilds)

    # compiled as the rollout is (compilation.jit_tuned), so the split matches the step
    rhs = jit_tuned()(make_rhs(cfg))
    forces_ms = _mean_ms(rhs, (params, state, nbrs), force_calls)
    rebuild_ms = forced_rebuild_ms(cfg, params, state, nbrs, rebuild_calls)
    stages = stage_profile(cfg, params, state, nbrs, force_calls)

    record = {
        "case": CASE,
        "particles": cfg.n_fluid,
        "total_particles": cfg.n_sph,
        "steps": steps,
        "wall_s": round(wall_s, 6),
        "compile_s": round(compile_s, 6),
        "particle_steps_per_s": cfg.n_fluid * steps / wall_s,
        "step_ms": round(1e3 * wall_s / steps, 4),
        "forces_ms_per_step": round(forces_ms, 4),
        "rhs_ms": rhs_ms(cfg, params, state, nbrs, force_calls),
        "rebuild_ms": round(rebuild_ms, 4),
        "stage_ms": stages,
        "rebuilds": rebuilds,
        "K": int(nbrs.sph.idx.shape[1]),
        "dtype": dtype,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "dx_over_L": dx,
        "h_over_dx": cfg.h / cfg.dx,
        "dt": dt,
        "T_start": round(t_start / ts, 4),
        "T_end": round(float(state.time) / ts, 4),
        "chunk_attempts": [tries1, tries2],
    }
    if over1 or over2:
        record["overflow"] = True  # still overflowing after MAX_RETRIES reallocations: timings suspect
    if int(state.error):
        record["error"] = diagnostics.describe_error(cfg, state)
    return record


def _in_loop_ms(fn, params, state, nbrs, *rest, calls: int = 100, repeats: int = 5) -> float:
    """Milliseconds per call of ``fn(params, state, nbrs, *rest)`` run ``calls`` times in one
    compiled ``fori_loop``, as the rollout runs it: timed as one call of the loop, the dispatch and
    the host-device traffic of a standalone call (several ms at 10k rows, more than a small stage)
    are paid once, not per call. Each iteration's positions carry ``1e-30 × tanh(Σ previous
    output)`` (zero in float arithmetic, not to the compiler) so that XLA cannot hoist the
    loop-invariant call out of the loop. Best of ``repeats`` (this machine's noise is ±10 %)."""
    import jax
    import jax.numpy as jnp

    from .compilation import jit_tuned

    def looped(p, st, nb, *r):
        def body(_, c):
            out = fn(p, st._replace(position=st.position + 1e-30 * c), nb, *r)
            total = sum(jnp.sum(x).astype(c.dtype) for x in jax.tree_util.tree_leaves(out))
            return jnp.tanh(total)

        return jax.lax.fori_loop(0, calls, body, jnp.zeros((), state.position.dtype))

    run = jit_tuned()(looped)
    args = (params, state, nbrs) + rest
    _block(run(*args))  # compile + warm up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        _block(run(*args))
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best / calls


def stage_profile(cfg, params, state, nbrs, calls: int = 20) -> dict:
    """Milliseconds per right-hand side spent in each named stage (``physics.STAGES``): each active
    stage is compiled alone (the row split on, as the rollout compiles it) and timed in a compiled
    loop (:func:`_in_loop_ms`) on the rates the stages before it produce at ``state``, so it does
    the work it does in the step (a later stage may read what an earlier one shared). Every share
    is the stage's loop less the empty loop (the harness), each one compiled program: the former
    prefix differences of standalone calls went negative on the jet, whose per-call overhead (~8 ms)
    exceeds most stages. A share includes one reduction over the arrays the stage writes (the
    loop's dependency; the leaves it passes through are loop-invariant and hoisted). The sum can differ from the fused
    right-hand side (``rhs_ms``) by what XLA fuses across stages; a share within ~0.05 ms of 0
    is noise."""
    from .compilation import jit_tuned
    from .physics import empty_rates, make_stages, split_rows

    def empty(p, s, n, r):
        """The harness alone: the loop, the positions' update, one scalar out."""
        return s.position[0, 0]

    stages = make_stages(cfg)

    def stage_inputs(p, s, n):
        """The rates each stage starts from, all in one program (one compile, not one per stage)."""
        r, inputs = empty_rates(cfg, s), []
        for _, stage in stages:
            inputs.append(r)
            with split_rows():
                r = stage(p, s, n, r)
        return inputs

    loop = 5 * calls  # calls per timed loop: ~0.2-1 s at the jet's size, above the timer's noise
    harness = _in_loop_ms(empty, params, state, nbrs, empty_rates(cfg, state), calls=loop)
    out = {}
    inputs = jit_tuned()(stage_inputs)(params, state, nbrs)
    for (name, stage), rates in zip(stages, inputs):
        def alone(p, s, n, r, stage=stage):
            with split_rows():
                return stage(p, s, n, r)

        out[name] = round(_in_loop_ms(alone, params, state, nbrs, rates, calls=loop) - harness, 4)
    return out


def rhs_ms(cfg, params, state, nbrs, calls: int = 20) -> float:
    """The whole right-hand side (``physics.make_rhs``) per call, timed in a compiled loop."""
    from .physics import make_rhs

    return round(_in_loop_ms(make_rhs(cfg), params, state, nbrs, calls=5 * calls), 4)


def forced_rebuild_ms(cfg, params, state, nbrs, calls: int = 10) -> float:
    """One SPH–SPH list rebuild (``neighbors.update_sph`` with the Verlet reference moved away, so
    the update must rebuild), per call in a compiled loop (:func:`_in_loop_ms`)."""
    from . import neighbors

    def rebuild(p, s, n):
        return neighbors.update_sph(cfg, s.position, n.sph._replace(reference=n.sph.reference + 1e3))

    return _in_loop_ms(rebuild, params, state, nbrs, calls=max(1, calls))


def moving_particles(cfg) -> int:
    """SPH particles that move: every phase but the walls and the supports."""
    return sum(b - a for name, (a, b) in cfg.phases.items() if name not in ("wall", "support"))


def measure_scene(case: str, steps: int | None = None, dtype: str = "float32", force_calls: int = 20,
                  overrides: dict | None = None) -> dict:
    """Benchmark record for one of :data:`SCENE_CASES`: a first chunk of ``steps`` steps from the
    scene's start (compile included: ``compile_s``), then an identical chunk on the compiled code
    (``wall_s``), through the driver (overflow recomputation as in a run); ``forces_ms_per_step``
    is the jitted right-hand side at the final state."""
    import jax

    from . import diagnostics, driver, scenes
    from .compilation import jit_tuned
    from .physics import make_rhs

    scene, base = SCENE_CASES[case]
    steps = SCENE_STEPS if steps is None else steps
    cfg, params, state = scenes.build(scene, **{**base, "dtype": dtype, **(overrides or {})})
    res = driver.run(cfg, params, state, n_frames=2, steps_per_frame=steps, frames_per_chunk=1,
                     save_fn=_save_time_only, progress=False)
    if res.timed_steps == 0:  # the second chunk recompiled after an overflow: time one more
        res2 = driver.run(cfg, params, res.state, n_frames=1, steps_per_frame=steps, frames_per_chunk=1,
                          save_fn=_save_time_only, progress=False, nbrs=res.nbrs)
        wall_s = res2.wall_s + res2.compile_s
        final = res2
    else:
        wall_s, final = res.wall_s, res
    rhs = jit_tuned()(make_rhs(cfg))
    forces_ms = _mean_ms(rhs, (params, final.state, final.nbrs), force_calls)
    moving = moving_particles(cfg)
    stages = stage_profile(cfg, params, final.state, final.nbrs, force_calls)
    sph = getattr(final.nbrs, "sph", None)
    rebuild = None if sph is None else round(forced_rebuild_ms(cfg, params, final.state, final.nbrs, force_calls), 4)
    record = {
        "case": case,
        "particles": moving,
        "total_particles": cfg.n_sph + cfg.n_dem,
        "steps": steps,
        "wall_s": round(wall_s, 6),
        "compile_s": round(res.compile_s, 6),
        "particle_steps_per_s": moving * steps / wall_s,
        "step_ms": round(1e3 * wall_s / steps, 4),
        "forces_ms_per_step": round(forces_ms, 4),
        "rhs_ms": rhs_ms(cfg, params, final.state, final.nbrs, force_calls),
        "stage_ms": stages,
        # the SPH list's rebuilds since its allocation (both chunks, or the recomputed one) and one
        # forced rebuild's cost in a compiled loop
        "rebuilds": int(sph.rebuilds) if sph is not None else 0,
        "rebuild_ms": rebuild,
        "recomputed_chunks": res.recomputed_chunks,
        "dtype": dtype,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "dx": cfg.dx,
        "h_over_dx": cfg.h / cfg.dx,
        "dt": float(params.dt),
    }
    if int(final.state.error):
        record["error"] = diagnostics.describe_error(cfg, final.state)
    return record


def run(args, out=None) -> int:
    """Run the sizes in ``args`` (from :func:`add_arguments`); print one JSON line each."""
    import jax

    out = out or sys.stdout
    try:
        sizes = [int(s) for s in str(args.sizes).replace(" ", "").split(",") if s]
    except ValueError:
        raise ValueError(f"--sizes {args.sizes!r}: expected comma-separated integers, e.g. 5000,20000") from None
    if not sizes:
        raise ValueError("--sizes: no sizes given")
    for n in sizes:
        dx_for(n)
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps {args.steps}: must be >= 1")
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    h_factors = [None] if not getattr(args, "h_factors", None) else [float(v) for v in args.h_factors.split(",")]
    cases = [c for c in str(getattr(args, "cases", CASE)).replace(" ", "").split(",") if c]
    unknown = [c for c in cases if c != CASE and c not in SCENE_CASES]
    if unknown or not cases:
        raise ValueError(f"--cases {getattr(args, 'cases', '')!r}: unknown {unknown}; valid: {[CASE, *SCENE_CASES]}")
    overrides = {}
    for pair in getattr(args, "set", None) or ():
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {pair!r}: expected key=value")
        from .cli import parse_value
        from .scenes import get as get_scene

        defaults = {k: v for c in cases if c in SCENE_CASES for k, v in get_scene(SCENE_CASES[c][0]).DEFAULTS.items()}
        if key.strip() not in defaults:
            raise ValueError(f"--set {key.strip()!r}: not a key of the solid cases' scenes; valid: {sorted(defaults)}")
        overrides[key.strip()] = parse_value(text, defaults[key.strip()])
    records = []
    status = 0
    for case in cases:
        if case == CASE:
            for n in sizes:
                for hf in h_factors:
                    records.append(measure(n, args.steps, args.dtype, args.force_calls, args.rebuild_calls, hf))
                    print(json.dumps(records[-1]), file=out)
                    out.flush()
        else:
            records.append(measure_scene(case, args.steps, args.dtype, args.force_calls, overrides))
            print(json.dumps(records[-1]), file=out)
            out.flush()
    for record in records:
        if "error" in record or record.get("overflow"):
            status = 1
    return status


def main(argv=None) -> int:
    parser = add_arguments(argparse.ArgumentParser(prog="bench", description=__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ValueError as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
