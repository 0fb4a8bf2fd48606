"""The pair loops split over several CPU devices (physics.map_rows with shard_map) give the same
numbers as one device. Reference: the same float64 rollout and gradient on one device, in a
separate process (the device count is fixed when JAX starts). Each row's sum is the same code
on the same slots, so the states agree to round-off (asserted to 1e-12 relative) and so do the
gradients (1e-10)."""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

CHILD = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    from jaxsph import integrate, neighbors, physics, scenes
    from jaxsph.bench import _save_time_only
    cfg, params, state = scenes.build("dam_break", dx=0.03, dtype="float64")
    state, nbrs = integrate.prepare(cfg, params, state)
    rhs = physics.make_rhs(cfg)
    jaxpr = str(jax.make_jaxpr(jax.jit(rhs))(params, state, nbrs))
    out, _, _ = integrate.rollout(cfg, params, state, nbrs, 1, 20, _save_time_only)

    def loss(alpha, mu):  # through the split pair loop: its custom JVP
        fp = params.fluid._replace(alpha=alpha, mu=mu)
        return jnp.sum(jax.jit(rhs)(params._replace(fluid=fp), out, nbrs).acceleration ** 2)

    grad = jnp.stack(jax.grad(loss, argnums=(0, 1))(params.fluid.alpha, params.fluid.mu))

    # every stage of a Type 2 impact (solid metric / gradient / momentum passes, rigid loads, eq. 23)
    # through the split: blocks of 64 rows so that its ~400 solid rows are split over two devices
    from jaxsph import pairs
    pairs.PAIR_BLOCK = 64
    cfg2, params2, state2 = scenes.build("abrasive_impact", abrasive="rigid", width=1.44e-3, height=0.72e-3,
                                         dtype="float64")
    nbrs2 = neighbors.allocate(cfg2, state2)  # only the lists: the rates below are of a moved state
    r0, r1 = cfg2.phases["rigid"]
    moved = state2._replace(  # the abrasive's particles pushed into contact range, random-ish velocities
        position=state2.position.at[r0:r1, 1].add(-2.2 * cfg2.dx),
        velocity=state2.velocity + 3.0 * jnp.sin(37.0 * jnp.arange(state2.velocity.size)).reshape(state2.velocity.shape))
    rhs2 = physics.make_rhs(cfg2)
    jaxpr2 = str(jax.make_jaxpr(jax.jit(rhs2))(params2, moved, nbrs2))
    rates2 = jax.jit(rhs2)(params2, moved, nbrs2)

    # phase-group sub-lists through the split: the water-on-slab interface passes (fluid rows' solid
    # neighbours, solid rows' fluid neighbours) in blocks of 32 rows, at random velocities; and
    # map_rows over a sub-list of an odd row count (the last part moved back to end at its last row)
    import os
    sys.path.insert(0, os.environ["JAXSPH_TESTS_DIR"])
    from test_fluid_solid import water_on_slab
    pairs.PAIR_BLOCK = 32
    cfg3, params3, state3 = water_on_slab()
    nbrs3 = neighbors.allocate(cfg3, state3)
    moved3 = state3._replace(velocity=0.3 * jnp.sin(11.0 * jnp.arange(state3.velocity.size)).reshape(
        state3.velocity.shape))
    rhs3 = physics.make_rhs(cfg3)
    jaxpr3 = str(jax.make_jaxpr(jax.jit(rhs3))(params3, moved3, nbrs3))
    rates3 = jax.jit(rhs3)(params3, moved3, nbrs3)
    sub = nbrs3.sph.groups["fluid_solid"].idx[:-1]  # the sub-list's neighbour ids, one row short
    col = jnp.arange(cfg3.n_sph + 1, dtype=jnp.float64)

    def odd_fn(args, idx):
        return (args[0] + jnp.sum(pairs.take(col, idx), axis=1),)

    with pairs.split_rows():
        odd_fun = jax.jit(lambda a, i: pairs.map_rows(odd_fn, (a,), i, 16, rows=(0, i.shape[0])))
        odd_jaxpr = str(jax.make_jaxpr(odd_fun)(jnp.ones(sub.shape[0]), sub))
        odd = odd_fun(jnp.ones(sub.shape[0]), sub)
    print(json.dumps({"interface_sharded": "shard_map" in jaxpr3, "slab_acc": rates3.acceleration.tolist(),
                      "slab_drho": rates3.density_rate.tolist(), "odd_sharded": "shard_map" in odd_jaxpr,
                      "odd_rows": int(sub.shape[0]), "odd": odd[0].tolist(),
                      "odd_want": (1.0 + jnp.sum(col[sub], axis=1)).tolist(),
                      "devices": len(jax.devices()), "sharded": "shard_map" in jaxpr, "n_fluid": cfg.n_fluid,
                      "position": out.position.tolist(), "density": out.density.tolist(), "grad": grad.tolist(),
                      "solid_sharded": "shard_map" in jaxpr2, "solid_acc": rates2.acceleration.tolist(),
                      "stress_rate": rates2.solid.stress_rate.tolist(),
                      "body_acc": rates2.rigid.acceleration.tolist()}))
