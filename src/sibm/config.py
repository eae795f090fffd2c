"""Run configuration: a pydantic schema read from TOML, with the keys of DESIGN.md and the paper's
units (nm, ns, amu, K). Every default is written out into the run folder's resolved ``config.toml``.

Validation happens before anything runs; a problem raises :class:`ConfigError` with one line naming
the key, the value and what is allowed.
"""

import math
import tomllib
from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sibm import units


class ConfigError(ValueError):
    """Bad input: the message names the key, the value and what is allowed."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class GridConfig(_Section):
    N: int = Field(units.GRID_POINTS, description="grid points per direction (even, ≥ 8); (3.17)")
    L: float = Field(units.BOX_LENGTH, gt=0, description="box length, nm; Table 2")


class TimeConfig(_Section):
    dt: float = Field(units.TIME_STEP, gt=0, description="time step Δt, ns; (3.52)")
    steps: int = Field(2000, ge=1, description="number of time steps")


class FluidConfig(_Section):
    T: float = Field(units.TEMPERATURE, gt=0, description="temperature, K; (2.25)–(2.26)")
    rho: float = Field(units.DENSITY, gt=0, description="density ρ, amu nm⁻³; (2.1)")
    mu: float = Field(units.VISCOSITY, gt=0, description="dynamic viscosity μ, amu ns⁻¹ nm⁻¹; (2.1)")
    thermal: bool = Field(True, description="thermal fluctuations on (fluid noise, Lagrangian noise, drift (3.32))")
    start: Literal["equilibrium", "rest"] = Field("equilibrium", description="initial fluid velocity")
    kernel_width: Optional[float] = Field(None, gt=0, description="c of δ_c (3.6), nm; default h")


class MembraneConfig(_Section):
    enabled: bool = Field(False, description="an icosphere vesicle is present")
    subdivisions: int = Field(3, ge=0, le=6, description="icosphere level: 12·4^k… 642 vertices at 3")
    radius: float = Field(100.0, gt=0, description="initial radius, nm")
    sigma: float = Field(units.SURFACE_TENSION, ge=0, description="surface tension σ, amu ns⁻²; (2.5)")
    kappa_b: float = Field(units.BENDING_MODULUS, ge=0, description="bending modulus κ_b, amu nm² ns⁻²; (2.4)")
    kappa_s: float = Field(units.SHEAR_MODULUS, ge=0, description="shear modulus κ_s, amu ns⁻²; (2.9)")
    gamma: float = Field(5e6, gt=0, description="slip drag per vertex γ, amu ns⁻¹; (2.18), sets the permeability")
    slip: Literal["isotropic", "normal"] = Field("isotropic", description="Υ⁻¹ = γ⁻¹I or γ⁻¹nnᵀ; §2")


class SolutesConfig(_Section):
    count: int = Field(0, ge=0, description="number of solute particles N_p")
    stokes_radius: float = Field(1.0, gt=0, description="Stokes radius r, nm; γ = 6πμr (2.28)")
    barrier_kT: float = Field(15.0, gt=0, description="confinement barrier from R − c to R, in k_BT; Fig. 1")
    dimers: bool = Field(False, description="pair solutes (0,1), (2,3), … into dimers (3.12)")
    spring_k: float = Field(0.0, ge=0, description="dimer stiffness K, amu ns⁻²; (3.12)")
    cut_time: Optional[float] = Field(None, ge=0, description="time at which all springs are cut, ns; §4.4")
    positions: Optional[str] = Field(None, description="file of initial positions (N_p × 3, .npy or text), nm")


class ConfinementConfig(_Section):
    kind: Literal["none", "sphere", "membrane"] = Field("none", description="how solutes are confined")
    radius: float = Field(125.0, gt=0, description="radius R of the spherical well (4.8), nm")


class OutputConfig(_Section):
    every: int = Field(1, ge=1, description="steps between time-series records")
    snapshot_every: int = Field(100, ge=1, description="steps between position snapshots")
    checkpoint_every: int = Field(1000, ge=1, description="steps between checkpoints")
    equilibration: float = Field(0.0, ge=0, description="ns excluded from the averages in summary.json")


class RunConfig(_Section):
    seed: int = Field(0, description="random seed; replicas use split keys")
    grid: GridConfig = GridConfig()
    time: TimeConfig = TimeConfig()
    fluid: FluidConfig = FluidConfig()
    membrane: MembraneConfig = MembraneConfig()
    solutes: SolutesConfig = SolutesConfig()
    confinement: ConfinementConfig = ConfinementConfig()
    output: OutputConfig = OutputConfig()

    @property
    def h(self) -> float:
        return self.grid.L / self.grid.N

    @property
    def c(self) -> float:
        return self.fluid.kernel_width or self.h

    @property
    def kT(self) -> float:
        return units.BOLTZMANN * self.fluid.T

    @model_validator(mode="after")
    def _consistent(self):
        N, L = self.grid.N, self.grid.L
        if N < 8 or N % 2:
            raise ValueError(f"grid.N = {N}: must be an even integer ≥ 8 (the method needs the modes k = N/2 of (3.48))")
        if 4 * self.c > L / 2:
            raise ValueError(f"fluid.kernel_width = {self.c:g}: the kernel support 4c must be below L/2 = {L / 2:g} nm")
        out = self.output
        for key in ("snapshot_every", "checkpoint_every"):
            if getattr(out, key) % out.every:
                raise ValueError(f"output.{key} = {getattr(out, key)}: must be a multiple of output.every = {out.every}")
        kind = self.confinement.kind
        if kind == "membrane" and not self.membrane.enabled:
            raise ValueError("confinement.kind = 'membrane': needs membrane.enabled = true")
        if kind != "none" and self.solutes.count == 0:
            raise ValueError(f"confinement.kind = {kind!r}: needs solutes.count ≥ 1")
        if self.solutes.dimers and self.solutes.count % 2:
            raise ValueError(f"solutes.count = {self.solutes.count}: dimers need an even number of solutes")
        if self.membrane.enabled:
            r = self.membrane.radius + 2 * self.c
            if 2 * r >= L:
                raise ValueError(f"membrane.radius = {self.membrane.radius:g}: the vesicle and its 2c shell "
                                 f"(diameter {2 * r:g} nm) must fit in the box L = {L:g} nm")
        if kind == "sphere" and 2 * (self.confinement.radius + 2 * self.c) >= L:
            raise ValueError(f"confinement.radius = {self.confinement.radius:g}: the well and its 2c shell must fit in L = {L:g} nm")
        free = self.confining_radius() - 2 * self.c if kind != "none" else None
        if free is not None:
            if free <= 0:
                raise ValueError(f"confinement radius {self.confining_radius():g} nm leaves no room inside the 2c = {2 * self.c:g} nm shell")
            packed = self.solutes.count * self.solutes.stokes_radius**3 / free**3
            if packed > 0.64:
                raise ValueError(f"solutes.count = {self.solutes.count}: {self.solutes.count} spheres of radius "
                                 f"{self.solutes.stokes_radius:g} nm do not fit (random close packing 0.64) in the "
                                 f"free ball of radius {free:.4g} nm")
        return self

    def confining_radius(self) -> float:
        return self.membrane.radius if self.confinement.kind == "membrane" else self.confinement.radius


def _format_error(error: ValidationError) -> str:
    first = error.errors()[0]
    message = first["msg"].removeprefix("Value error, ")
    if not first["loc"]:  # a check across keys: its message names them
        return message
    key = ".".join(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        return f"{key}: unknown key (value {first.get('input')!r})"
    return f"{key} = {first.get('input')!r}: {message}"


def parse_config(data: dict) -> RunConfig:
    """Validate a dict (as read from TOML)."""
    try:
        return RunConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_format_error(error)) from None


def apply_overrides(data: dict, overrides) -> dict:
    """Apply ``section.key=value`` strings; values are parsed as TOML (strings may be bare)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for item in overrides or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        path, raw = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        *sections, key = path.strip().split(".")
        target = data
        for s in sections:
            target = target.setdefault(s, {})
            if not isinstance(target, dict):
                raise ConfigError(f"--set {item!r}: {s} is not a section")
        target[key] = value
    return data


