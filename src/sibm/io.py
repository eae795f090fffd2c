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
A series folder (``sibm export-series``, :func:`export_series`) holds /series alone, its
trajectory.h5 marked with the attribute ``exported_from``.
"""

import fcntl
import hashlib
import json
import os
import shutil
import time
import tomllib
import zipfile
from pathlib import Path
from typing import NamedTuple, Optional

import h5py
import numpy as np

from sibm.config import ConfigError
from sibm.statistics import mean_stderr, relaxed_after

TRAJECTORY = "trajectory.h5"
XDMF = "trajectory.xdmf"
CHECKPOINT = "checkpoint.npz"
SUMMARY = "summary.json"
CONFIG = "config.toml"


def _writable(folder: Path, mode: str = "a"):
    """trajectory.h5 opened for writing without HDF5's own file lock. The folder lock (:class:`FolderLock`)
    already keeps one writer per folder; HDF5's lock would instead make a block's append fail
    whenever a reader (a notebook, `sibm plot`, `sibm status`) has the file open at that moment."""
    return h5py.File(Path(folder) / TRAJECTORY, mode, locking=False)


def create_trajectory(folder: Path, faces=None):
    with _writable(folder, "w") as f:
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
    with _writable(folder) as f:
        for name, values in series.items():
            _append(f["series"], name, values)
        for name, values in snapshots.items():
            _append(f["snapshots"], name, values)


def truncate_trajectory(folder: Path, n_records: int, n_snapshots: int):
    """Drop records and snapshots beyond a checkpoint (before a resume recomputes them)."""
    with _writable(folder) as f:
        for group, n in (("series", n_records), ("snapshots", n_snapshots)):
            for d in f[group].values():
                if d.shape[0] > n:
                    d.resize(n, axis=0)


def write_modal_temperature(folder: Path, modal_mean, unique, on_K):
    """/fluid/modal_temperature: T_k of (4.7) averaged over the records, one value per mode pair
    {k, N − k} (k = 0 excluded), and /fluid/on_K marking the modes of 𝒦."""
    with _writable(folder) as f:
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


def trajectory_lengths(folder: Path):
    """(records, snapshots) in trajectory.h5: the shortest series and snapshot datasets."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        series = min((d.shape[0] for d in f["series"].values()), default=0)
        snapshots = min((d.shape[0] for d in f["snapshots"].values()), default=0)
    return series, snapshots


def series_names(folder: Path) -> set:
    """The names of the time series in a run folder's trajectory.h5."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        return set(f["series"])


def read_series(folder: Path) -> dict:
    """The time series of a run folder's trajectory as a dict of NumPy arrays (no snapshots)."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        return {k: v[()] for k, v in f["series"].items()}


EXPORTED_FROM = "exported_from"
"""The attribute of a series folder's trajectory.h5 (:func:`export_series`): the resolved path of the
run folder it was exported from, which ``sibm compare`` takes as its identity."""


def export_series(folder: Path, dest: Path) -> int:
    """A series folder: ``dest/config.toml`` (FOLDER's) and a gzipped ``dest/trajectory.h5`` with
    FOLDER's time series alone, up to its newest checkpoint (:func:`complete_series`). No
    snapshots, no checkpoint. Written to a temporary sibling folder and renamed, so a failure
    leaves no DEST. Returns the number of records."""
    folder, dest = Path(folder), Path(dest)
    series = complete_series(folder)
    partial = dest.with_name(f".{dest.name}.partial-{os.getpid()}")
    try:
        partial.mkdir()
        (partial / CONFIG).write_bytes((folder / CONFIG).read_bytes())
        create_trajectory(partial)
        with _writable(partial) as f:
            f.attrs[EXPORTED_FROM] = series_source(folder) or str(folder.resolve())  # an export of an export: the run
            for name, values in series.items():
                f["series"].create_dataset(name, data=values, compression="gzip")
        os.rename(partial, dest)
    except OSError as error:
        shutil.rmtree(partial, ignore_errors=True)
        raise FolderError(f"{str(dest)!r}: cannot be written ({error})") from None
    return len(next(iter(series.values())))  # complete_series cut every series to one length


def complete_series(folder: Path) -> dict:
    """The time series of a run folder up to its newest checkpoint, which a running run writes
    after the records it covers (later ones may be half-appended), or all of a series folder's.
    Raises :class:`FolderError` when there are none or the file cannot be read."""
    folder = Path(folder)
    try:
        source = series_source(folder)
        series = read_series(folder)
    except (OSError, KeyError) as error:  # h5py reports a damaged file as OSError; KeyError: no /series
        raise FolderError(f"{str(folder / TRAJECTORY)!r}: cannot be read ({error})") from None
    n = min((values.shape[0] for values in series.values()), default=0) if source else \
        int(load_checkpoint(folder)["n_records"])
    short = sorted(name for name, values in series.items() if values.shape[0] < n)
    if short:
        raise FolderError(f"{str(folder / TRAJECTORY)!r}: {', '.join(short)} hold fewer records than the "
                          f"checkpoint's {n}")
    if n == 0:
        raise FolderError(f"{str(folder)!r}: no records yet")
    return {name: values[:n] for name, values in series.items()}


