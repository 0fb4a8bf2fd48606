"""HDF5 output with an XDMF sidecar for ParaView (host side only: numpy in, numpy out).

File layout::

    /meta                      attrs: config_json, version, created
    /meta/params/<name>        flat parameter arrays (names as given, e.g. 'fluid.rho0')
    /time                      [F] float64 frame times [s]
    /particles                 attrs: dim
    /particles/<group>         attrs: start, stop (index range into the full particle arrays)
    /particles/<group>/<field> [F, n, ...] one chunk per frame
    /diagnostics/<name>        [F] or [F, k] time series

``<group>`` is an SPH phase (a static slice of the particle arrays) or an extra group
passed through ``FrameWriter.write_frames(..., other=...)`` (e.g. DEM bodies).
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path
from xml.etree import ElementTree as ET

import h5py
import numpy as np

# Rows per chunk of a diagnostics series: series are appended a few rows at a time and a
# chunk of one row each would make the file mostly chunk index.
_SERIES_CHUNK_ROWS = 1024


class FrameWriter:
    """Chunk-by-chunk HDF5 writer. Usable as a context manager.

    Args:
      path: output ``.h5`` file; the sidecar is ``path`` with suffix ``.xdmf``.
      meta: JSON-serialisable run description (config etc.); ``meta.get('version')`` is
        stored as the package version.
      phases: phase name -> ``(start, stop)`` index range into the full SPH arrays [N].
      dim: spatial dimension (2 or 3); ``position`` fields are ``[F, N, dim]``.
      params: flat name -> array/scalar (numeric), stored under ``/meta/params``.
      mode: h5py file mode; ``"a"`` appends frames to an existing file of the same layout.
    """

    def __init__(self, path, *, meta: dict, phases: dict[str, tuple[int, int]], dim: int,
                 params: dict[str, np.ndarray | float] | None = None, mode="w"):
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self.path = Path(path)
        self.xdmf_path = self.path.with_suffix(".xdmf")
        self.dim = dim
        self.phases = {name: (int(start), int(stop)) for name, (start, stop) in phases.items()}
        for name, (start, stop) in self.phases.items():
            if not 0 <= start <= stop:
                raise ValueError(f"phase {name!r}: invalid range ({start}, {stop})")
        self._n_total = max((stop for _, stop in self.phases.values()), default=0)

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, mode)
        f = self._file
        g_meta = f.require_group("meta")
        g_meta.attrs["config_json"] = json.dumps(meta, sort_keys=True, default=str)
        if meta.get("version") is not None:  # HDF5 attributes cannot hold None
            g_meta.attrs["version"] = str(meta["version"])
        if "created" not in g_meta.attrs:  # appending keeps the original creation time
            g_meta.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat()
        g_params = g_meta.require_group("params")
        for name, value in (params or {}).items():
            if name in g_params:
                del g_params[name]
            g_params.create_dataset(name, data=np.asarray(value))

        if "time" not in f:
            f.create_dataset("time", shape=(0,), maxshape=(None,), chunks=(_SERIES_CHUNK_ROWS,),
                             dtype=np.float64)
        g_particles = f.require_group("particles")
        g_particles.attrs["dim"] = dim
        for name, (start, stop) in self.phases.items():
            g = g_particles.require_group(name)
            g.attrs["start"], g.attrs["stop"] = start, stop
        f.require_group("diagnostics")
        f.flush()

    def write_frames(self, times: np.ndarray, fields: dict[str, np.ndarray], *,
                     other: dict[str, dict[str, np.ndarray]] | None = None) -> None:
        """Append F frames and flush.

        Args:
          times: [F] frame times [s].
          fields: name -> [F, N, ...] over all SPH particles; ``position`` is [F, N, dim].
            Each phase receives ``fields[name][:, start:stop]``.
          other: group -> {name -> [F, M, ...]} for arrays not indexed like the SPH
            particles (e.g. DEM bodies); stored unsliced in ``/particles/<group>``.

        Every call must pass the same fields and groups with the same per-frame shapes,
        so that all datasets stay aligned with ``/time``.
        """
        times = np.asarray(times, dtype=np.float64)
        if times.ndim != 1:
            raise ValueError(f"times must be 1-D [F], got shape {times.shape}")
        n_frames = len(times)
        fields = {name: np.asarray(a) for name, a in fields.items()}
        for name, a in fields.items():
            if a.ndim < 2 or a.shape[0] != n_frames or a.shape[1] < self._n_total:
                raise ValueError(f"field {name!r}: expected [{n_frames}, >={self._n_total}, ...],"
                                 f" got {a.shape}")

        # Slice everything before writing anything, so a bad call leaves the file untouched.
        # Empty phases are skipped: HDF5 cannot chunk a zero-length axis.
        blocks = {phase: {name: a[:, start:stop] for name, a in fields.items()}
                  for phase, (start, stop) in self.phases.items() if stop > start}
        for group, arrays in (other or {}).items():
            if group in self.phases:
                raise ValueError(f"other group {group!r} clashes with a phase name")
            arrays = {name: np.asarray(a) for name, a in arrays.items()}
            for name, a in arrays.items():
                if a.ndim < 2 or a.shape[0] != n_frames:
                    raise ValueError(f"{group}/{name}: expected [{n_frames}, M, ...], got {a.shape}")
            blocks[group] = arrays
        for group, arrays in blocks.items():
            if "position" not in arrays or arrays["position"].shape[2:] != (self.dim,):
                raise ValueError(f"group {group!r} needs 'position' of shape [F, n, {self.dim}]")
        layout = {g: {name: a.shape[1:] for name, a in arrays.items()} for g, arrays in blocks.items()}
        stored = self._layout()
        if self._file["time"].shape[0] > 0 and layout != stored:
            raise ValueError(f"frame layout {layout} differs from the file's {stored}")

        g_particles = self._file["particles"]
        for group, arrays in blocks.items():
            g = g_particles.require_group(group)
            if group not in self.phases:
                g.attrs["start"], g.attrs["stop"] = 0, arrays["position"].shape[1]
            for name, a in arrays.items():
                _append(g, name, a, chunk_rows=1)
        # Time goes last: after an interruption /time never claims frames that are missing.
        _append(self._file, "time", times, chunk_rows=_SERIES_CHUNK_ROWS)
        self._file.flush()
        _write_xdmf(self._file, self.xdmf_path, self.dim)

    def write_series(self, series: dict[str, np.ndarray]) -> None:
        """Append diagnostics time series (name -> [F] or [F, k]) to /diagnostics and flush."""
        g = self._file["diagnostics"]
        for name, values in series.items():
            _append(g, name, np.asarray(values), chunk_rows=_SERIES_CHUNK_ROWS)
        self._file.flush()

    def close(self) -> None:
        """Write the XDMF sidecar and close the HDF5 file; idempotent."""
        if self._file is None:
            return
        _write_xdmf(self._file, self.xdmf_path, self.dim)
        self._file.close()
        self._file = None

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _layout(self) -> dict[str, dict[str, tuple]]:
        """Stored group -> field -> per-frame shape, for groups that hold datasets."""
        return {g_name: {name: ds.shape[1:] for name, ds in g.items()}
                for g_name, g in self._file["particles"].items() if len(g)}


def _append(parent: h5py.Group, name: str, data: np.ndarray, *, chunk_rows: int) -> None:
    """Append ``data`` [R, ...] along axis 0 of the resizable dataset ``parent[name]``.

    The dataset is created on first use with ``maxshape (None, ...)`` and chunks of
    ``chunk_rows`` rows, so each chunk is written once and never rewritten.
    """
    if name not in parent:
        parent.create_dataset(name, shape=(0, *data.shape[1:]), maxshape=(None, *data.shape[1:]),
                              chunks=(chunk_rows, *data.shape[1:]), dtype=data.dtype)
    ds = parent[name]
    if ds.shape[1:] != data.shape[1:]:
        raise ValueError(f"{ds.name}: cannot append rows of shape {data.shape[1:]} to {ds.shape}")
    old = ds.shape[0]
    ds.resize(old + data.shape[0], axis=0)
    ds[old:] = data


def read(path) -> dict:
    """Read a file written by :class:`FrameWriter`.

    Returns:
      ``{"meta": dict (parsed config_json plus 'version'), "params": {name: ndarray},
      "time": [F], "particles": {group: {field: [F, n, ...]}}, "diagnostics": {name: [F, ...]}}``
    """
    with h5py.File(path, "r") as f:
        meta = json.loads(f["meta"].attrs["config_json"])
        meta["version"] = f["meta"].attrs.get("version")
        params = {}

        def collect(name, obj):
            # visititems also recovers names containing '/', stored as nested groups.
            if isinstance(obj, h5py.Dataset):
                params[name] = np.asarray(obj[()])

        f["meta/params"].visititems(collect)
        return {
            "meta": meta,
            "params": params,
            "time": f["time"][()],
            "particles": {group: {name: ds[()] for name, ds in g.items()}
                          for group, g in f["particles"].items()},
            "diagnostics": {name: ds[()] for name, ds in f["diagnostics"].items()},
        }


# ---------------------------------------------------------------------------------------
# XDMF sidecar

_NUMBER_TYPES = {"f": "Float", "i": "Int", "u": "UInt"}


def _write_xdmf(f: h5py.File, xdmf_path: Path, dim: int) -> None:
    """Describe every particle group of the open file ``f`` as an XDMF temporal collection.

    Each frame is a Polyvertex grid whose geometry and attributes are HyperSlab views
    (one frame row) into the per-group datasets; the HDF5 file is referenced by basename
    so the .h5/.xdmf pair can be moved together. Fields that are not numeric (e.g. bool)
    or have more than one component axis are left to the HDF5 file only.
    """
    h5_name = Path(f.filename).name
    times = f["time"][()]
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    for group, g in f["particles"].items():
        if "position" not in g:
            continue
        n = g["position"].shape[1]
        collection = ET.SubElement(domain, "Grid", Name=group, GridType="Collection",
                                   CollectionType="Temporal")
        for frame, t in enumerate(times):
            grid = ET.SubElement(collection, "Grid", Name=f"{group}_{frame:06d}", GridType="Uniform")
            ET.SubElement(grid, "Time", Value=repr(float(t)))
            ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                          NodesPerElement="1")
            geometry = ET.SubElement(grid, "Geometry", GeometryType="XY" if dim == 2 else "XYZ")
            geometry.append(_frame_slab(h5_name, g["position"], frame))
            for name, ds in g.items():
                if name == "position" or ds.dtype.kind not in _NUMBER_TYPES or ds.ndim > 3:
                    continue
                if ds.ndim == 2:
                    _attribute(grid, name, "Scalar", _frame_slab(h5_name, ds, frame))
                elif ds.shape[2] == 3:
                    _attribute(grid, name, "Vector", _frame_slab(h5_name, ds, frame))
                else:
                    # ParaView expects 3-component vectors; 2-component (or k-component)
                    # fields are exposed as one scalar per component instead.
                    k = ds.shape[2]
                    suffixes = "xyz" if k <= 3 else [str(c) for c in range(k)]
                    for c in range(k):
                        _attribute(grid, f"{name}_{suffixes[c]}", "Scalar",
                                   _frame_slab(h5_name, ds, frame, component=c))
    ET.indent(root)
    # Write-then-rename: a crash while writing never leaves a truncated sidecar behind.
    tmp = xdmf_path.with_name(xdmf_path.name + ".tmp")
    ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    os.replace(tmp, xdmf_path)


def _attribute(grid: ET.Element, name: str, kind: str, data: ET.Element) -> None:
    attribute = ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node")
    attribute.append(data)


def _frame_slab(h5_name: str, ds: h5py.Dataset, frame: int, component: int | None = None
                ) -> ET.Element:
    """HyperSlab DataItem selecting row ``frame`` (and optionally one last-axis component)
    of the dataset ``ds`` [F, n, ...]."""
    start = [frame] + [0] * (ds.ndim - 1)
    count = [1, *ds.shape[1:]]
    if component is not None:
        start[-1], count[-1] = component, 1
    # Shape of the selection once its singleton frame (and component) axis is dropped.
    result_dims = count[1:] if component is None else count[1:-1]
    slab = ET.Element("DataItem", ItemType="HyperSlab", Type="HyperSlab",
                      Dimensions=_dims(result_dims))
    selection = ET.SubElement(slab, "DataItem", Dimensions=f"3 {ds.ndim}", Format="XML",
                              NumberType="Int")
    selection.text = " ".join(_dims(row) for row in (start, [1] * ds.ndim, count))
    heavy = ET.SubElement(slab, "DataItem", Dimensions=_dims(ds.shape), Format="HDF",
                          NumberType=_NUMBER_TYPES[ds.dtype.kind], Precision=str(ds.dtype.itemsize))
    heavy.text = f"{h5_name}:{ds.name}"
    return slab


def _dims(values) -> str:
    return " ".join(str(int(v)) for v in values)
