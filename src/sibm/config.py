"""Run configuration: a pydantic schema read from TOML, with the paper's symbols as keys and its
units (nm, ns, amu, K); docs/parameters.md is generated from the Field descriptions. Every
default is written out into the run folder's resolved ``config.toml``.

Validation happens before anything runs; a problem raises :class:`ConfigError` with one line naming
the key, the value and what is allowed.
"""

import math
import os
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sibm import units


class ConfigError(ValueError):
    """Bad input: the message names the key, the value and what is allowed."""


# TOML is typed: strict mode refuses a string or a bool for a number (an integer is still accepted for a
# float and stored as a float). Infinities and NaN are refused everywhere.
class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, strict=True, allow_inf_nan=False)


Int64 = Annotated[int, Field(lt=2**63)]  # TOML integers are 64-bit; tomllib reads any size

# Memory of a run: the fluid state is 3 complex128 arrays of N × N × (N/2 + 1), about 24 N³ bytes; the
# step's FFTs, noise and temporaries take several times that. 40 N³ float64 words (320 N³ bytes, 5 GiB
# at N = 256) is a generous estimate.
MEMORY_WORDS_PER_POINT = 40


DEFAULT_VERTEX_DRAG = 5e6
"""membrane.gamma when neither it nor membrane.permeability is given, amu ns⁻¹."""


class GridConfig(_Section):
    N: Int64 = Field(units.GRID_POINTS, description="grid points per direction (even, ≥ 8; the run's memory, "
                     f"estimated as {MEMORY_WORDS_PER_POINT} N³ × 8 bytes, must fit in the machine's); (3.17)")
    L: float = Field(units.BOX_LENGTH, gt=0, description="box length, nm; Table 2")


class TimeConfig(_Section):
    dt: float = Field(units.TIME_STEP, gt=0, description="time step Δt, ns; (3.52)")
    steps: Int64 = Field(2000, ge=1, description="number of time steps, a multiple of output.every")
    scheme: Literal["explicit", "multirate", "implicit", "mc"] = Field(
        "explicit", description="'explicit': the SIBM step (3.55)–(3.62) (docs/coupling.md); 'multirate': the fluid "
        "step over Δt with the slip in explicit substeps, for stiff membranes (docs/multirate.md); 'implicit': the "
        "step with the midpoint forces of the linearized energy, experimental (docs/implicit.md); "
        "'mc': exact Monte Carlo samples of exp(−Ẽ/k_BT), no fluid, one HMC move and, with a membrane, one dilation move per step (docs/mc.md)")
    slip_noise: Literal["independent", "averaged"] = Field(
        "independent", description="the Lagrangian noise 𝒩 of (3.62) in the explicit step: 'independent', a fresh draw "
        "each step (the paper); 'averaged', (𝒩ⁿ + 𝒩ⁿ⁺¹)/2 of consecutive draws (Leimkuhler–Matthews), which samples a "
        "harmonic slip mode exactly at any stable Δt instead of overheating stiff modes by 1/(1 − a/2) (docs/stability.md); "
        "not for 'implicit' ('multirate' always averages its slip substeps' noise); 'mc' has no dynamics and does not use it")


class FluidConfig(_Section):
    T: float = Field(units.TEMPERATURE, gt=0, description="temperature, K; (2.25)–(2.26)")
    rho: float = Field(units.DENSITY, gt=0, description="density ρ, amu nm⁻³; (2.1)")
    mu: float = Field(units.VISCOSITY, gt=0, description="dynamic viscosity μ, amu ns⁻¹ nm⁻¹; (2.1)")
    thermal: bool = Field(True, description="thermal fluctuations on (fluid noise, Lagrangian noise, drift (3.32))")
    start: Literal["equilibrium", "rest"] = Field("equilibrium", description="initial fluid velocity")
    kernel_width: Optional[float] = Field(None, gt=0, description="c of δ_c (3.6), nm; default h")


