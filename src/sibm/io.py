"""Run-folder output: ``trajectory.h5`` (time series from step 0 and position snapshots), an XDMF
file for ParaView, atomic checkpoints and ``summary.json``.

Layout of ``trajectory.h5``:
  /series/<name>          (n_records,) float64, one per time series; /series/time in ns, /series/step
  /snapshots/time         (n_snapshots,) ns
  /snapshots/membrane     (n_snapshots, N_v, 3) nm   (when a membrane is present)
  /snapshots/solutes      (n_snapshots, N_p, 3) nm   (when solutes are present)
  /mesh/faces             (F, 3) vertex indices
  /fluid/modal_temperature  T_k of (4.7) averaged over the records, one per mode pair; /fluid/on_K
The file is opened, extended and closed once per block, so an interrupted run leaves it readable.
"""

import json
import os
from pathlib import Path

import h5py
import numpy as np

from sibm.statistics import mean_stderr

TRAJECTORY = "trajectory.h5"
XDMF = "trajectory.xdmf"
CHECKPOINT = "checkpoint.npz"
SUMMARY = "summary.json"
CONFIG = "config.toml"


def create_trajectory(folder: Path, faces=None):
    with h5py.File(folder / TRAJECTORY, "w") as f:
        f.create_group("series")
        f.create_group("snapshots")
        if faces is not None:
            f.create_dataset("mesh/faces", data=np.asarray(faces, dtype=np.int64))


def _append(group, name, values):
    values = np.asarray(values)
    if name not in group:
        group.create_dataset(name, data=values, maxshape=(None,) + values.shape[1:], chunks=True)
    else:
        d = group[name]
        n = d.shape[0]
        d.resize(n + values.shape[0], axis=0)
        d[n:] = values


def append_block(folder: Path, series: dict, snapshots: dict):
    """Append a block's records and snapshots (dicts of arrays with the record axis first)."""
    with h5py.File(folder / TRAJECTORY, "a") as f:
        for name, values in series.items():
            _append(f["series"], name, values)
        for name, values in snapshots.items():
            _append(f["snapshots"], name, values)


def truncate_trajectory(folder: Path, n_records: int, n_snapshots: int):
    """Drop records and snapshots beyond a checkpoint (before a resume recomputes them)."""
    with h5py.File(folder / TRAJECTORY, "a") as f:
        for group, n in (("series", n_records), ("snapshots", n_snapshots)):
            for d in f[group].values():
                if d.shape[0] > n:
                    d.resize(n, axis=0)


def write_modal_temperature(folder: Path, modal_mean, unique, on_K):
    """/fluid/modal_temperature: T_k of (4.7) averaged over the records, one value per mode pair
    {k, N − k} (k = 0 excluded), and /fluid/on_K marking the modes of 𝒦."""
    with h5py.File(folder / TRAJECTORY, "a") as f:
        for name, data in (("fluid/modal_temperature", np.asarray(modal_mean)[unique]), ("fluid/on_K", on_K[unique])):
            if name in f:
                del f[name]
            f.create_dataset(name, data=data)


def read_modal_temperature(folder: Path):
    """(T_k, on_K) from /fluid, or None when the run has not finished a block."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        if "fluid" not in f:
            return None
        return f["fluid/modal_temperature"][()], f["fluid/on_K"][()]


def read_trajectory(folder: Path):
    """(series, snapshots, faces) as dicts of NumPy arrays (faces None without a membrane)."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        series = {k: v[()] for k, v in f["series"].items()}
        snapshots = {k: v[()] for k, v in f["snapshots"].items()}
        faces = f["mesh/faces"][()] if "mesh" in f else None
    return series, snapshots, faces