def load_config(path, overrides=()) -> RunConfig:
    """Read, override and validate a TOML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"config file {str(path)!r}: cannot be read ({error.strerror or error})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"config file {str(path)!r}: not valid TOML ({error})") from None
    config = parse_config(apply_overrides(data, overrides))
    if config.solutes.positions is not None:
        p = Path(config.solutes.positions)
        if not p.is_absolute():
            config.solutes.positions = str((path.parent / p).resolve())
    return config


def read_positions(config: RunConfig) -> Optional[np.ndarray]:
    """The initial solute positions from ``solutes.positions``, validated (shape, inside the box)."""
    name = config.solutes.positions
    if name is None:
        return None
    try:
        X = np.load(name) if name.endswith(".npy") else np.loadtxt(name, ndmin=2)
    except (OSError, ValueError) as error:
        raise ConfigError(f"solutes.positions = {name!r}: cannot be read ({error})") from None
    if X.shape != (config.solutes.count, 3):
        raise ConfigError(f"solutes.positions = {name!r}: shape {X.shape}, expected ({config.solutes.count}, 3) = solutes.count × 3")
    outside = ~np.all((X >= 0) & (X < config.grid.L), axis=1)
    if outside.any():
        k = int(np.argmax(outside))
        raise ConfigError(f"solutes.positions: solute {k} at {X[k].tolist()} is outside the box [0, {config.grid.L:g})³")
    return X


def to_toml(config: RunConfig) -> str:
    """The fully resolved configuration as TOML (every default written out)."""
    data = config.model_dump()
    data["fluid"]["kernel_width"] = config.c
    lines = [f"seed = {_toml_value(data.pop('seed'))}"]
    for section, values in data.items():
        lines.append(f"\n[{section}]")
        for key, value in values.items():
            if value is None:
                lines.append(f"# {key} = (not set)")
            else:
                lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return str(v)
