"""Command line: ``jaxsph list | run | validate | bench``.

::

    jaxsph list
    jaxsph run dam_break --set dx=0.01 --set T_end=3 --out runs/db.h5
    jaxsph validate [SCENE ...] [--json] [--size ci|full]
    jaxsph bench [--sizes 5000,20000] [--steps N] [--dtype float32]

``--set key=value`` accepts the keys of the scene's ``DEFAULTS``; each value is parsed with
the type of its default (bool, int, float, str; ``None`` gives None). Bad input (an unknown
scene or key, a value that does not parse) prints one line to stderr and exits with status 2
(set ``JAXSPH_DEBUG=1`` for the traceback); a run that goes unstable exits with status 1.
"""
from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2

_TRUE = {"1", "true", "yes", "on", "y", "t"}
_FALSE = {"0", "false", "no", "off", "n", "f"}


class UsageError(ValueError):
    """Bad command-line input; main() prints it to stderr and exits with status 2."""


# ---- --set parsing --------------------------------------------------------------------

def parse_value(text: str, default):
    """Parse ``text`` with the type of ``default`` (bool/int/float/str); ``None`` -> None.

    A key whose default is None takes a number if ``text`` parses as one, else the string.
    """
    if text.strip().lower() == "none":
        return None
    if isinstance(default, bool):  # before int: bool is an int subclass
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"expected a boolean (true/false), got {text!r}")
    if isinstance(default, int):
        try:
            return int(text)
        except ValueError:
            f = float(text)  # accept "3.0" and "1e3" for integers when exact
            if not f.is_integer():
                raise ValueError(f"expected an integer, got {text!r}") from None
            return int(f)
    if isinstance(default, float):
        return float(text)
    if default is None:
        for cast in (int, float):
            try:
                return cast(text)
            except ValueError:
                pass
        return text
    return text


def parse_sets(scene_name: str, defaults: dict, pairs) -> dict:
    """``["key=value", ...]`` -> overrides dict; unknown keys raise UsageError listing the valid ones."""
    out = {}
    for pair in pairs or ():
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {pair!r}: expected key=value")
        if key not in defaults:
            raise UsageError(f"{scene_name}: unknown --set key {key!r}; valid: {sorted(defaults)}")
        try:
            out[key] = parse_value(text, defaults[key])
        except ValueError as e:
            raise UsageError(f"--set {key}={text}: {e}") from None
    return out


def _scene(name):
    from . import scenes

    try:
        return scenes.get(name)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _first_line(doc) -> str:
    return (doc or "").strip().splitlines()[0].strip() if (doc or "").strip() else ""


# ---- list -----------------------------------------------------------------------------

def cmd_list(args, out=None) -> int:
    from . import scenes

    out = out or sys.stdout
    for name in scenes.names():
        mod = scenes.get(name)
        print(f"{name}: {_first_line(mod.__doc__)}", file=out)
        sets = " ".join(f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}" for k, v in mod.DEFAULTS.items())
        print(f"    --set keys (defaults): {sets}", file=out)
    return EXIT_OK


# ---- run ------------------------------------------------------------------------------

def _run_plan(mod, cfg, params, overrides, n_frames=None):
    """Scene's (n_frames, steps_per_frame); overrides whose names match run_plan's keyword
    parameters (t_end, T_end, frame_dT, ...) are passed on. ``n_frames`` redistributes the same
    number of steps over that many output frames."""
    accepted = set(inspect.signature(mod.run_plan).parameters) - {"cfg", "params"}
    nf, spf = mod.run_plan(cfg, params, **{k: v for k, v in overrides.items() if k in accepted})
    if n_frames is not None:
        if n_frames < 1:
            raise UsageError(f"--frames {n_frames}: must be >= 1")
        spf = max(1, int(round(nf * spf / n_frames)))
        nf = n_frames
    return nf, spf