class MembraneConfig(_Section):
    enabled: bool = Field(False, description="an icosphere vesicle is present")
    subdivisions: Int64 = Field(3, ge=0, le=6, description="icosphere level: 12·4^k… 642 vertices at 3")
    radius: float = Field(100.0, gt=0, description="initial radius, nm")
    sigma: float = Field(units.SURFACE_TENSION, ge=0, description="surface tension σ, amu ns⁻²; (2.5)")
    kappa_b: float = Field(units.BENDING_MODULUS, ge=0, description="bending modulus κ_b, amu nm² ns⁻²; (2.4)")
    kappa_s: float = Field(units.SHEAR_MODULUS, ge=0, description="shear modulus κ_s, amu ns⁻²; (2.9)")
    scale_entropy_correction: bool = Field(True, description="add Ẽ_scale = (3/2)(N_v − 1) k_BT ln(A/A₀), which "
                                           "cancels the mesh's scale entropy so that the equilibrium is (4.19) for "
                                           "any mesh (docs/theory.md); false: the paper's literal model")
    area_exponent: Optional[float] = Field(None, ge=1, description="m of the area power law (2.6), which then "
                                           "replaces the tension energy (2.5) with the same σ; unset: (2.5)")
    gamma: Optional[float] = Field(None, gt=0, description=f"slip drag per vertex γ, amu ns⁻¹; (2.18); default "
                                   f"{DEFAULT_VERTEX_DRAG:g} unless membrane.permeability is set")
    permeability: Optional[float] = Field(None, gt=0, description="permeability P, the slip velocity per unit pressure, "
                                          "nm ns⁻¹ / (amu nm⁻¹ ns⁻²): γ_k = A_k/P with A_k the vertex's reference "
                                          "area, the same physics on any mesh; instead of membrane.gamma")
    slip: Literal["isotropic", "normal"] = Field("isotropic", description="Υ⁻¹ = γ⁻¹I or γ⁻¹nnᵀ; §2")

    def effective_permeability(self, n_vertices: int, radius: float) -> float:
        """The slip velocity per pressure of the vesicle at radius R: γ_k stays what it was on the
        initial sphere (A_k/P, or ``gamma``), so a vertex's share A_v = 4πR²/N_v moves at A_v/γ_k
        per pressure: P (R/R_initial)² with ``permeability`` P, 4πR²/(N_v γ) with ``gamma``. A sphere's
        value: with R the (4.15) radius of an icosphere, the flux per 4πR² is higher by the mesh's
        area over 4πR² and its (R_initial/R₀)², R₀ the initial (4.15) radius: 2.7 % at 162 vertices,
        0.7 % at 642. Consequence: τ_V = R²/(4σP) is R_initial²/(4σP) at any R."""
        if self.permeability is not None:
            return self.permeability * (radius / self.radius) ** 2
        return 4 * math.pi * radius**2 / (n_vertices * (self.gamma or DEFAULT_VERTEX_DRAG))


class SolutesConfig(_Section):
    count: Int64 = Field(0, ge=0, description="number of solute particles N_p")
    stokes_radius: float = Field(1.0, gt=0, description="Stokes radius r, nm; γ = 6πμr (2.28)")
    barrier_kT: float = Field(15.0, gt=0, description="confinement barrier from R − c to R, in k_BT; Fig. 1")
    dimers: bool = Field(False, description="pair solutes (0,1), (2,3), … into dimers (3.12)")
    spring_k: float = Field(0.0, ge=0, description="dimer stiffness K, amu ns⁻²; needs dimers; (3.12)")
    cut_time: Optional[float] = Field(None, ge=0, description="time at which all springs are cut, ns; needs dimers; §4.4")
    positions: Optional[str] = Field(None, description="file of initial positions (N_p × 3, .npy or text), nm")


class ConfinementConfig(_Section):
    kind: Literal["none", "sphere", "membrane"] = Field("none", description="how solutes are confined")
    radius: float = Field(125.0, gt=0, description="radius R of the spherical well (4.8), nm")


class MonteCarloConfig(_Section):
    step_size: Optional[float] = Field(None, gt=0, description="HMC leapfrog step ε, nm; default 0.5 (k_BT/λ_max)^½ "
                                       "with λ_max the largest curvature of Ẽ at the initial positions (docs/mc.md)")
    leapfrog_steps: Int64 = Field(10, ge=1, description="HMC leapfrog steps L per move (1 is MALA)")
    jitter: float = Field(0.2, ge=0, lt=1, description="each move's step is drawn from ε(1 ± jitter), against "
                          "resonances of εL with stiff modes")
    solute_step_size: Optional[float] = Field(None, gt=0, description="HMC leapfrog step of the solutes, nm; "
                                              "default mc.step_size (solutes feel only the soft wall and springs, so "
                                              "they may take larger steps than stiff membrane vertices)")
    dilation_step: Optional[float] = Field(None, ge=0, description="half-width δ of ln λ in the dilation move that "
                                           "scales all points about their centroid after each HMC move; default "
                                           "2/f''^½ for a membrane (f the −log density of ln λ at the initial "
                                           "positions) and 0, no dilation moves, without one (docs/mc.md)")


