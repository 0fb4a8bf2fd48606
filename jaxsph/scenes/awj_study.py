"""Studies on the jet scene ``awj_impact`` (issue #12, items 5 and 6): the release-position ensemble
and the calibration of the drag and contact constants, apart from the scene module: nothing here
changes what the scene builds.

* :data:`SIZES`: the geometries the scripts and tests run. ``"tiny"`` is ``tests/test_inlet.py``'s
  small jet (6 columns at the paper's dx onto 1.44 mm x 0.36 mm of copper) with the abrasive
  released 0.3 mm above the copper's top row: it reaches eq. 23's contact range after ~0.6 µs
  (~280 steps), so a rollout of a few hundred steps covers the approach through the jet's
  stagnation zone, the contact and the first plastic strain. ``"ci"`` is the validation's CI size
  (dx = 0.12 mm), ``"full"`` the paper's (dx = 0.06 mm).
* :func:`offsets` / :func:`build_members`: members of an ensemble over the abrasive's offset
  across the jet; they must share one static config and one params tree (the offset moves only
  the disk and the fluid densities and masses ε ρ0 near it), which :func:`build_members` checks.
* :func:`member_metrics`: impact speed and time (``awj_impact.first_contact``), crater depth
  (``awj_impact.crater_depth``) and the copper's peak plastic strain and plastic work of a run.
"""
from __future__ import annotations

import dataclasses
import jax
import numpy as np

from . import awj_impact as A

TINY = dict(width=1.44e-3, height=0.36e-3, base_layers=2, jet_width=0.36e-3, release_height=0.3e-3)
SIZES = {"tiny": TINY, "ci": dict(A.CI), "full": {}}


def size_overrides(size: str) -> dict:
    """The build overrides of a named size (:data:`SIZES`); ValueError for another name."""
    if size not in SIZES:
        raise ValueError(f"size = {size!r}: must be one of {sorted(SIZES)}")
    return dict(SIZES[size])


def max_offset(**overrides) -> float:
    """Largest |offset| [m] the scene accepts for these overrides: the abrasive inside the jet the
    lattice builds, |offset| + R <= b/2 with b = round(b_nominal/dx) dx (awj_impact's check)."""
    o = dict(A.DEFAULTS, **overrides)
    dx = float(o["dx"])
    return 0.5 * int(round(float(o["jet_width"]) / dx)) * dx - 0.5 * float(o["diameter"])


def offsets(n: int, span: float = 0.8, **overrides) -> np.ndarray:
    """``n`` offsets [m] evenly from −span × :func:`max_offset` to +span × it (0 for n = 1)."""
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"members = {n!r}: must be an integer >= 1")
    if not (isinstance(span, (int, float)) and 0.0 <= span <= 1.0):
        raise ValueError(f"span = {span!r}: must be a number in [0, 1] (fraction of the largest offset)")
    top = span * max_offset(**overrides)
    if top < 0:
        raise ValueError(f"the abrasive (d = {dict(A.DEFAULTS, **overrides)['diameter']}) does not fit in the jet")
    return np.linspace(-top, top, n) if n > 1 else np.zeros(1)


def _differences(a, b) -> list:
    return [f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)]


def build_members(offsets_m, **overrides):
    """``(cfg, params, [state per offset])`` of ``awj_impact`` with ``abrasive="dem"`` (Type 1) at
    each offset [m]. ValueError if two members differ in their static config (e.g. particle
    counts) or in a params leaf: an ensemble runs one compiled program with shared params."""
    built = [A.build(**dict({"abrasive": "dem"}, **overrides, offset=float(o))) for o in offsets_m]
    cfg, params = built[0][0], built[0][1]
    for o, (c, p, _) in zip(offsets_m, built):
        if c != cfg:
            raise ValueError(f"offset = {float(o)!r}: its scene config differs from offset = {float(offsets_m[0])!r} "
                             f"in {_differences(c, cfg)} (n_fluid {c.n_fluid} vs {cfg.n_fluid}); an ensemble needs "
                             f"one config")
        leaves, ref = jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(params)
        if len(leaves) != len(ref) or any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(leaves, ref)):
            raise ValueError(f"offset = {float(o)!r}: its params differ from offset = {float(offsets_m[0])!r} "
                             f"(dt {float(p.dt)} vs {float(params.dt)}); an ensemble with shared params needs "
                             f"one params tree")
    return cfg, params, [b[2] for b in built]


def member_metrics(cfg, state0, state, frames) -> dict:
    """Impact metrics of one run from ``state0`` to ``state`` with ``awj_impact.make_save``'s
    scalar frames: first contact (time [µs], speed [m/s]), crater depth
    [µm], the copper's peak plastic strain (largest over the frames) and plastic work [J/m] at the
    end, the abrasive's final velocity [m/s]."""
    t_c, v_c = A.first_contact(cfg, frames)
    v_end = np.asarray(frames["abrasive_velocity"])[-1]
    return dict(contact_time_us=t_c * 1e6, contact_speed_m_per_s=v_c,
                crater_depth_um=A.crater_depth(cfg, state0, state) * 1e6,
                max_plastic_strain=float(np.max(frames["max_plastic_strain"])),
                plastic_work_J_per_m=float(np.asarray(frames["target_plastic_work"])[-1]),
                final_velocity_m_per_s=[float(v_end[0]), float(v_end[1])])
