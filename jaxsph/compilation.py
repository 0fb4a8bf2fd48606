"""How the compiled programs are compiled: XLA options and input placement (docs/design.md §7).

:func:`jit_tuned` is the ``jax.jit`` of :func:`jaxsph.integrate.rollout` and
:func:`jaxsph.integrate.evaluate_rates` (and of the bench's split timings): on the CPU backend it
compiles with :data:`CPU_COMPILER_OPTIONS` and passes its arrays replicated over the devices
(:func:`_replicated`) so a chunk that starts from the previous chunk's output is not compiled again.
"""
from __future__ import annotations

import functools

import jax
import numpy as np

from .physics import row_mesh

# XLA:CPU code generation for the compiled programs (docs/design.md §4). The pair loops of
# physics.make_sph_rhs end in row reductions over the K neighbours. The legacy loop emitters
# vectorise such a reduction across 8 rows at a time; the default (MLIR) fusion emitters emit it as
# scalar code. And a plain jnp.sum is by default handed to a YNNPACK reduce, which cannot fuse the
# work that produces its [R, K] input, so the input is materialised first. With both off the
# dam-break right-hand side ran 0.49× the default's time (20k fluid particles, 2-core CPU; 0.65×
# from the emitters, 0.76× of the rest from YNNPACK). Results differ only by the order of float
# additions. Other backends compile without options.
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_cpu_experimental_ynn_fusion_type": ""}


def jit_tuned(**jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` compiled with :data:`CPU_COMPILER_OPTIONS` when the default
    backend is the CPU (decided at the first call, so importing jaxsph initialises no backend).
    Called under a trace (inside another jit, grad or vmap) it is a plain nested jit: JAX takes
    compiler options only at the top level, where the outer program's apply."""
    def wrap(fun):
        jitted = {}

        @functools.wraps(fun)
        def call(*args, **kwargs):
            nested = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))
            key = "nested" if nested else "top"
            f = jitted.get(key)
            if f is None:
                opts = CPU_COMPILER_OPTIONS if not nested and jax.default_backend() == "cpu" else None
                f = jitted[key] = jax.jit(fun, compiler_options=opts, **jit_kwargs)
            if not nested:
                args, kwargs = _replicated((args, kwargs))
            return f(*args, **kwargs)

        return call

    return wrap


def _replicated(tree):
    """With several CPU devices (physics.row_mesh) every array of ``tree`` replicated over them, as
    the compiled programs return their results: a chunk that starts from the previous chunk's
    output then has the same input placement as the first and is not compiled again (a second
    compile of the 20k dam break's rollout cost ~2.5 s inside the timed chunk). No-op otherwise."""
    mesh = row_mesh()
    if mesh is None:
        return tree
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, rep) if isinstance(x, (jax.Array, np.ndarray)) else x, tree)