class ImplicitConfig(_Section):
    tolerance: float = Field(1e-6, gt=0, lt=1, description="relative residual ‖b − Ax‖/‖b‖ the GMRES solves of the "
                             "implicit step (and of multirate.fluid_solve) must reach; a step that does not stops "
                             "the run (docs/implicit.md)")
    max_iterations: Int64 = Field(200, ge=1, le=2000, description="GMRES iterations allowed per solve (each one "
                                  "Hessian–vector product, and one fluid solve in the fluid channel's)")
    slip_substeps: Optional[Int64] = Field(None, ge=1, le=10000, description="slip substeps per step; default: the "
                                           "fewest that keep each point's slip noise per substep √(2k_BTδt/γ) within 3 % "
                                           "of its length scale (the mesh's mean edge, c for solutes), which kept the "
                                           "measured nonlinear bias near or below 2 % (docs/implicit.md); `sibm check` "
                                           "prints the number")
    divergence_correction: bool = Field(False, description="add k_BT δt ∇·M_eff, the drift of the slip substep's "
                                        "configuration-dependent effective mobility (I + ½δtΥ⁻¹H)⁻¹Υ⁻¹, by a random finite "
                                        "difference (two more solves per substep); removes the linearized step's lost "
                                        "entropic push in the slip channel (docs/implicit.md); experimental")


MAX_SLIP_SUBSTEPS = 100_000
"""The most slip substeps per step ``multirate.slip_substeps`` admits."""


class MultirateConfig(_Section):
    slip_substeps: Optional[Int64] = Field(None, ge=2, le=MAX_SLIP_SUBSTEPS, description="slip substeps per step, even; default: "
                                           "the fewest that keep δt μ ≤ 1 (isotropic slip) or ≤ 0.5 (normal slip) for the "
                                           "slip's fastest rate μ at the initial positions; normal slip on a mesh whose mean edge is "
                                           "below the kernel width c takes the isotropic rule; with multirate.slip_metropolis "
                                           "the fewest whose acceptance the δt³ law predicts at 0.9 or above at the initial "
                                           "positions (docs/multirate.md); `sibm check` prints the number and δt μ after a "
                                           "thermal probe")
    fluid_solve: Optional[bool] = Field(None, description="the fluid part of the step with the midpoint force of the "
                                        "linearized energy, solved by GMRES to implicit.tolerance in at most "
                                        "implicit.max_iterations iterations (docs/multirate.md); default: true for "
                                        "membrane.slip = 'normal' (only the fluid moves the stiff in-plane modes) and for "
                                        "a membrane whose mean edge is below the kernel width c (where the explicit fluid "
                                        "part biased the shear energy, docs/stability.md), false otherwise")
    fluid_corrections: Int64 = Field(0, ge=0, le=20, description="simplified Newton corrections of the fluid solve "
                                     "towards the trapezoidal rule ΔX = b + ½ Δt M_f (F(X + ΔX) − F(X)), of which "
                                     "the midpoint solve is the linearization; each costs one GMRES solve to 1e-2; "
                                     "experimental: on the stiff 2562-vertex vesicle two changed the shear energy by "
                                     "−0.5 k_BT, far less than its normal-slip bias (docs/multirate.md); needs "
                                     "multirate.fluid_solve")
    midpoint_interpolation: Optional[bool] = Field(None, description="move the points by the fluid solve's "
                                                   "displacement field Ω* (Γ(X)Ω* = ΔX) interpolated at X + ½ΔX "
                                                   "instead of at X, which adds the interpolation side of the solve's "
                                                   "drift k_BT∇·M_eff that (3.32) leaves out (docs/multirate.md, \"The "
                                                   "interpolation side of the solve's drift\"); default: true where "
                                                   "the fluid part is solved on a membrane whose mean edge is below "
                                                   "the kernel width c (there interpolating at X ran the fluid-alone "
                                                   "bending energy 10 % hot over 2600 ns), false elsewhere (the 162- "
                                                   "and 642-vertex vesicles matched Monte Carlo interpolating at X); "
                                                   "needs multirate.fluid_solve")
    slip_metropolis: Optional[bool] = Field(None, description="each slip substep a Metropolis-adjusted Langevin move of "
                                  "the membrane's colour classes (no two vertices of a class adjacent; the "
                                  "solutes with one of them) in turn, with fresh noise: the slip part alone then "
                                  "keeps the Gibbs law exactly at any substep, and a rejected class stands still "
                                  "(docs/multirate.md, \"Metropolis-adjusted slip substeps\"); the time series "
                                  "slip_acceptance holds each step's accepted fraction, and `sibm check` its mean "
                                  "over the probe; costs one energy gradient per class and substep; the "
                                  "default substeps aim at acceptance 0.9; fewer keep the statics exact and lower "
                                  "the acceptance; default: true for normal slip on a membrane whose mean edge is "
                                  "below the kernel width c with thermal fluctuations (where the unadjusted substeps "
                                  "ran the 2562-vertex shear energy 0.8 % hot, docs/stability.md), false otherwise")
    slip_test: Literal["class", "point"] = Field("class", description="with multirate.slip_metropolis, how the "
                                                 "moves are tested: 'class', one test per colour class; 'point', "
                                                 "classes of vertices no two of which share a face, a bending "
                                                 "vertex term or an edge, each vertex with its own test of its own "
                                                 "elements' energy and the moves kept then tested together for the "
                                                 "terms of no local form (the scale term, Θ), the solutes one class "
                                                 "tested whole: exact too, and far fewer substeps for the same "
                                                 "acceptance (docs/multirate.md, \"The point-by-point test\"); "
                                                 "experimental")