def figure(cfg, frames: dict, series: dict, title: str = ""):
    """Figure: last-frame snapshot coloured by |v| (host side) and the scalar time series."""
    from matplotlib.figure import Figure

    from . import plotting

    has_series = bool(series)
    fig = Figure(figsize=(12, 4.5) if has_series else (6.5, 4.5), layout="constrained")
    ax1 = fig.add_subplot(1, 2, 1) if has_series else fig.add_subplot(1, 1, 1)
    position = np.asarray(frames["position"][-1])
    speed = np.linalg.norm(np.asarray(frames["velocity"][-1]), axis=-1)
    snap = {name: {"position": position[a:b], "|v| [m/s]": speed[a:b]} for name, (a, b) in cfg.phases.items()}
    t = np.asarray(frames["time"])
    plotting.plot_phases(snap, "|v| [m/s]" if "fluid" in snap else None, ax=ax1,
                         title=f"{title} t = {t[-1]:.4g} s".strip())
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("y [m]")
    if "dem_position" in frames:
        from matplotlib.patches import Circle

        xy = np.asarray(frames["dem_position"][-1])
        radii = np.asarray(frames["dem_radius"][-1]) if "dem_radius" in frames else np.full(len(xy), 2.0 * cfg.dx)
        for (x, y), r in zip(xy, radii):
            ax1.add_patch(Circle((x, y), r, fill=False, color="k", lw=1.2))
    if has_series:
        ax2 = fig.add_subplot(1, 2, 2)
        if "dem_velocity" in series:
            v = np.asarray(series["dem_velocity"])
            plotting.plot_series(t, {f"disk {i} v_y": v[:, i, 1] for i in range(min(v.shape[1], 8))}, ax=ax2,
                                 ylabel="DEM disk v_y [m/s]")
        elif "kinetic_energy" in series:
            plotting.plot_series(t, {"kinetic energy": series["kinetic_energy"]}, ax=ax2,
                                 ylabel="fluid kinetic energy [J/m]")
        else:
            plotting.plot_series(t, {k: v for k, v in series.items() if np.ndim(v) == 1}, ax=ax2)
    return fig


def cmd_run(args, out=None) -> int:
    import jax

    from . import __version__, integrate, io, params as P, plotting

    out = out or sys.stdout
    mod = _scene(args.scene)
    overrides = parse_sets(args.scene, mod.DEFAULTS, args.set)
    if args.frames_per_chunk < 1:
        raise UsageError(f"--frames-per-chunk {args.frames_per_chunk}: must be >= 1")
    cfg, params, state = mod.build(**overrides)
    n_frames, spf = _run_plan(mod, cfg, params, overrides, args.frames)
    save_fn = mod.make_save(cfg) if hasattr(mod, "make_save") else integrate.default_save

    path = Path(args.out if args.out else f"{args.scene}.h5")
    if path.suffix != ".h5":
        path = path.with_suffix(".h5")
    meta = {"scene": args.scene, "overrides": overrides, "config": cfg.to_dict(), "version": __version__,
            "n_frames": n_frames, "steps_per_frame": spf, "backend": jax.default_backend()}
    meta = json.loads(json.dumps(meta, default=str))
    counts = " + ".join(f"{b - a} {name}" for name, (a, b) in cfg.phases.items())
    if cfg.n_dem:
        counts += f" + {cfg.n_dem} DEM"
    print(f"{args.scene}: {counts} particles, dt = "
          f"{float(params.dt):.4g} s, {n_frames} frames x {spf} steps = {n_frames * spf} steps "
          f"(t_end = {n_frames * spf * float(params.dt):.4g} s) on {jax.default_backend()}", file=out)
    t0 = time.perf_counter()
    with io.FrameWriter(path, meta=meta, phases=cfg.phases, dim=cfg.dim, params=P.to_numpy(params)) as writer:
        try:
            res = integrate.run(cfg, params, state, n_frames=n_frames, steps_per_frame=spf,
                                frames_per_chunk=args.frames_per_chunk, writer=writer,
                                save_fn=save_fn, progress=not args.no_progress)
        except integrate.SimulationError as e:
            raise integrate.SimulationError(f"{e}\n(the frames before the failing chunk are in {path})") from None
    total_s = time.perf_counter() - t0

    png = path.with_suffix(".png")
    fig = figure(cfg, res.frames, integrate.split_frames(cfg, res.frames)[1], title=args.scene)
    plotting.savefig(fig, png)

    steps = n_frames * spf
    print(f"wrote {path} ({path.with_suffix('.xdmf').name} for ParaView) and {png}", file=out)
    if res.timed_steps > 0:
        rate = cfg.n_fluid * res.timed_steps / res.wall_s
        print(f"throughput: {rate:.4g} fluid particle-steps/s ({cfg.n_sph * res.timed_steps / res.wall_s:.4g} "
              f"counting all SPH particles) over {res.timed_steps} steps on compiled code in {res.wall_s:.3g} s; "
              f"chunks that compiled {res.compile_s:.3g} s ({res.recomputed_chunks} recomputed after a "
              f"neighbour-list overflow); total {total_s:.3g} s", file=out)
    else:
        rate = cfg.n_fluid * steps / max(res.wall_s + res.compile_s, 1e-12)
        print(f"throughput: {rate:.4g} fluid particle-steps/s including compilation ({steps} steps in "
              f"{res.wall_s + res.compile_s:.3g} s: every chunk compiled); total {total_s:.3g} s", file=out)
    return EXIT_OK


# ---- validate -------------------------------------------------------------------------

