"""From a :class:`sibm.config.RunConfig` to the objects of a run: the fluid, the immersed system
(its energy terms from :data:`sibm.terms.TERMS`, its slip mobility), the step, the initial
positions, the observers of the time series and the run guard. ``sibm run``, ``check``, ``plot``
and ``theory`` all read the physics from here, so nothing is derived twice.
"""

import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm import io
from sibm.config import DEFAULT_VERTEX_DRAG, ConfigError, RunConfig, load_config, parse_config, read_positions
from sibm.energy import ImmersedSystem, Term
from sibm.fluid import equilibrium_velocity
from sibm.grid import Grid
from sibm.integrator import Fluid, State, make_stepper
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere, total_area, vertex_areas
from sibm.observables import (
    centroid,
    membrane_volume,
    modal_temperature,
    number_density,
    pressure_field,
    pressure_jump,
    temperature,
    wall_pressure,
)
from sibm.run import (
    ball_escape_guard,
    cell_overflow_guard,
    finite_guard,
    guard_status,
    inverted_triangle_guard,
    membrane_escape_guard,
    solver_guard,
)
from sibm.solutes import make_cell_grid, neighbour_rule
from sibm.terms import TERMS, Context
from sibm.theory import sphere_radius


class Observer(NamedTuple):
    """A time series: ``name`` and ``value(stepper, state) -> scalar`` (on the device)."""

    name: str
    value: Callable


@dataclass
class Simulation:
    """Everything a run needs, built from a config (see :func:`build`)."""

    config: RunConfig
    fluid: Fluid
    system: ImmersedSystem
    stepper: object  # the step of time.scheme at time.dt (sibm.integrator.make_stepper)
    key: jax.Array  # steps use fold_in(key, n)
    key_initial: jax.Array  # the initial fluid velocity
    X0: np.ndarray
    observers: tuple  # of Observer
    guards: tuple  # of sibm.run.Guard

    def initial_state(self) -> State:
        """The state at step 0: the positions X0, or those of ``run.start_from``
        (:func:`start_positions`); the fluid at rest or drawn from its equilibrium (``fluid.start``)."""
        u0 = None
        if self.config.fluid.start == "equilibrium" and self.config.fluid.thermal:
            u0 = equilibrium_velocity(self.stepper.coefficients, self.key_initial, self.fluid.grid,
                                      self.fluid.rho, self.fluid.kT)
        X = self.X0 if self.config.run.start_from is None else start_positions(self.config)
        return self.stepper.init(X, u0)

    @property
    def faces(self):
        return None if self.system.mesh is None else np.asarray(self.system.mesh.faces)

    def observe(self, stepper, state: State) -> dict:
        """The time series of this run (those that do not apply are absent, not zero) and the positions."""
        out = {o.name: o.value(stepper, state) for o in self.observers}
        out["positions"] = state.X
        return out

    @property
    def accumulate(self) -> Optional[Callable]:
        """What the run sums over its records: the modal temperatures ρL³|û_k|²/(d_k k_B) of (4.7),
        for their time average; None for Monte Carlo (no fluid)."""
        return None if self.config.time.scheme == "mc" else self._modal_temperature

    def _modal_temperature(self, stepper, state: State):
        return modal_temperature(state.u_hat, self.fluid.grid, self.fluid.rho)

    @cached_property
    def status(self) -> Callable:
        """``status(stepper, state)``: 0 when the state passes every guard, else 1 + the index of
        the first that fails (:func:`sibm.run.guard_status`)."""
        return guard_status(self.guards)

    @property
    def messages(self) -> tuple:
        """What each non-zero status of :meth:`status` means."""
        return tuple(g.message for g in self.guards)


