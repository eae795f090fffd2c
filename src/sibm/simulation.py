"""A run described by a :class:`sibm.config.RunConfig`: building the system, running it in
checkpointed blocks into a run folder, resuming, and the exit codes of the CLI.

Blocks are ``output.checkpoint_every`` steps long. After each block the records and snapshots are
appended to ``trajectory.h5`` and a checkpoint is written atomically; so a run killed at any moment
loses at most the steps since its last checkpoint, and ``resume`` continues bit for bit as an
uninterrupted run would (the key of step n is ``fold_in(key, n)``). SIGINT stops after the current
block, with its checkpoint written.
"""

import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sibm import io
from sibm.config import RunConfig, read_positions, to_toml
from sibm.fluid import equilibrium_velocity, fluid_coefficients
from sibm.grid import Grid, in_K, unique_mode_mask
from sibm.integrator import Model, Setup, State, initial_state, pressure_field
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere
from sibm.model import System, SystemParams
from sibm.observables import (
    centroid,
    effective_radius,
    membrane_volume,
    modal_temperature,
    pressure_jump,
    temperature,
    wall_pressure,
)
from sibm.run import DivergenceError, run_blocks, system_status
from sibm.solutes import make_cell_grid, wall_strength_for_barrier, well_strength_for_barrier

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_UNSTABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


@dataclass
class Simulation:
    """Everything a run needs, built from a config (see :func:`build`)."""

    config: RunConfig
    grid: Grid
    setup: Setup
    model: Model
    system: System
    params: SystemParams
    key: jax.Array  # steps use fold_in(key, n)
    key_initial: jax.Array  # the initial fluid velocity
    X0: np.ndarray
    faces: np.ndarray | None

    def initial_state(self) -> State:
        u0 = None
        if self.config.fluid.start == "equilibrium" and self.config.fluid.thermal:
            u0 = equilibrium_velocity(self.model.fluid, self.key_initial, self.grid, self.config.fluid.rho, self.config.kT)
        return initial_state(self.grid, self.X0, u0)

    def observe(self, state: State) -> dict:
        """The time series of DESIGN.md that apply to this run (absent, not zero, otherwise)."""
        cfg, system, params = self.config, self.system, self.params
        out = {"time": state.step * cfg.time.dt, "temperature": temperature(state.u_hat, self.grid, cfg.fluid.rho)}
        membrane, solutes = system.split(state.X)
        parts = system.energy_parts(state.X, params, state.step * cfg.time.dt)
        out.update(parts)
        if system.n_membrane:
            volume = membrane_volume(membrane, params.mesh)
            out["volume"] = volume
            out["radius"] = effective_radius(volume)
            p = pressure_field(self.setup, self.model, state)
            out["pressure_jump"] = pressure_jump(p, centroid(membrane), self.grid, cfg.c)
        if cfg.confinement.kind == "sphere":
            out["wall_pressure"] = wall_pressure(solutes, params.well_center, params.well_radius, params.well_strength, cfg.c)
        out["positions"] = state.X
        return out

    def modal_temperature(self, state: State):
        """ρL³|û_k|²/(d_k k_B) of (4.7), summed over records for the time average."""
        return modal_temperature(state.u_hat, self.grid, self.config.fluid.rho)

    def status(self, state: State):
        return system_status(self.system, self.params, state, escape_margin=2 * self.config.c)


