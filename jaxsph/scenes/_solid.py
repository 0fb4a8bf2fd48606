"""Shared construction of solid-only scenes (elastic test cases of Gray, Monaghan & Swift 2001)."""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from .. import params as P
from ..config import Physics, SceneConfig
from ..state import make_solid_state, make_state
from . import _checks as C
from ._plan import frames_plan


def annulus(cx, cy, r_in, r_out, dx):
    """Square-lattice particles (spacing dx) whose centres lie in r_in <= r < r_out. [n, 2]."""
    m = int(np.ceil(r_out / dx)) + 1
    i = np.arange(-m, m + 1)
    x, y = np.meshgrid((i + 0.5) * dx, (i + 0.5) * dx, indexing="ij")
    r = np.hypot(x, y)
    keep = (r >= r_in) & (r < r_out)
    return np.stack([cx + x[keep], cy + y[keep]], axis=1)


def build_solid(name, *, free, support=None, velocity, support_velocity=None, dx, h_factor, box, model,
                solid_params, gravity=(0.0, 0.0), dt=None, safety=None, dtype="float32", extras=()):
    """(cfg, params, state) of a scene made of solid particles only: ``free`` [n, 2] then ``support``
    [m, 2] (prescribed velocity ``support_velocity``), all of mass ρ0 dx² at rest density ρ0.
    dt: given, or ``safety`` × the tightest stability bound (stability.stable_dt)."""
    support = np.zeros((0, 2)) if support is None else np.asarray(support)
    pos = np.concatenate([np.asarray(free), support])
    vel = np.concatenate([np.asarray(velocity).reshape(-1, 2) * np.ones((len(free), 1)),
                          (np.zeros((len(support), 2)) if support_velocity is None
                           else np.broadcast_to(support_velocity, (len(support), 2)))])
    cfg = SceneConfig(name=name, n_fluid=0, n_wall=0, n_solid=len(free), n_support=len(support), dx=float(dx),
                      h=float(h_factor * dx), box=tuple(float(b) for b in box),
                      physics=Physics(fluid=None, walls=None, gravity=bool(np.any(np.asarray(gravity) != 0)),
                                      solid=model),
                      dtype=dtype, extras=tuple(extras))
    rho0 = float(solid_params.eos.rho0)
    params = P.Params(fluid=None, gravity=jnp.asarray(gravity, dtype), dt=jnp.asarray(1.0, dtype),
                      solid=solid_params)
    state = make_state(pos, vel, rho0, rho0 * dx * dx, dtype=dtype, solid=make_solid_state(len(pos), dtype))
    return cfg, C.finish(cfg, params, state, dt, safety), state


def time_plan(defaults, params, t_end=None, n_frames=None):
    """(n_frames, steps_per_frame) covering ``t_end`` [s] in ``n_frames`` output frames; a value
    left None comes from the scene's ``defaults`` (its DEFAULTS "t_end", "n_frames"). The plan is
    no part of the scene's config: a run of another length reuses the compiled rollout."""
    t_end = C.plan_time("t_end", defaults["t_end"] if t_end is None else t_end)
    n_frames = C.plan_frames("n_frames", defaults["n_frames"] if n_frames is None else n_frames)
    return frames_plan(params, t_end=t_end, n_frames=n_frames)


def fragments(position, link):
    """Number of connected pieces of a particle set, particles linked when closer than ``link``
    (host side; union–find over a cell grid)."""
    pos = np.asarray(position, dtype=float)
    n = len(pos)
    parent = np.arange(n)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    keys = np.floor(pos / link).astype(np.int64)
    cells = {}
    for i, k in enumerate(map(tuple, keys)):
        cells.setdefault(k, []).append(i)
    for (cx, cy), members in cells.items():
        cand = [j for ox in (-1, 0, 1) for oy in (-1, 0, 1) for j in cells.get((cx + ox, cy + oy), ())]
        cand = np.asarray(cand)
        for i in members:
            d = np.hypot(*(pos[cand] - pos[i]).T)
            for j in cand[(d < link) & (cand > i)]:
                ri, rj = find(i), find(int(j))
                if ri != rj:
                    parent[ri] = rj
    return len({find(i) for i in range(n)})