def build(config: RunConfig) -> Simulation:
    """The fluid, system, step, initial positions, observers and guards of a config."""
    cfg = config
    grid = Grid(cfg.grid.N, cfg.grid.L)
    c = cfg.c
    center = np.full(3, cfg.grid.L / 2)
    membrane, mesh, reference = np.zeros((0, 3)), None, None
    if cfg.membrane.enabled:
        V, mesh = icosphere(cfg.membrane.subdivisions)
        membrane = center + cfg.membrane.radius * V
        reference = reference_geometry(jnp.asarray(membrane), mesh)
    solutes = _initial_solutes(cfg, center)
    cells = listing = None
    if cfg.confinement.kind == "membrane":
        area_per_vertex = float(total_area(jnp.asarray(membrane), mesh)) / len(membrane)
        cells = make_cell_grid(membrane, c, cfg.grid.L, area_per_vertex=area_per_vertex)
        listing = neighbour_rule(len(membrane), len(solutes), area_per_vertex, c)
    context = Context(cfg, membrane, mesh, reference, center, cells, listing)
    terms = []
    for spec in TERMS:
        params = spec.params(context)
        if params is not None:
            terms.append(Term(spec.name, spec.energy, jax.tree_util.tree_map(jnp.asarray, params)))
    mobility = np.concatenate([_vertex_mobility(cfg, membrane, mesh),
                               np.full(len(solutes), 1 / (6 * np.pi * cfg.fluid.mu * cfg.solutes.stokes_radius))])
    system = ImmersedSystem(len(membrane), len(solutes), cfg.membrane.slip if cfg.membrane.enabled else "isotropic",
                            tuple(terms), jnp.asarray(mobility), mesh)
    fluid = Fluid(grid, cfg.fluid.rho, cfg.fluid.mu, cfg.kT, c, cfg.fluid.thermal)
    X0 = np.concatenate([membrane, solutes])
    guards = _guards(cfg, system, center, cells)
    options = {}
    if cfg.time.scheme == "explicit":
        options = dict(slip_noise=cfg.time.slip_noise)
    if cfg.time.scheme == "mc":
        options = dict(step_size=cfg.mc.step_size, leapfrog_steps=cfg.mc.leapfrog_steps, jitter=cfg.mc.jitter,
                       solute_step_size=cfg.mc.solute_step_size, dilation_step=cfg.mc.dilation_step, X=X0,
                       restriction=tuple(guard.failed for guard in guards))
    if cfg.time.scheme == "multirate":
        options = dict(slip_substeps=cfg.multirate.slip_substeps, X=X0, fluid_solve=cfg.solves,
                       tolerance=cfg.implicit.tolerance, max_iterations=cfg.implicit.max_iterations,
                       fluid_corrections=cfg.multirate.fluid_corrections,
                       midpoint_interpolation=cfg.multirate.midpoint_interpolation,
                       slip_metropolis=cfg.metropolis_slip, slip_test=cfg.multirate.slip_test)
    if cfg.time.scheme == "implicit":
        options = dict(tolerance=cfg.implicit.tolerance, max_iterations=cfg.implicit.max_iterations,
                       slip_substeps=cfg.implicit.slip_substeps, divergence_correction=cfg.implicit.divergence_correction,
                       X=X0)
    stepper = make_stepper(fluid, system, cfg.time.dt, cfg.time.scheme, **options)
    key, key_initial = jax.random.split(_replica_key(cfg))
    return Simulation(cfg, fluid, system, stepper, key, key_initial, X0, _observers(cfg, system), guards)


STEP_DEFAULT_KEYS = {"multirate": ("slip_substeps", "fluid_solve", "midpoint_interpolation", "slip_metropolis"),
                     "implicit": ("slip_substeps",),
                     "mc": ("step_size", "solute_step_size", "dilation_step")}
"""Per ``time.scheme``, the keys of its config section whose defaults the step derives from the
initial positions (an eigenvalue of the Hessian, the mesh's edge lengths): :func:`with_step_defaults`.
A folder written before multirate.fluid_solve (or multirate.midpoint_interpolation, or
multirate.slip_metropolis) was recorded resumes with the fluid part (or the interpolation, or the
substeps) it started with (``sibm.runfolder``)."""