""")


def _start(devices):
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={devices}"])
    env["JAX_PLATFORMS"] = "cpu"
    tests = os.path.dirname(os.path.abspath(__file__))
    env["JAXSPH_TESTS_DIR"] = tests
    # the child imports this checkout's jaxsph (pytest's pythonpath does not reach a subprocess)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(tests)] + [p for p in [env.get("PYTHONPATH")] if p])
    return subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _result(proc):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def one_and_two():
    # both children at once: each compiles mostly on one core, so together they take ~ the time of one
    procs = [_start(1), _start(2)]
    return tuple(_result(p) for p in procs)


def test_two_cpu_devices_split_the_rows_and_agree_with_one(one_and_two):
    one, two = one_and_two
    assert one["devices"] == 1 and not one["sharded"]
    assert two["devices"] == 2 and two["sharded"]  # the fluid rows (2 000+) went through shard_map
    for field in ("position", "density"):
        a, b = np.asarray(one[field]), np.asarray(two[field])
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)), err_msg=field)


def test_solid_and_rigid_stages_split_and_agree_with_one(one_and_two):
    """The solid, rigid and contact stages of a Type 2 impact through the row split (blocks of
    64 rows) against one device, at a state with random velocities: every pair term is computed by
    the same code on the same slots, so the rates agree to round-off."""
    one, two = one_and_two
    assert not one["solid_sharded"] and two["solid_sharded"]
    for field in ("solid_acc", "stress_rate", "body_acc"):
        a, b = np.asarray(one[field]), np.asarray(two[field])
        assert np.max(np.abs(a)) > 0, field
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)), err_msg=field)


def test_group_passes_split_and_agree_with_one(one_and_two):
    """The interface passes read their phase-group sub-lists ([R_g, K_g], rows from 0) through the
    row split (water on slab, blocks of 32 rows) and agree with one device; map_rows over a
    sub-list of an odd row count splits too (its last part moved back to end at the last row)
    and gives every row exactly once."""
    one, two = one_and_two
    assert not one["interface_sharded"] and two["interface_sharded"]
    for field in ("slab_acc", "slab_drho"):
        a, b = np.asarray(one[field]), np.asarray(two[field])
        assert np.max(np.abs(a)) > 0, field
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)), err_msg=field)
    assert two["odd_sharded"] and two["odd_rows"] % 2 == 1
    for run in (one, two):
        np.testing.assert_array_equal(np.asarray(run["odd"]), np.asarray(run["odd_want"]))


def test_gradient_through_the_split_rows_matches_one_device(one_and_two):
    """d/dα and d/dμ of Σ|a|² of the right-hand side at the rollout's end state."""
    one, two = one_and_two
    g1, g2 = np.asarray(one["grad"]), np.asarray(two["grad"])
    assert np.all(np.isfinite(g1)) and np.max(np.abs(g1)) > 0
    np.testing.assert_allclose(g2, g1, rtol=1e-10, atol=1e-10 * np.max(np.abs(g1)))


def test_cli_asks_for_one_host_device_per_core():
    """cli.use_cpu_cores edits only the environment it is given: a device count per usable core
    (or JAXSPH_CPU_DEVICES), nothing when XLA_FLAGS already names one or the count is 1."""
    from jaxsph.cli import HOST_DEVICES_FLAG, use_cpu_cores

    env = {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false", "JAXSPH_CPU_DEVICES": "3"}
    assert use_cpu_cores(env) == 3
    assert env["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {HOST_DEVICES_FLAG}=3"
    assert use_cpu_cores(env) == 0 and env["XLA_FLAGS"].count(HOST_DEVICES_FLAG) == 1  # left alone
    off = {"JAXSPH_CPU_DEVICES": "1"}
    assert use_cpu_cores(off) == 1 and "XLA_FLAGS" not in off
    for bad in ("0", "two", "-2"):
        with pytest.raises(ValueError, match=f"JAXSPH_CPU_DEVICES = '{bad}': must be an integer >= 1"):
            use_cpu_cores({"JAXSPH_CPU_DEVICES": bad})