def series_source(folder: Path) -> Optional[str]:
    """The run folder a series folder was exported from (:data:`EXPORTED_FROM`), None for a run folder."""
    with h5py.File(Path(folder) / TRAJECTORY, "r") as f:
        source = f.attrs.get(EXPORTED_FROM)
    return None if source is None else str(source)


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


CHECKPOINT_PREVIOUS = "checkpoint.prev.npz"
LOCK = ".lock"
LAST_GOOD = "last_good.npz"
"""Written when a run diverges: its presence marks a run (or a batch's replica) that diverged."""


class FolderError(ConfigError):
    """A run folder that cannot be used: in use, not a run, unreadable files (exit 2)."""


def _checksum(arrays: dict) -> str:
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(name.encode() + str(value.dtype).encode() + str(value.shape).encode() + value.tobytes())
    return digest.hexdigest()


def save_checkpoint(folder: Path, arrays: dict):
    """Write ``arrays`` with their SHA-256 checksum atomically as checkpoint.npz, keeping the
    previous generation as checkpoint.prev.npz (a fallback when the newest fails to load)."""
    folder = Path(folder)
    data = {**{k: np.asarray(v) for k, v in arrays.items()}, "checksum": np.asarray(_checksum(arrays))}
    if (folder / CHECKPOINT).exists():
        os.replace(folder / CHECKPOINT, folder / CHECKPOINT_PREVIOUS)
    atomic_write_bytes(folder / CHECKPOINT, lambda f: np.savez(f, **data))