class OutputConfig(_Section):
    every: Int64 = Field(1, ge=1, description="steps between time-series records")
    snapshot_every: Int64 = Field(100, ge=1, description="steps between position snapshots, a multiple of every")
    checkpoint_every: Int64 = Field(1000, ge=1, description="steps between checkpoints, a multiple of every")
    equilibration: float = Field(0.0, ge=0, description="ns excluded from the averages in summary.json; "
                                 "shorter than the run, time.steps × time.dt")


class ReplicaConfig(_Section):
    replicas: Int64 = Field(1, ge=1, le=4096, description="independent copies of the run advanced as one vmapped "
                            "program (`sibm run --replicas K`), one run folder each under the run's folder, plus "
                            "ensemble.json (docs/output.md)")
    replica_index: Optional[Int64] = Field(None, ge=0, description="which copy of a batch this run is (written by sibm "
                                           "in each replica's config.toml): its key is fold_in(key(seed), index) and "
                                           "its initial solutes are drawn with default_rng([seed, index])")
    start_from: Optional[str] = Field(None, description="a run folder whose newest checkpoint's positions (membrane "
                                      "and solutes) are this run's initial positions (`sibm run --from FOLDER`), or a "
                                      "state file of them (`sibm export-state`); the "
                                      "fluid starts as fluid.start says, the step defaults come from the config's "
                                      "geometry; a relative path is taken from the config file's folder (docs/output.md)")


