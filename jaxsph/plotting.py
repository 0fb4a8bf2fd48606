"""Matplotlib helpers for particle snapshots and diagnostics time series.

matplotlib is imported inside the functions so that importing jaxsph never pulls it in
(or picks a backend); nothing here calls ``plt.show``. Positions are in metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

WALL_COLOR = "0.6"


def plot_particles(position, values=None, *, ax=None, cmap="viridis", size=None, label=None,
                   vmin=None, vmax=None, colorbar=True, title=None):
    """Scatter a particle snapshot with equal aspect; returns ax.

    Args:
      position: [n, 2] (or [n, 3]: the x-y projection is drawn) [m].
      values: [n] colour values, or a matplotlib colour (e.g. ``"0.6"``) / None for a
        single colour.
      size: marker area [pt^2]; by default chosen from the particle count and extent so
        that a uniformly filled region looks about closed.
      label: legend label, and colorbar label when coloured by values.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots()
    xy = np.asarray(position)[:, :2]
    if size is None:
        size = _marker_size(ax, xy)
    if values is None or isinstance(values, str):
        ax.scatter(xy[:, 0], xy[:, 1], s=size, color=values, linewidths=0, label=label)
    else:
        sc = ax.scatter(xy[:, 0], xy[:, 1], s=size, c=np.asarray(values), cmap=cmap,
                        vmin=vmin, vmax=vmax, linewidths=0, label=label)
        if colorbar:
            ax.figure.colorbar(sc, ax=ax, label=label)
    ax.set_aspect("equal")
    if title is not None:
        ax.set_title(title)
    return ax


def plot_phases(frame: dict[str, dict[str, np.ndarray]], field=None, *, ax=None, cmap="viridis",
                vmin=None, vmax=None, colorbar=True, title=None):
    """Draw every phase of one frame; returns ax.

    Args:
      frame: phase -> {"position": [n, 2], field: [n], ...}, e.g. frame i of
        ``io.read(path)["particles"]`` as ``{p: {k: v[i] for k, v in d.items()} ...}``.
      field: name of the field that colours the fluid; None draws it in one colour.

    Walls are grey and drawn first (underneath); other phases get one colour each.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots()
    # One marker size for all phases, from the whole snapshot, so particles look alike.
    everything = np.concatenate([np.asarray(p["position"])[:, :2] for p in frame.values()])
    size = _marker_size(ax, everything)
    n_solid = 0
    for name in sorted(frame, key=lambda name: "wall" not in name):
        position = frame[name]["position"]
        if "wall" in name:
            plot_particles(position, WALL_COLOR, ax=ax, size=size, label=name)
        elif name == "fluid" and field is not None:
            plot_particles(position, frame[name][field], ax=ax, cmap=cmap, size=size, label=name,
                           vmin=vmin, vmax=vmax, colorbar=False)
            if colorbar:
                ax.figure.colorbar(ax.collections[-1], ax=ax, label=field)
        else:
            plot_particles(position, f"C{n_solid % 10}", ax=ax, size=size, label=name)
            n_solid += 1
    if title is not None:
        ax.set_title(title)
    return ax


def plot_series(t, series: dict[str, np.ndarray], *, ax=None, xlabel="t [s]", ylabel=None,
                reference=None, title=None):
    """Line plot of named series [F] against t [F]; returns ax.

    Args:
      reference: optional name -> (t_ref, y_ref), drawn as markers (e.g. experiment or
        analytical data).
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots()
    for name, y in series.items():
        ax.plot(t, y, label=name)
    for name, (t_ref, y_ref) in (reference or {}).items():
        ax.plot(t_ref, y_ref, "o", mfc="none", label=name)
    ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.legend()
    return ax


def savefig(fig_or_ax, path, dpi=120):
    """Save the figure of ``fig_or_ax`` (a Figure or Axes) to ``path``; returns the Path.

    Parent folders are created. The figure stays open for further use.
    """
    from matplotlib.figure import Figure

    fig = fig_or_ax if isinstance(fig_or_ax, Figure) else fig_or_ax.figure
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def _marker_size(ax, xy: np.ndarray) -> float:
    """Marker area [pt^2] whose diameter is the mean particle spacing of ``xy`` [n, 2]
    at the scale of ``ax`` (equal aspect: the tighter axis sets the scale)."""
    if len(xy) == 0:
        return 1.0
    span = np.ptp(xy, axis=0)
    span = np.where(span > 0, span, span.max() if span.max() > 0 else 1.0)
    spacing = np.sqrt(span.prod() / len(xy))  # [m]
    box = ax.get_position()
    axes_pt = 72.0 * np.array([box.width * ax.figure.get_figwidth(),
                               box.height * ax.figure.get_figheight()])
    pt_per_m = (axes_pt / span).min()
    return float(np.clip((spacing * pt_per_m) ** 2, 0.05, 200.0))