def build(config: RunConfig) -> Simulation:
    """The grid, step, energies, parameters and initial positions of a config."""
    cfg = config
    grid = Grid(cfg.grid.N, cfg.grid.L)
    c, kT = cfg.c, cfg.kT
    center = np.full(3, cfg.grid.L / 2)
    rng = np.random.default_rng(cfg.seed)
    membrane, faces, mesh, reference = np.zeros((0, 3)), None, None, None
    if cfg.membrane.enabled:
        V, mesh = icosphere(cfg.membrane.subdivisions)
        membrane = center + cfg.membrane.radius * V
        faces = mesh.faces
        reference = reference_geometry(jnp.asarray(membrane), mesh)
    n_p = cfg.solutes.count
    solutes = read_positions(cfg)
    if solutes is None:
        if cfg.confinement.kind == "none":
            solutes = rng.uniform(0, cfg.grid.L, size=(n_p, 3))
        else:
            free = cfg.confining_radius() - 2 * c
            u = rng.normal(size=(n_p, 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            solutes = center + u * free * rng.uniform(size=(n_p, 1)) ** (1 / 3)
    if cfg.solutes.dimers:  # the two particles of a dimer start together (Fig. 7)
        solutes[1::2] = solutes[0::2]
    kind = cfg.confinement.kind
    cells = make_cell_grid(membrane, c, cfg.grid.L) if kind == "membrane" else None
    system = System(n_membrane=len(membrane), n_solutes=n_p, kernel_width=c, L=cfg.grid.L, confinement=kind, cells=cells)
    pairs = np.arange(n_p).reshape(-1, 2) if cfg.solutes.dimers else np.zeros((0, 2), dtype=int)
    params = SystemParams(
        mesh=mesh, reference=reference, kappa_b=cfg.membrane.kappa_b, sigma=cfg.membrane.sigma,
        kappa_s=cfg.membrane.kappa_s,
        wall_strength=wall_strength_for_barrier(membrane, center, cfg.solutes.barrier_kT * kT, c, cfg.grid.L) if kind == "membrane" else 0.0,
        spring_pairs=jnp.asarray(pairs, dtype=jnp.int32), spring_k=cfg.solutes.spring_k,
        cut_time=cfg.solutes.cut_time if cfg.solutes.cut_time is not None else np.inf,
        well_center=jnp.asarray(center), well_radius=cfg.confinement.radius,
        well_strength=float(well_strength_for_barrier(cfg.solutes.barrier_kT * kT, c)) if kind == "sphere" else 0.0,
    )
    gamma_solute = 6 * np.pi * cfg.fluid.mu * cfg.solutes.stokes_radius
    mobility = np.concatenate([np.full(len(membrane), 1 / cfg.membrane.gamma), np.full(n_p, 1 / gamma_solute)])
    has_forces = len(membrane) > 0 or kind != "none" or cfg.solutes.dimers
    setup = Setup(grid=grid, dt=cfg.time.dt, kT=kT, kernel_width=c, thermal=cfg.fluid.thermal,
                  force=system if has_forces else None,
                  slip=cfg.membrane.slip if cfg.membrane.enabled else "isotropic")
    coeffs = fluid_coefficients(grid, cfg.fluid.rho, cfg.fluid.mu, kT if cfg.fluid.thermal else 0.0, cfg.time.dt)
    model = Model(coeffs, jnp.asarray(mobility), params)
    key, key_initial = jax.random.split(jax.random.key(cfg.seed))
    return Simulation(cfg, grid, setup, model, system, params, key, key_initial,
                      np.concatenate([membrane, solutes]), faces)


class _Interrupt:
    """SIGINT sets a flag; the run stops after the block in progress (its checkpoint is written)."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, *_):
        self.requested = True
        print("interrupt: finishing the current block and writing a checkpoint", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self.previous)


def _split_positions(sim: Simulation, positions):
    out = {}
    n_v = sim.system.n_membrane
    if n_v:
        out["membrane"] = positions[:, :n_v]
    if sim.system.n_solutes:
        out["solutes"] = positions[:, n_v:]
    return out


def start(config: RunConfig, folder: Path, quiet: bool = False) -> int:
    """A new run in ``folder``: resolved config, step-0 record, then :func:`advance`."""
    sim = build(config)
    folder.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(folder / io.CONFIG, lambda f: f.write(to_toml(config).encode()))
    io.create_trajectory(folder, sim.faces)
    state = sim.initial_state()
    first = jax.tree_util.tree_map(lambda v: np.asarray(v)[None], jax.jit(sim.observe)(state))
    first["step"] = np.zeros(1, dtype=np.int64)
    positions = first.pop("positions")
    io.append_block(folder, first, {"time": first["time"], **_split_positions(sim, positions)})
    modal_sum = np.asarray(jax.jit(sim.modal_temperature)(state))
    io.save_checkpoint(folder, state, 1, 1, modal_sum)
    return advance(sim, folder, state, 1, 1, modal_sum, config.time.steps, quiet)


def resume(config: RunConfig, folder: Path, quiet: bool = False) -> int:
    """Continue the run in ``folder`` from its checkpoint to ``config.time.steps``."""
    sim = build(config)
    ck = io.load_checkpoint(folder)
    io.truncate_trajectory(folder, int(ck["n_records"]), int(ck["n_snapshots"]))
    state = State(jnp.asarray(ck["u_hat"]), jnp.asarray(ck["X"]), jnp.asarray(ck["step"]))
    return advance(sim, folder, state, int(ck["n_records"]), int(ck["n_snapshots"]), ck["modal_sum"],
                   config.time.steps, quiet)


def advance(sim: Simulation, folder: Path, state: State, n_records: int, n_snapshots: int, modal_sum,
            target_step: int, quiet: bool) -> int:
    """Run checkpointed blocks until ``target_step``; returns an exit code. ``modal_sum`` is the sum
    of the modal temperatures over the ``n_records`` records so far (kept in the checkpoint)."""
    cfg = sim.config
    every, block = cfg.output.every, cfg.output.checkpoint_every
    show = not quiet and sys.stderr.isatty()
    begin, t0 = int(state.step), time.perf_counter()
    with _Interrupt() as interrupt:
        while int(state.step) < target_step:
            steps = min(block, target_step - int(state.step))
            n = steps // every
            if n == 0:  # fewer than `every` steps left: nothing would be recorded
                break
            try:
                state, records, modal = run_blocks(sim.setup, sim.model, state, sim.key, n, every, sim.observe,
                                                   records_per_block=n, status=sim.status, quiet=True,
                                                   record_after=True, accumulate=sim.modal_temperature)
                modal_sum = modal_sum + modal
            except DivergenceError as error:
                _write_block(sim, folder, error.records, n_records, n_snapshots)
                io.atomic_write_bytes(folder / "last_good.npz", lambda f: np.savez(
                    f, u_hat=np.asarray(error.last_good.u_hat), X=np.asarray(error.last_good.X), step=np.asarray(error.last_good.step)))
                print(f"sibm: run stopped: {error}; kept last_good.npz and the last checkpoint", file=sys.stderr)
                finish(sim, folder, None)
                return EXIT_DIVERGED
            n_records, n_snapshots = _write_block(sim, folder, records, n_records, n_snapshots)
            io.save_checkpoint(folder, state, n_records, n_snapshots, modal_sum)
            if show:
                done = int(state.step) - begin
                rate = done / (time.perf_counter() - t0)
                key_name = next((k for k in ("radius", "wall_pressure", "temperature") if k in records), None)
                print(f"step {int(state.step)}/{target_step}  {rate:.1f} steps/s  ETA {(target_step - int(state.step)) / rate:.0f} s  "
                      f"{key_name} = {float(records[key_name][-1]):.6g}", file=sys.stderr, flush=True)
            if interrupt.requested:
                finish(sim, folder, modal_sum / n_records)
                print(f"sibm: interrupted at step {int(state.step)}; resume with `sibm resume {folder}`", file=sys.stderr)
                return EXIT_INTERRUPTED
    finish(sim, folder, modal_sum / n_records)
    return EXIT_OK


def _write_block(sim: Simulation, folder: Path, records: dict, n_records: int, n_snapshots: int):
    series = {k: v for k, v in records.items() if k not in ("status", "positions")}
    snap = (series["step"] % sim.config.output.snapshot_every) == 0
    snapshots = {"time": series["time"][snap], **_split_positions(sim, records["positions"][snap])}
    io.append_block(folder, series, snapshots)
    return n_records + len(series["time"]), n_snapshots + int(snap.sum())


def finish(sim: Simulation, folder: Path, modal_mean):
    """summary.json, the XDMF file and the time-averaged modal temperatures (4.7) of the records."""
    if modal_mean is not None:
        io.write_modal_temperature(folder, modal_mean, unique_mode_mask(sim.grid), in_K(sim.grid))
    series, _, _ = io.read_trajectory(folder)
    io.write_summary(folder, series, sim.config.output.equilibration, {})
    io.write_xdmf(folder)