class RunConfig(_Section):
    seed: Int64 = Field(0, ge=0, description="random seed, 0 ≤ seed < 2⁶³ (numpy's default_rng needs ≥ 0, "
                        "jax.random.key a 64-bit integer); replicas use split keys (run.replica_index)")
    grid: GridConfig = GridConfig()
    time: TimeConfig = TimeConfig()
    fluid: FluidConfig = FluidConfig()
    membrane: MembraneConfig = MembraneConfig()
    solutes: SolutesConfig = SolutesConfig()
    confinement: ConfinementConfig = ConfinementConfig()
    mc: MonteCarloConfig = MonteCarloConfig()
    multirate: MultirateConfig = MultirateConfig()
    implicit: ImplicitConfig = ImplicitConfig()
    output: OutputConfig = OutputConfig()
    run: ReplicaConfig = ReplicaConfig()

    @property
    def solves(self) -> bool:
        """The step solves linear systems (its state carries solver statistics): time.scheme =
        'implicit', or 'multirate' with multirate.fluid_solve (its default: normal slip, or a
        membrane mesh finer than the kernel, :attr:`mesh_finer_than_kernel`)."""
        if self.time.scheme == "multirate":
            if self.multirate.fluid_solve is not None:
                return self.multirate.fluid_solve
            return self.membrane.enabled and (self.membrane.slip == "normal" or self.mesh_finer_than_kernel)
        return self.time.scheme == "implicit"

    @property
    def metropolis_slip(self) -> bool:
        """The multirate step's slip substeps are Metropolis-adjusted: multirate.slip_metropolis,
        or by default with thermal fluctuations for normal slip on a membrane mesh finer than the
        kernel (:attr:`mesh_finer_than_kernel`)."""
        if self.time.scheme != "multirate":
            return False
        if self.multirate.slip_metropolis is not None:
            return self.multirate.slip_metropolis
        return (self.fluid.thermal and self.membrane.enabled and self.membrane.slip == "normal"
                and self.mesh_finer_than_kernel)

    @property
    def mesh_finer_than_kernel(self) -> bool:
        """The membrane's icosphere (its initial shape) has a mean edge shorter than the kernel
        width c (sibm.mesh.finer_than; docs/multirate.md)."""
        from sibm.mesh import finer_than, icosphere  # JAX, only where a membrane asks

        if not self.membrane.enabled:
            return False
        V, mesh = icosphere(self.membrane.subdivisions)
        return finer_than(self.membrane.radius * V, mesh, self.c)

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
        out, sol, kind = self.output, self.solutes, self.confinement.kind
        if N < 8 or N % 2:
            raise ValueError(f"grid.N = {N}: must be an even integer ≥ 8 (the method needs the modes k = N/2 of (3.48))")
        need, have = MEMORY_WORDS_PER_POINT * 8 * N**3, _physical_memory()
        if have and need > have:
            raise ValueError(f"grid.N = {N}: the run needs about {_size(need)} of memory (estimate), "
                             f"this machine has {_size(have)}")
        if 4 * self.c > L / 2:
            raise ValueError(f"fluid.kernel_width = {self.c:g}: the kernel support 4c must be below L/2 = {L / 2:g} nm")
        for key, value in (("time.steps", self.time.steps), ("output.snapshot_every", out.snapshot_every),
                           ("output.checkpoint_every", out.checkpoint_every)):
            if value % out.every:
                raise ValueError(f"{key} = {value}: must be a multiple of output.every = {out.every}")
        run = self.time.steps * self.time.dt
        if out.equilibration >= run:
            raise ValueError(f"output.equilibration = {out.equilibration:g}: must be shorter than the run, "
                             f"time.steps × time.dt = {run:g} ns")
        if self.run.replicas > 1 and self.run.replica_index is not None:
            raise ValueError(f"run.replica_index = {self.run.replica_index}: names one replica, so run.replicas must be 1 "
                             f"(is {self.run.replicas})")
        if kind == "membrane" and not self.membrane.enabled:
            raise ValueError("confinement.kind = 'membrane': needs membrane.enabled = true")
        if kind != "none" and sol.count == 0:
            raise ValueError(f"confinement.kind = {kind!r}: needs solutes.count ≥ 1")
        if sol.dimers and sol.count % 2:
            raise ValueError(f"solutes.count = {sol.count}: dimers need an even number of solutes")
        for key, is_set in (("spring_k", sol.spring_k > 0), ("cut_time", sol.cut_time is not None)):
            if is_set and not sol.dimers:
                raise ValueError(f"solutes.{key} = {getattr(sol, key):g}: needs solutes.dimers = true")
        if self.time.slip_noise != "independent" and self.time.scheme in ("implicit", "multirate"):
            raise ValueError(f"time.slip_noise = {self.time.slip_noise!r}: is for time.scheme = 'explicit' (the "
                             f"{self.time.scheme} step has its own slip noise)")
        if self.time.scheme == "mc":
            if not self.fluid.thermal:
                raise ValueError("time.scheme = 'mc': samples the thermal equilibrium, needs fluid.thermal = true")
            if self.membrane.enabled and self.membrane.scale_entropy_correction and sol.count == 0:
                raise ValueError("time.scheme = 'mc' with membrane.scale_entropy_correction and solutes.count = 0: "
                                 "no equilibrium (the corrected membrane collapses without solutes, docs/theory.md)")
        substeps = self.multirate.slip_substeps
        if substeps is not None and substeps % 2:
            raise ValueError(f"multirate.slip_substeps = {substeps}: must be even (the fluid acts at the middle substep)")
        if self.multirate.slip_metropolis and self.time.scheme == "multirate" and not self.fluid.thermal:
            raise ValueError("multirate.slip_metropolis = true: the Metropolis test samples the thermal equilibrium, "
                             "needs fluid.thermal = true")
        if self.multirate.slip_test == "point" and self.time.scheme == "multirate" and not (
                self.metropolis_slip and self.membrane.enabled):
            raise ValueError("multirate.slip_test = 'point': tests the Metropolis-adjusted moves of the membrane's "
                             "vertices point by point, needs multirate.slip_metropolis and a membrane")
        for key in ("fluid_corrections", "midpoint_interpolation"):
            value = getattr(self.multirate, key)
            if value and self.time.scheme == "multirate" and not self.solves:
                raise ValueError(f"multirate.{key} = {str(value).lower()}: corrects the fluid solve, which this run "
                                 f"does not take (multirate.fluid_solve = false, or unset with isotropic slip on a "
                                 f"mesh no finer than the kernel)")
        if self.membrane.gamma is not None and self.membrane.permeability is not None:
            raise ValueError(f"membrane.gamma = {self.membrane.gamma:g} and membrane.permeability = "
                             f"{self.membrane.permeability:g}: give one of the two")
        if self.membrane.enabled:
            r = self.membrane.radius + 2 * self.c
            if 2 * r >= L:
                raise ValueError(f"membrane.radius = {self.membrane.radius:g}: the vesicle and its 2c shell "
                                 f"(diameter {2 * r:g} nm) must fit in the box L = {L:g} nm")
        if kind == "sphere" and 2 * (self.confinement.radius + 2 * self.c) >= L:
            raise ValueError(f"confinement.radius = {self.confinement.radius:g}: the well and its 2c shell must fit in L = {L:g} nm")
        if kind != "none":
            free = self.confining_radius() - 2 * self.c
            if free <= 0:
                key = "membrane.radius" if kind == "membrane" else "confinement.radius"
                raise ValueError(f"{key} = {self.confining_radius():g}: leaves no room inside the 2c = {2 * self.c:g} nm shell")
            packed = sol.count * sol.stokes_radius**3 / free**3
            if packed > 0.64:
                raise ValueError(f"solutes.count = {sol.count}: {sol.count} spheres of radius "
                                 f"{sol.stokes_radius:g} nm do not fit (random close packing 0.64) in the "
                                 f"free ball of radius {free:.4g} nm")
        return self

    def confining_radius(self) -> float:
        return self.membrane.radius if self.confinement.kind == "membrane" else self.confinement.radius