def with_step_defaults(config: RunConfig, stepper) -> RunConfig:
    """``config`` with the keys of :data:`STEP_DEFAULT_KEYS` it leaves unset written in as ``stepper``
    took them. A run's config.toml holds them, so that its resume takes the very step it started
    with, also under a later sibm whose rule for the default differs."""
    section = config.time.scheme
    data = config.model_dump()
    for key in STEP_DEFAULT_KEYS.get(section, ()):
        if data[section][key] is None:
            data[section][key] = getattr(stepper, key)
    try:
        return parse_config(data)
    except ConfigError as error:
        raise ConfigError(f"a default the step derived from the initial positions is out of range: {error}") from None


START_KEYS = ("grid.L", "membrane.enabled", "membrane.subdivisions", "solutes.count")
"""The keys a ``run.start_from`` folder must share with the run it starts: they fix which point is
which (mesh vertices, then solutes) and the periodic box its positions live in."""


def start_positions(cfg: RunConfig) -> np.ndarray:
    """The positions of ``run.start_from``: a run folder's newest checkpoint generation that passes
    its checksum, or a state file (``sibm export-state``, :func:`sibm.io.save_state`), after checking
    that the run which wrote them agrees with ``cfg`` on :data:`START_KEYS`. Only the positions are
    taken: in the Gibbs distribution of the SIBM the fluid velocity is independent of them, so a
    fluid drawn from its equilibrium completes an equilibrium start (a Monte Carlo state, for
    instance)."""
    path = Path(cfg.run.start_from)
    where = f"run.start_from = {str(path)!r}"
    try:
        if path.is_file():
            arrays = io.load_state(path)
            try:
                source = parse_config(tomllib.loads(str(arrays["config"])))
            except (tomllib.TOMLDecodeError, ConfigError) as error:
                raise ConfigError(f"{where}: the config it holds does not load: {error}") from None
        elif (path / io.CONFIG).is_file():
            source, arrays = load_config(path / io.CONFIG), None
        else:
            raise ConfigError(f"{where}: neither a state file nor a run folder (no {io.CONFIG})")
    except io.FolderError as error:
        raise ConfigError(f"run.start_from: {error}") from None  # the error names the file
    if source.run.replicas > 1:
        raise ConfigError(f"{where}: a batch of {source.run.replicas} replicas; name one of its replica folders")
    for name in START_KEYS:
        section, key = name.split(".")
        if section == "membrane" and not (cfg.membrane.enabled or source.membrane.enabled):
            continue
        ours, theirs = getattr(getattr(cfg, section), key), getattr(getattr(source, section), key)
        if ours != theirs:
            raise ConfigError(f"{where}: its {name} = {theirs!r} differs from this run's {ours!r}")
    if arrays is None:
        try:
            arrays = io.load_checkpoint(path)
        except io.FolderError as error:
            raise ConfigError(f"run.start_from: {error}") from None  # the error names the folder
    if (source.seed, source.run.replica_index, source.time.scheme) == (cfg.seed, cfg.run.replica_index, cfg.time.scheme):
        raise ConfigError(f"{where}: its run has this run's seed ({cfg.seed}) and scheme, so its noise from step 0 "
                          "would drive this run again (a continuation would repeat it, not extend it); set another seed")
    return arrays["X"]


def _replica_key(cfg: RunConfig):
    """key(seed), or fold_in(key(seed), run.replica_index) for a replica of a batch."""
    key = jax.random.key(cfg.seed)
    return key if cfg.run.replica_index is None else jax.random.fold_in(key, cfg.run.replica_index)


def _vertex_mobility(cfg: RunConfig, membrane, mesh):
    """1/γ_k of the membrane vertices (2.18): 1/``membrane.gamma`` each, or, with a permeability P,
    P/A_k with A_k the vertex's (barycentric) area in the reference configuration."""
    if cfg.membrane.permeability is not None and len(membrane):
        return cfg.membrane.permeability / np.asarray(vertex_areas(jnp.asarray(membrane), mesh))
    return np.full(len(membrane), 1 / (cfg.membrane.gamma or DEFAULT_VERTEX_DRAG))