def atomic_write_bytes(path: Path, write):
    """Write through ``write(file)`` to a temporary file, fsync, then rename over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def save_checkpoint(folder: Path, state, n_records: int, n_snapshots: int, modal_sum):
    """The dynamical state, how much output it corresponds to and the running sum of the modal
    temperatures over those records, written atomically."""
    arrays = {"u_hat": np.asarray(state.u_hat), "X": np.asarray(state.X), "step": np.asarray(state.step),
              "n_records": np.asarray(n_records), "n_snapshots": np.asarray(n_snapshots),
              "modal_sum": np.asarray(modal_sum)}
    atomic_write_bytes(folder / CHECKPOINT, lambda f: np.savez(f, **arrays))


def load_checkpoint(folder: Path):
    with np.load(folder / CHECKPOINT) as data:
        return {k: data[k] for k in data.files}


def write_summary(folder: Path, series: dict, equilibration_ns: float, extra: dict):
    """``{"NAME": {"mean", "stderr"}}`` over the part of each series after ``equilibration_ns``."""
    time = series["time"]
    keep = time >= equilibration_ns
    out = {}
    for name, values in series.items():
        if name in ("time", "step", "status"):
            continue
        v = values[keep]
        if v.size >= 2 and np.all(np.isfinite(v)):
            est = mean_stderr(v)
            out[name] = {"mean": est.mean, "stderr": est.stderr}
    out.update(extra)
    atomic_write_bytes(folder / SUMMARY, lambda f: f.write(json.dumps(out, indent=2).encode()))
    return out


def write_xdmf(folder: Path):
    """An XDMF file over ``trajectory.h5``: the membrane as triangles, the solutes as points, per snapshot."""
    with h5py.File(folder / TRAJECTORY, "r") as f:
        times = f["snapshots/time"][()] if "time" in f["snapshots"] else np.zeros(0)
        membrane = f["snapshots/membrane"].shape if "membrane" in f["snapshots"] else None
        solutes = f["snapshots/solutes"].shape if "solutes" in f["snapshots"] else None
        faces = f["mesh/faces"].shape if "mesh" in f else None
    grids = []
    for i, t in enumerate(times):
        parts = []
        if membrane is not None:
            parts.append(_xdmf_grid("membrane", "Triangle", faces[0], faces, "mesh/faces", membrane, "membrane", i))
        if solutes is not None:
            parts.append(_xdmf_grid("solutes", "Polyvertex", solutes[1], None, None, solutes, "solutes", i))
        grids.append(f'<Grid Name="t{i}" GridType="Collection" CollectionType="Spatial"><Time Value="{t:.10g}"/>'
                     + "".join(parts) + "</Grid>")
    text = ('<?xml version="1.0"?>\n<Xdmf Version="3.0"><Domain>'
            '<Grid Name="trajectory" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")
    atomic_write_bytes(folder / XDMF, lambda fh: fh.write(text.encode()))


def _xdmf_grid(name, topology, n_cells, faces_shape, faces_path, shape, dataset, index):
    n_points = shape[1]
    topo = (f'<Topology TopologyType="Triangle" NumberOfElements="{n_cells}"><DataItem Dimensions="{faces_shape[0]} 3" '
            f'NumberType="Int" Precision="8" Format="HDF">{TRAJECTORY}:/{faces_path}</DataItem></Topology>'
            if topology == "Triangle" else
            f'<Topology TopologyType="Polyvertex" NumberOfElements="{n_points}" NodesPerElement="1"/>')
    hyperslab = (f'<DataItem ItemType="HyperSlab" Dimensions="{n_points} 3">'
                 f'<DataItem Dimensions="3 3" Format="XML">{index} 0 0 1 1 1 1 {n_points} 3</DataItem>'
                 f'<DataItem Dimensions="{shape[0]} {n_points} 3" NumberType="Float" Precision="8" Format="HDF">'
                 f'{TRAJECTORY}:/snapshots/{dataset}</DataItem></DataItem>')
    return f'<Grid Name="{name}">{topo}<Geometry GeometryType="XYZ">{hyperslab}</Geometry></Grid>'