def _physical_memory() -> Optional[int]:
    """Bytes of physical memory, or None where the platform does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def _size(n: float) -> str:
    """Bytes in binary units, e.g. "20 TiB"."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if n < 1024 or unit == "EiB":
            return f"{n:.3g} {unit}"
        n /= 1024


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
        text = path.read_bytes().decode()  # TOML is UTF-8
    except OSError as error:
        raise ConfigError(f"config file {str(path)!r}: cannot be read ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {str(path)!r}: not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"config file {str(path)!r}: not valid TOML ({error})") from None
    config = parse_config(apply_overrides(data, overrides))
    for section, key in (("solutes", "positions"), ("run", "start_from")):  # paths from the config file's folder
        name = getattr(getattr(config, section), key)
        if name is not None and not Path(name).is_absolute():
            setattr(getattr(config, section), key, str((path.parent / name).resolve()))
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


def resolve(config: RunConfig) -> RunConfig:
    """The config with the defaults that depend on other keys written in: the kernel width c = h,
    and γ = DEFAULT_VERTEX_DRAG when neither membrane.gamma nor membrane.permeability is given."""
    data = config.model_dump()
    data["fluid"]["kernel_width"] = config.c
    if config.membrane.permeability is None:
        data["membrane"]["gamma"] = config.membrane.gamma or DEFAULT_VERTEX_DRAG
    return RunConfig.model_validate(data)


def replica_configs(config: RunConfig) -> list:
    """The runs of a config: itself, or for ``run.replicas`` = K > 1 the K replicas, each the same
    config (``run.start_from`` included) with ``run.replicas = 1`` and ``run.replica_index = k``."""
    if config.run.replicas == 1:
        return [config]
    data = config.model_dump()
    out = []
    for k in range(config.run.replicas):
        data["run"] = {**data["run"], "replicas": 1, "replica_index": k}
        out.append(RunConfig.model_validate(data))
    return out


def to_toml(config: RunConfig) -> str:
    """The fully resolved configuration (:func:`resolve`) as TOML, every default written out."""
    data = resolve(config).model_dump()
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


_PARAMETERS_INTRO = """# Configuration parameters

<!-- Generated from the Field descriptions in src/sibm/config.py by `sibm parameters > docs/parameters.md`;
     tests/test_config.py fails when this file is stale. -->

A run is described by a TOML file; every key is optional and the defaults are Table 2's values where
the paper gives one. Units are the paper's: nm, ns, amu, K. `sibm run` writes the fully resolved
configuration (every default, the kernel width resolved to its value, and the step's defaults
derived from the initial positions: `multirate.slip_substeps`, `multirate.fluid_solve` and
`multirate.midpoint_interpolation`, or `implicit.slip_substeps` of those
schemes, `mc.step_size`, `mc.solute_step_size` and `mc.dilation_step` of Monte Carlo) to
`RUN/config.toml`, which reruns to the identical result; `sibm resume` takes the step from there. Override any key on the command line with
`--set section.key=value` (values parsed as TOML; strings may be bare).

Checks made before anything runs (each with a one-line error naming the key, the value and what is
allowed, and exit code 2): strict TOML types (a string is not a number, a bool is not a count, an
integer is accepted for a float); unknown keys or sections; finite numbers (no inf or nan);
integers below 2⁶³ and a seed ≥ 0; positive ρ, μ, T, Δt, L; an even N ≥ 8 whose estimated memory fits
in the machine's; a kernel support 4c below L/2; `time.steps`, `snapshot_every` and
`checkpoint_every` multiples of `every`; an equilibration shorter than the run; a vesicle or well
(with its 2c shell) that fits in the box; solutes that fit in the free ball of the confinement at
random close packing (0.64); a readable positions file of shape N_p × 3 inside [0, L)³;
`confinement.kind = "membrane"` only with a membrane; an even count for dimers; `spring_k` and
`cut_time` only with dimers; a UTF-8 config file.
"""

_PARAMETERS_NOTES = """
Notes on choices the paper leaves open (docs/theory.md, docs/solutes.md): `membrane.gamma`,
`solutes.stokes_radius`, the number of vertices and the barrier's λ are not given in the paper. The
solute–membrane strength λΔq is computed from `solutes.barrier_kT` on the initial mesh
(docs/solutes.md). The vesicle and the spherical well are centred in the box; solutes start
uniformly inside the free ball R − 2c of their confinement (or in the whole box without one) unless
`solutes.positions` is given; the two solutes of a dimer start together. An energy term whose
modulus is 0 is left out of the run (not computed, not written): see docs/architecture.md.
"""


def _default_text(section: str, key: str, value) -> str:
    if section == "fluid" and key == "kernel_width":
        return "h (= L/N)"
    if section == "membrane" and key == "gamma":
        return f"{DEFAULT_VERTEX_DRAG:g} (without permeability)"
    if value is None:
        return "not set"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return f"{value:g}"


def parameters_markdown() -> str:
    """docs/parameters.md: every key of :class:`RunConfig` with its description and default."""
    rows = ["| key | meaning, units, equation | default |", "|---|---|---|"]
    for section, field in RunConfig.model_fields.items():
        if section == "seed":
            rows.append(f"| `seed` | {field.description} | {_default_text('', 'seed', field.default)} |")
            continue
        for key, sub in field.annotation.model_fields.items():
            rows.append(f"| `{section}.{key}` | {sub.description} | {_default_text(section, key, sub.default)} |")
    return _PARAMETERS_INTRO + "\n" + "\n".join(rows) + "\n" + _PARAMETERS_NOTES