def _load_verified(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    stored = str(arrays.pop("checksum"))
    if _checksum(arrays) != stored:
        raise ValueError("checksum mismatch")
    return arrays


def load_checkpoint(folder: Path, report=None) -> dict:
    """The newest checkpoint generation that loads and passes its checksum; ``report(message)``
    is told when the newest is skipped. Raises :class:`FolderError` when none does."""
    folder = Path(folder)
    problems = []
    for name in (CHECKPOINT, CHECKPOINT_PREVIOUS):
        if not (folder / name).exists():
            continue
        try:
            arrays = _load_verified(folder / name)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
            problems.append(f"{name}: {error or type(error).__name__}")
            continue
        if problems and report is not None:
            report(f"{problems[0]}; using the previous generation {name}")
        return arrays
    raise FolderError(f"{str(folder)!r}: no checkpoint that loads ({'; '.join(problems) or 'none written'})")


STATE_KEYS = ("X", "config", "step")
"""What a state file (``sibm export-state``) keeps of a checkpoint: the positions, the TOML text of
the run that wrote them and its step; the fluid is left out (a run started from it draws its own)."""


def save_state(path: Path, checkpoint: dict):
    """Write the :data:`STATE_KEYS` of ``checkpoint`` with their SHA-256 checksum atomically to
    ``path``: a file of 3·8 bytes per point that ``run.start_from`` takes in place of a folder."""
    arrays = {k: np.asarray(checkpoint[k]) for k in STATE_KEYS}
    data = {**arrays, "checksum": np.asarray(_checksum(arrays))}
    atomic_write_bytes(Path(path), lambda f: np.savez_compressed(f, **data))


def load_state(path: Path) -> dict:
    """The arrays of a state file (or of a checkpoint file, which holds them too) after its
    checksum; raises :class:`FolderError` naming the file when it does not load or lacks a key."""
    try:
        arrays = _load_verified(Path(path))
    except KeyError:
        raise FolderError(f"{str(path)!r}: not a state file (no checksum)") from None
    except (OSError, ValueError, TypeError, EOFError, zipfile.BadZipFile) as error:  # TypeError: an .npy, not an archive
        raise FolderError(f"{str(path)!r}: not a state file that loads ({error or type(error).__name__})") from None
    missing = [k for k in STATE_KEYS if k not in arrays]
    if missing:
        raise FolderError(f"{str(path)!r}: not a state file (no {', '.join(missing)})")
    return arrays


class FolderLock:
    """An exclusive advisory lock on a run folder for the life of a run (``flock`` on .lock, released
    by the OS when the process dies, so a killed run's folder resumes without clean-up)."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / LOCK

    RETRIES = 8  # over ~1 s: :func:`lock_holder` takes the lock shared for an instant, which must not refuse a run

    def __enter__(self):
        self.file = open(self.path, "a+")
        for attempt in range(self.RETRIES + 1):
            try:
                fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if attempt < self.RETRIES:
                    time.sleep(0.005 * 2**attempt)
                    continue
                self.file.seek(0)
                holder = self.file.read().strip() or "unknown"
                self.file.close()
                raise FolderError(f"{str(self.path.parent)!r}: in use by another sibm process (PID {holder})") from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(str(os.getpid()))
        self.file.flush()
        return self

    def __exit__(self, *exc):
        self.file.close()


def lock_holder(folder: Path) -> Optional[str]:
    """The PID that the sibm process holding ``folder``'s lock wrote (a run in progress there), or
    None when no process holds it. Takes the lock only for an instant, shared, and writes nothing."""
    try:
        f = open(Path(folder) / LOCK)
    except FileNotFoundError:
        return None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return f.read().strip() or "unknown"
        fcntl.flock(f, fcntl.LOCK_UN)
    return None


class RunState(NamedTuple):
    """Where a run folder stands (:func:`run_state`)."""

    state: str  # 'new' (nothing run yet), 'unfinished' (resumable), 'done' (checkpoint at time.steps), 'diverged'
    step: int  # the newest checkpoint's step (0 when new)
    steps: int  # time.steps of config.toml (0 when new)
    dt: float  # time.dt (ns; 0 when new; for time.scheme = "mc" a pseudo-time per move)
    recorded_step: Optional[int]  # the step of the last record in trajectory.h5 (None: none, or unreadable now)
    holder: Optional[str]  # PID of the process running it now (:func:`lock_holder`), else None
    idle_s: Optional[float]  # seconds since trajectory.h5 or a checkpoint last changed (None when new)
    rate: Optional[float]  # steps per second between its last two checkpoints, when both are from the running process
    scheme: Optional[str] = None  # time.scheme of config.toml (None when new)


def run_state(folder: Path) -> RunState:
    """The state of the run folder ``folder`` from its config.toml, checkpoint, last_good.npz,
    trajectory.h5 and lock, read without changing anything (a running run may be inspected)."""
    folder = Path(folder)
    holder = lock_holder(folder)
    if not (folder / CONFIG).exists():
        return RunState("new", 0, 0, 0.0, None, holder, None, None)
    time_config = tomllib.loads((folder / CONFIG).read_text())["time"]
    steps, dt, scheme = int(time_config["steps"]), float(time_config["dt"]), time_config.get("scheme", "explicit")
    if not any((folder / name).exists() for name in (CHECKPOINT, CHECKPOINT_PREVIOUS)):
        # starting (its config written, its step-0 checkpoint not yet), or killed in that instant
        return RunState("new", 0, steps, dt, None, holder, None, None, scheme)
    step = int(load_checkpoint(folder)["step"])
    if (folder / LAST_GOOD).exists():
        state = "diverged"
    else:
        state = "done" if step >= steps else "unfinished"
    try:
        with h5py.File(folder / TRAJECTORY, "r") as f:
            recorded = f["series/step"]
            recorded_step = int(recorded[-1]) if recorded.shape[0] else None
    except (OSError, KeyError):  # not written yet, or being written this instant
        recorded_step = None
    written = [p.stat().st_mtime for p in (folder / TRAJECTORY, folder / CHECKPOINT) if p.exists()]
    return RunState(state, step, steps, dt, recorded_step, holder, time.time() - max(written) if written else None,
                    _checkpoint_rate(folder, step) if holder and state == "unfinished" else None, scheme)


def _checkpoint_rate(folder: Path, step: int) -> Optional[float]:
    """Steps per second from the two checkpoint generations, when both were written after the lock
    was taken (the lock file is rewritten then), i.e. by the process running now."""
    try:
        started = (folder / LOCK).stat().st_mtime
        newest, previous = (folder / CHECKPOINT).stat().st_mtime, (folder / CHECKPOINT_PREVIOUS).stat().st_mtime
        if not started <= previous < newest:
            return None
        with np.load(folder / CHECKPOINT_PREVIOUS, allow_pickle=False) as data:  # its step only
            advanced = step - int(data["step"])
        return advanced / (newest - previous) if advanced > 0 else None  # not when a generation rotated between reads
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


class TrajectoryWriter:
    """Appends each block's time series and snapshots to trajectory.h5; at the end writes the
    time-averaged modal temperatures (4.7), summary.json and the XDMF file."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def block(self, sim, records: dict, progress):
        series = {k: v for k, v in records.items() if k not in ("status", "positions")}
        snap = (series["step"] % sim.config.output.snapshot_every) == 0
        positions = records["positions"][snap]
        n_v = sim.system.n_membrane
        snapshots = {"time": series["time"][snap]}
        if n_v:
            snapshots["membrane"] = positions[:, :n_v]
        if sim.system.n_solutes:
            snapshots["solutes"] = positions[:, n_v:]
        append_block(self.folder, series, snapshots)

    def diverged(self, sim, error, progress):
        if error.records and len(error.records["step"]):
            self.block(sim, error.records, progress)

    def finish(self, sim, progress, outcome):
        from sibm.grid import in_K, unique_mode_mask

        if outcome.value != "diverged" and progress.n_records and sim.accumulate is not None:
            write_modal_temperature(self.folder, progress.modal_sum / progress.n_records,
                                    unique_mode_mask(sim.fluid.grid), in_K(sim.fluid.grid))
        series, _, _ = read_trajectory(self.folder)
        write_summary(self.folder, series, sim.config.output.equilibration, {})
        write_xdmf(self.folder)


class CheckpointWriter:
    """A checkpoint after every block (the state, the output written so far, the running sum of
    the modal temperatures and the resolved config); ``last_good.npz`` when the run diverges."""

    def __init__(self, folder: Path, config_text: str):
        self.folder, self.config_text = Path(folder), config_text

    def block(self, sim, records, progress):
        save_checkpoint(self.folder, checkpoint_arrays(progress, self.config_text))

    def diverged(self, sim, error, progress):
        good = error.last_good
        atomic_write_bytes(self.folder / LAST_GOOD, lambda f: np.savez(
            f, u_hat=np.asarray(good.u_hat), X=np.asarray(good.X), step=np.asarray(good.step)))

    def finish(self, sim, progress, outcome):
        pass


def checkpoint_arrays(progress, config_text: str) -> dict:
    state = progress.state
    return {"u_hat": np.asarray(state.u_hat), "X": np.asarray(state.X), "step": np.asarray(state.step),
            "n_records": np.asarray(progress.n_records), "n_snapshots": np.asarray(progress.n_snapshots),
            "modal_sum": np.asarray(progress.modal_sum), "config": np.asarray(config_text)}


def equilibrated_series(series: dict, equilibration_ns: float) -> dict:
    """Each recorded observable at the records with time ≥ ``equilibration_ns`` (the bookkeeping
    series time, step and status left out)."""
    keep = series["time"] >= equilibration_ns
    return {name: values[keep] for name, values in series.items() if name not in ("time", "step", "status")}


def equilibration_time(config, series: dict) -> float:
    """When a vesicle run's averages start (docs/validation/table1.md): a Monte Carlo run's
    ``output.equilibration``; for a dynamic run, where its radius has relaxed
    (:func:`sibm.statistics.relaxed_after`), at least ``output.equilibration``. ValueError when a
    dynamic run has not relaxed."""
    if config.time.scheme == "mc":
        return config.output.equilibration
    return relaxed_after(series["time"], series["radius"], config.output.equilibration)


def write_summary(folder: Path, series: dict, equilibration_ns: float, extra: dict):
    """``{"NAME": {"mean", "stderr"}}`` over the part of each series after ``equilibration_ns``."""
    out = {}
    for name, v in equilibrated_series(series, equilibration_ns).items():
        if v.size >= 2 and np.all(np.isfinite(v)):
            est = mean_stderr(v)
            out[name] = {"mean": est.mean, "stderr": est.stderr}
    out.update(extra)
    atomic_write_bytes(folder / SUMMARY, lambda f: f.write(json.dumps(out, indent=2).encode()))
    return out


ENSEMBLE = "ensemble.json"


def write_ensemble_summary(folder: Path, replica_folders, outcomes) -> dict:
    """ensemble.json of a batch: for each series in every kept replica's summary.json, the mean
    over the replicas of their time averages and its standard error, the replicas' standard
    deviation over √n (independent copies; with one kept replica, that replica's own SE); the
    replicas that diverged are left out and listed. Also ``replicas``: count, kept, outcomes."""
    kept = [Path(f) for f, o in zip(replica_folders, outcomes) if o != "diverged" and (Path(f) / SUMMARY).exists()]
    summaries = [json.loads((f / SUMMARY).read_text()) for f in kept]
    out = {"replicas": {"count": len(outcomes), "kept": len(kept), "outcomes": list(outcomes)}}
    names = set.intersection(*(set(s) for s in summaries)) if summaries else set()
    for name in sorted(names):
        means = np.array([s[name]["mean"] for s in summaries])
        stderr = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else float(summaries[0][name]["stderr"])
        out[name] = {"mean": float(means.mean()), "stderr": stderr}
    atomic_write_bytes(Path(folder) / ENSEMBLE, lambda f: f.write(json.dumps(out, indent=2).encode()))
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