def _initial_solutes(cfg: RunConfig, center):
    """``solutes.positions``, or uniform in the box (no confinement) or in the free ball inside
    the confinement's 2c shell; the two particles of a dimer start together (Fig. 7)."""
    rng = np.random.default_rng(cfg.seed if cfg.run.replica_index is None else [cfg.seed, cfg.run.replica_index])
    n_p = cfg.solutes.count
    solutes = read_positions(cfg)
    if solutes is None:
        if cfg.confinement.kind == "none":
            solutes = rng.uniform(0, cfg.grid.L, size=(n_p, 3))
        else:
            free = cfg.confining_radius() - 2 * cfg.c
            u = rng.normal(size=(n_p, 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            solutes = center + u * free * rng.uniform(size=(n_p, 1)) ** (1 / 3)
    if cfg.solutes.dimers:
        solutes[1::2] = solutes[0::2]
    return solutes


def _observers(cfg: RunConfig, system: ImmersedSystem) -> tuple:
    """The time series (docs/output.md) that apply to this config, in the order they are written.
    The one place to touch for a new observable."""
    grid, rho, dt, c = Grid(cfg.grid.N, cfg.grid.L), cfg.fluid.rho, cfg.time.dt, cfg.c
    out = [Observer("time", lambda st, s: s.step * dt)]
    if cfg.time.scheme != "mc":  # Monte Carlo samples no fluid
        out.append(Observer("temperature", lambda st, s: temperature(s.u_hat, grid, rho)))
    out += [Observer(f"energy_{term.name}", _term_energy(i, dt)) for i, term in enumerate(system.terms)]
    if system.n_membrane:
        volume = lambda st, s: membrane_volume(st.system.split(s.X).membrane, st.system.mesh)  # noqa: E731
        out += [Observer("volume", volume),
                Observer("radius", lambda st, s: sphere_radius(volume(st, s))),
                Observer("pressure_jump", lambda st, s: pressure_jump(
                    pressure_field(st, s), centroid(st.system.split(s.X).membrane), grid, c))]
        if system.n_solutes:
            out.append(Observer("solute_density", lambda st, s: number_density(
                st.system.split(s.X).solutes, centroid(st.system.split(s.X).membrane), cfg.grid.L, c)))
    if cfg.solves:
        out += [Observer("solver_iterations", lambda st, s: s.solver.iterations),
                Observer("solver_residual", lambda st, s: s.solver.residual)]
    if cfg.metropolis_slip:
        out.append(Observer("slip_acceptance", lambda st, s: s.slip_acceptance))
    if cfg.confinement.kind == "sphere":  # the interaction term is the well (4.8)
        def wall(st, s):
            p = st.system.term("interaction").params
            return wall_pressure(st.system.split(s.X).solutes, p["center"], p["radius"], p["strength"], p["c"])

        out.append(Observer("wall_pressure", wall))
    return tuple(out)


def _term_energy(index: int, dt: float):
    def value(stepper, state):
        system = stepper.system
        return system.terms[index](system.split(state.X), state.step * dt)

    return value


def _guards(cfg: RunConfig, system: ImmersedSystem, center, cells) -> tuple:
    """The divergence checks of this config, evaluated at every record. The one place to touch
    for a new check."""
    guards = [finite_guard()]
    if cfg.confinement.kind == "sphere":
        guards.append(ball_escape_guard(center, cfg.confinement.radius + 2 * cfg.c))
    if cfg.confinement.kind == "membrane":
        guards.append(membrane_escape_guard())
    if system.n_membrane:
        guards.append(inverted_triangle_guard())
    if cells is not None:
        guards.append(cell_overflow_guard(cells))
    if cfg.solves:
        guards.append(solver_guard(cfg.implicit.tolerance, cfg.implicit.max_iterations))
    return tuple(guards)