def print_metrics_json(metrics, out=None) -> None:
    """One JSON object per metric, exactly the metric dict, one per line."""
    out = out or sys.stdout
    for m in metrics:
        print(json.dumps(m), file=out)


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(metrics) -> str:
    """Readable table of metric dicts."""
    cols = ["case", "metric", "value", "reference", "rel_error", "tolerance", "pass", "particles", "steps",
            "wall_s"]
    rows = [[("PASS" if m.get("pass") else "FAIL") if c == "pass" else _fmt(m.get(c, "")) for c in cols]
            for m in metrics]
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def validation_exit_code(metrics, errors=()) -> int:
    """1 if any metric failed (or a scene raised), else 0."""
    return EXIT_FAIL if errors or any(not m.get("pass", False) for m in metrics) else EXIT_OK


def cmd_validate(args, out=None) -> int:
    from . import scenes
    from .integrate import SimulationError

    out = out or sys.stdout
    names = args.scenes or scenes.names()
    mods = [(name, _scene(name)) for name in names]  # check every name before running anything
    metrics, errors = [], []
    for name, mod in mods:
        t0 = time.perf_counter()
        try:
            result = mod.validate(size=args.size)
        except SimulationError as e:
            errors.append(name)
            print(f"jaxsph validate: {name}: simulation failed: {e}", file=sys.stderr)
            continue
        metrics.extend(result)
        if args.json:
            print_metrics_json(result, out)
            out.flush()
        else:
            print(f"{name}: {len(result)} metric(s) in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if not args.json:
        print(format_table(metrics), file=out)
        n_fail = sum(not m["pass"] for m in metrics)
        print(f"\n{len(metrics) - n_fail}/{len(metrics)} metrics pass"
              + (f"; scene(s) that failed to run: {', '.join(errors)}" if errors else ""), file=out)
    return validation_exit_code(metrics, errors)


# ---- bench ----------------------------------------------------------------------------

def cmd_bench(args, out=None) -> int:
    from . import bench

    return bench.run(args, out=out)


# ---- main -----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    from . import __version__, bench

    parser = argparse.ArgumentParser(prog="jaxsph", description="Differentiable JAX SPH solver.")
    parser.add_argument("--version", action="version", version=f"jaxsph {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{list,run,validate,bench}")

    p = sub.add_parser("list", help="scenes and their --set keys")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="run a scene, write SCENE.h5 + .xdmf + .png")
    p.add_argument("scene")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene default (repeatable); see `jaxsph list`")
    p.add_argument("--out", default=None, help="output .h5 path (default: SCENE.h5 in the current folder)")
    p.add_argument("--frames", type=int, default=None,
                   help="number of output frames over the scene's run (default: the scene's plan)")
    p.add_argument("--frames-per-chunk", type=int, default=10, help="frames per compiled scan chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("validate", help="run validation cases; exit 1 if any metric fails")
    p.add_argument("scenes", nargs="*", metavar="SCENE", help="default: all scenes")
    p.add_argument("--json", action="store_true", help="one JSON object per metric per line")
    p.add_argument("--size", choices=("ci", "full"), default="ci")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="dam-break throughput benchmark (JSON lines)")
    bench.add_arguments(p)
    p.set_defaults(func=cmd_bench)
    return parser


HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def use_cpu_cores(environ=None) -> int:
    """Before JAX starts: one XLA host device per usable CPU core (``XLA_FLAGS``), so that the pair
    loops split their rows over the cores (physics.map_rows; XLA:CPU runs each loop on one
    thread). ``JAXSPH_CPU_DEVICES`` overrides the count (1: off); a device count already in
    ``XLA_FLAGS`` is left alone. Has no effect once JAX's backends have started. Returns the
    count asked for (0 if left alone)."""
    env = os.environ if environ is None else environ
    flags = env.get("XLA_FLAGS", "")
    if HOST_DEVICES_FLAG in flags:
        return 0
    asked = env.get("JAXSPH_CPU_DEVICES", "").strip()
    if asked:
        if not (asked.isdigit() and int(asked) >= 1):  # "0", "-2", "two"
            raise ValueError(f"JAXSPH_CPU_DEVICES = {asked!r}: must be an integer >= 1")
        n = int(asked)
    else:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if n > 1:
        env["XLA_FLAGS"] = f"{flags} {HOST_DEVICES_FLAG}={n}".strip()
    return n


def console_main() -> int:
    """The ``jaxsph`` command: :func:`use_cpu_cores`, then :func:`main`. (``main`` itself leaves
    the environment alone, so calling it from Python, e.g. in tests, changes no device count.)"""
    try:
        use_cpu_cores()
    except ValueError as e:
        print(f"jaxsph: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    return main()


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"jaxsph {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as e:  # scene builders and config validation: bad key, bad value
        if os.environ.get("JAXSPH_DEBUG"):
            raise
        print(f"jaxsph {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("jaxsph: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - SimulationError and friends: one clean line
        from .integrate import SimulationError

        if isinstance(e, SimulationError):
            print(f"jaxsph {args.command}: simulation failed: {e}", file=sys.stderr)
            return EXIT_FAIL
        raise


if __name__ == "__main__":
    sys.exit(console_main())
