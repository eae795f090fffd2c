"""The SIBM time step (3.55)–(3.62), built once for a time step Δt by :func:`make_stepper`, and
blocks of steps fused under ``jit`` with ``lax.scan``.

One explicit step, from (ûⁿ, Xⁿ):
  1. Fⁿ = −∇_X Ẽ(Xⁿ)                                   (3.38)
  2. fⁿ = Λ Fⁿ + k_BT ∇_X·Λ                             (3.27), (3.32)–(3.34)
  3. û^{n+1}, Ω̂ⁿ from the exponential integrator       (3.52)–(3.60)
  4. X^{n+1} = Xⁿ + Γ[Ωⁿ] + Δt Υ⁻¹ Fⁿ + √(2 k_BT Δt Υ⁻¹) 𝒩  (3.61)–(3.62)
     (𝒩 = 𝒩ⁿ, or (𝒩ⁿ + 𝒩ⁿ⁺¹)/2 with ``slip_noise = "averaged"``: docs/stability.md)
For stiff structures, :class:`MultirateStepper` takes the fluid over Δt and the slip in explicit
substeps (docs/multirate.md), and :class:`ImplicitStepper` solves for the midpoint forces
(docs/implicit.md). The energy and the slip mobility Υ⁻¹ come from the
:class:`sibm.energy.ImmersedSystem`; this module knows nothing of membranes or solutes.

Random numbers: the key of step n is ``fold_in(key, n)``, so a run is reproducible from its seed
and can be continued from any step bit for bit. A step also receives the next step's key, from
which the averaged slip noise draws 𝒩ⁿ⁺¹ (the same draw that step n + 1 then uses as its 𝒩ⁿ).
"""

from dataclasses import dataclass, field, replace
from functools import partial
from typing import Callable, ClassVar, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm import metropolis
from sibm.cache import jit
from sibm.config import MAX_SLIP_SUBSTEPS, ConfigError
from sibm.coupling import interpolate, make_stencil, spread
from sibm.energy import ImmersedSystem
from sibm.fluid import FluidCoefficients, draw_noise, fluid_coefficients, fluid_step, force_response
from sibm.grid import Grid, to_physical, to_spectral
from sibm.krylov import SolverInfo, gmres
from sibm.mesh import edge_lengths, finer_than


class SolverStats(NamedTuple):
    """The implicit step's linear solves: the last step's Krylov iterations (all its solves) and
    largest relative residual, and the number of steps since the state was made (``init``, a start
    or a resume) whose residual missed the tolerance."""

    iterations: jnp.ndarray  # int
    residual: jnp.ndarray  # float
    failures: jnp.ndarray  # int


class State(NamedTuple):
    """The dynamical state: fluid velocity (half spectrum), immersed points, step counter, the
    solver's statistics for a scheme that solves, and the fraction of the last step's class moves
    accepted where the slip substeps are Metropolis-adjusted (each None otherwise; not checkpointed)."""

    u_hat: jnp.ndarray  # (3, N, N, N//2+1) complex
    X: jnp.ndarray  # (M, 3)
    step: jnp.ndarray  # int scalar
    solver: Optional[SolverStats] = None
    slip_acceptance: Optional[jnp.ndarray] = None  # float scalar


@dataclass(frozen=True)
class Fluid:
    """The fluctuating Stokes fluid on a periodic grid and its coupling kernel δ_c (3.6), c =
    ``kernel_width``; ``thermal`` switches the fluid noise, the Lagrangian noise and the drift
    (3.32) together. Hashable: it is static under ``jit``."""

    grid: Grid
    rho: float
    mu: float
    kT: float
    kernel_width: float
    thermal: bool = True


def _static(**kw):
    return field(metadata=dict(static=True), **kw)


def spread_forces(fluid: Fluid, stencil, F):
    """fⁿ = Λ Fⁿ + k_BT ∇_X·Λ of (3.34) on the grid, shape (3, N, N, N) (the drift only when
    ``fluid.thermal``)."""
    return spread(stencil, F, fluid.grid, fluid.kT if fluid.thermal else None)


def force_density(fluid: Fluid, system: ImmersedSystem, X, t):
    """:func:`spread_forces` of Fⁿ = −∇Ẽ(Xⁿ) at Xⁿ; also Fⁿ and the stencil."""
    stencil = make_stencil(X, fluid.grid, fluid.kernel_width)
    F = system.forces(X, t)
    return spread_forces(fluid, stencil, F), F, stencil


SLIP_NOISES = ("independent", "averaged")  # the slip noise of the explicit step (ExplicitStepper.create)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ExplicitStepper:
    """The explicit step (3.55)–(3.62) at one Δt: ``init(X, u_hat)`` makes a :class:`State` and
    ``step(state, key)`` advances it (jax-md's ``(init_fn, apply_fn)`` pair, carried as one pytree
    so that ``jit`` traces its arrays instead of baking them in)."""

    scheme: ClassVar[str] = "explicit"
    fluid: Fluid = _static()
    dt: float  # a leaf, so that steps at different Δt share one compiled program
    coefficients: FluidCoefficients = None
    system: ImmersedSystem = None
    slip_noise: str = _static(default="independent")

    @classmethod
    def create(cls, fluid: Fluid, system: ImmersedSystem, dt: float, slip_noise: str = "independent"):
        """The step at Δt = ``dt``. ``slip_noise``: 'independent', the paper's fresh 𝒩ⁿ in (3.62)
        each step; 'averaged', (𝒩ⁿ + 𝒩ⁿ⁺¹)/2 (Leimkuhler and Matthews 2013), whose stationary
        variance of a harmonic slip mode is exactly k_BT/k for every stable Δt instead of
        k_BT/k / (1 − a/2) (docs/stability.md)."""
        if slip_noise not in SLIP_NOISES:
            raise ValueError(f"slip_noise = {slip_noise!r}: must be one of {SLIP_NOISES}")
        kT = fluid.kT if fluid.thermal else 0.0
        return cls(fluid, float(dt), fluid_coefficients(fluid.grid, fluid.rho, fluid.mu, kT, dt), system, slip_noise)

    def init(self, X, u_hat=None) -> State:
        """The immersed points at ``X`` (M, 3) in a fluid at rest, or with velocity ``u_hat``
        (for instance :func:`sibm.fluid.equilibrium_velocity`)."""
        if u_hat is None:
            u_hat = jnp.zeros((3,) + self.fluid.grid.spectral_shape, dtype=jnp.complex128)
        return State(u_hat, jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3), jnp.asarray(0, dtype=jnp.int64))

    def force_density(self, X, t):
        """:func:`force_density` of this step's fluid and system."""
        return force_density(self.fluid, self.system, X, t)

    def fluid_displacement(self, u_hat, key, F, stencil):
        """(û^{n+1}, Ωⁿ) of (3.52)–(3.60) with the forces ``F`` held over the step: the fluid's
        velocity and its time-integrated velocity on the grid (the drift (3.32) and noise included)."""
        fluid, grid = self.fluid, self.fluid.grid
        f = spread_forces(fluid, stencil, F)
        noise = draw_noise(self.coefficients, key, grid) if fluid.thermal else None
        u_next, omega_hat = fluid_step(self.coefficients, u_hat, to_spectral(f, grid), noise)
        return u_next, to_physical(omega_hat, grid)

    def fluid_update(self, u_hat, key, F, stencil):
        """(û^{n+1}, Γ[Ωⁿ]): :meth:`fluid_displacement` and the points' displacement through it."""
        u_next, omega = self.fluid_displacement(u_hat, key, F, stencil)
        return u_next, interpolate(stencil, omega, self.fluid.grid)

    def slip_update(self, X, xi, F, dt, base=0.0):
        """``base`` + Δt Υ⁻¹F + √(2k_BTΔt Υ⁻¹) ξ of (3.61)–(3.62) at X over ``dt`` (summed in this
        order; ξ the standard normal draw, unused without thermal fluctuations), and the slip operators."""
        slip, slip_noise = self.system.slip_operators(X)
        moved = base + slip(F, dt)
        if self.fluid.thermal:
            moved = moved + slip_noise(xi, 2.0 * self.fluid.kT * dt)
        return moved, slip

    def step(self, state: State, key, next_key=None) -> State:
        """One SIBM step (3.55)–(3.62) with the key of this step (and, for the averaged slip noise,
        the next step's)."""
        stencil = make_stencil(state.X, self.fluid.grid, self.fluid.kernel_width)
        F = self.system.forces(state.X, state.step * self.dt)
        key_fluid, key_points = jax.random.split(key)
        u_next, dX_fluid = self.fluid_update(state.u_hat, key_fluid, F, stencil)
        xi = jax.random.normal(key_points, state.X.shape)
        if self.slip_noise == "averaged" and self.fluid.thermal:
            if next_key is None:
                raise ValueError("the averaged slip noise needs the next step's key (sibm.integrator.advance passes it)")
            xi = 0.5 * (xi + jax.random.normal(jax.random.split(next_key)[1], state.X.shape))
        X_next, _ = self.slip_update(state.X, xi, F, self.dt, base=state.X + dX_fluid)
        return State(u_next, X_next, state.step + 1)


TOLERANCE = 1e-6  # relative residual of the implicit step's solves (docs/implicit.md)
MAX_ITERATIONS = 200  # Krylov iterations allowed per solve
RFD_FRACTION = 1e-3
"""ε of the random finite difference in :meth:`ImplicitStepper.slip_divergence`, in units of the
kernel width c (the difference must stay far above the solves' tolerance times the response)."""
SLIP_NOISE_FRACTION = 0.03
"""The automatic number of slip substeps keeps each point's slip noise per substep,
√(2k_BT δt/γ), at most this fraction of its length scale: the mean edge of the membrane, the
kernel width c for solutes (docs/implicit.md: the measured bias at 11 %, 5.6 % and 2.8 % of the
edge; the solutes' c is a choice by analogy, not measured)."""


def automatic_slip_substeps(system: ImmersedSystem, X, kT: float, dt: float, kernel_width: float) -> int:
    """The smallest n with √(2k_BT (Δt/n) max Υ⁻¹) ≤ ``SLIP_NOISE_FRACTION`` ℓ for the membrane
    (ℓ its mean edge length at X) and for the solutes (ℓ = c)."""
    X = np.asarray(X)
    mobility = np.asarray(system.mobility)
    n_v = system.n_membrane
    groups = []
    if n_v:
        groups.append((mobility[:n_v].max(), float(edge_lengths(X, system.mesh).mean())))
    if system.n_solutes:
        groups.append((mobility[n_v:].max(), kernel_width))
    needed = [2.0 * kT * dt * m / (SLIP_NOISE_FRACTION * length) ** 2 for m, length in groups]
    return max([1] + [int(np.ceil(x)) for x in needed])


CORRECTION_FORCING = 1e-2
"""Relative residual of the GMRES solve in each Newton correction of the fluid solve: on the
2562-vertex stiff vesicle at a Monte Carlo state it took 5 iterations per correction (15 at 1e-6)
and cut the trapezoidal residual as far, 1.8e-2 → 8.9e-4 → 5.4e-5 → 3.0e-6 (docs/multirate.md)."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FluidSolveStepper(ExplicitStepper):
    """The fluid channel with the midpoint force of the linearized energy, shared by the implicit
    and the multirate steps (docs/implicit.md): with b = Γ[Ωⁿ] the explicit (3.58)–(3.60)
    displacement under the force F held over Δt and M_f its response to forces,

        (I + ½ Δt M_f H) ΔX = b,   û^{n+1} with F* = F − ½ H ΔX in place of F,

    solved by GMRES to the relative residual ``tolerance`` in at most ``max_iterations``
    iterations; a step that solves carries the :class:`SolverStats` in its state.

    With ``midpoint_interpolation`` the points move by Γ(X + ½ΔX)Ω* instead of ΔX, where Ω* is
    the fluid's time-integrated velocity under F*: Ωⁿ plus the response (3.59) to F* − F spread
    at X, so that Γ(X)Ω* = ΔX (up to the solve's residual, or the trapezoidal one with
    ``fluid_corrections``). The
    drift (3.32) spread through the solve gives only the spreading side of the drift k_BT∇·M_eff
    of the solve's effective mobility M_eff = (I + ½ΔtM_fH)⁻¹ΔtM_f; in the linear Gaussian case
    the midpoint adds the interpolation side, k_BT Σ_j (∂_jΓ)KΛe_j, in the mean over the Gibbs law
    (docs/multirate.md, "The interpolation side of the solve's drift")."""

    tolerance: float = _static(default=TOLERANCE)
    max_iterations: int = _static(default=MAX_ITERATIONS)
    fluid_corrections: int = _static(default=0)
    midpoint_interpolation: bool = _static(default=False)

    @staticmethod
    def check_solver(tolerance, max_iterations):
        """A ValueError naming a tolerance outside (0, 1) or a non-positive iteration count."""
        if not (np.isfinite(tolerance) and 0 < tolerance < 1):
            raise ValueError(f"tolerance = {tolerance!r}: must be in (0, 1)")
        if int(max_iterations) != max_iterations or max_iterations < 1:
            raise ValueError(f"max_iterations = {max_iterations!r}: must be a positive integer")

    def init(self, X, u_hat=None) -> State:
        zero, zero_int = jnp.zeros((), jnp.float64), jnp.zeros((), jnp.int64)  # not weakly typed: as step returns
        return super().init(X, u_hat)._replace(solver=SolverStats(zero_int, zero, zero_int))

    def point_force_response(self, stencil, w):
        """(Δû, ΔX): the fluid's velocity change and the points' displacement through it over the
        step, in response to forces w at the points (spread, (3.52) and (3.59), interpolate)."""
        grid = self.fluid.grid
        du, omega_hat = force_response(self.coefficients, to_spectral(spread(stencil, w, grid), grid))
        return du, interpolate(stencil, to_physical(omega_hat, grid), grid)

    def fluid_mobility(self, stencil):
        """w ↦ Δt M_f w at the stencil's positions (:meth:`point_force_response`)."""
        return lambda w: self.point_force_response(stencil, w)[1]

    def linearized_forces(self, X, t):
        """(F(X), v ↦ −H(X) v) with H the Hessian of Ẽ at time t."""
        return jax.linearize(lambda Y: self.system.forces(Y, t), X)

    def _solve(self, mobility, minus_hessian, b, tolerance=None):
        """ΔX of (I + ½ mobility H) ΔX = b (``mobility`` already times the (sub)step), to the
        relative residual ``tolerance`` (default the step's)."""
        return gmres(lambda v: v - 0.5 * mobility(minus_hessian(v)), b,
                     self.tolerance if tolerance is None else tolerance, self.max_iterations)

    def midpoint_fluid_update(self, u_hat, key, X, F, minus_hessian, stencil, displaced_forces=None):
        """(û^{n+1}, ΔX, the solves' info) of the fluid channel above at the positions ``X`` (whose
        stencil is ``stencil``), with the forces ``F`` and the Hessian product ``minus_hessian``
        (v ↦ −Hv). With ``fluid_corrections`` = k > 0 and
        ``displaced_forces`` (ΔX ↦ F(X + ΔX)), k simplified Newton corrections take ΔX on towards
        the trapezoidal rule ΔX = b + ½ Δt M_f (F(X + ΔX) − F(X)), of which the solve above is the
        linearization, and the fluid takes F* = ½(F(X) + F(X + ΔX)) (docs/multirate.md). Each
        correction solves to :data:`CORRECTION_FORCING` (inexact Newton); its residual counts
        against ``tolerance`` scaled by tolerance/forcing. With ``midpoint_interpolation`` the
        returned ΔX is Γ(X + ½ΔX)Ω*, the fluid's displacement field under F* interpolated at the
        midpoint (the class docstring)."""
        u_next, omega = self.fluid_displacement(u_hat, key, F, stencil)
        b = interpolate(stencil, omega, self.fluid.grid)
        mobility = self.fluid_mobility(stencil)
        dX, info = self._solve(mobility, minus_hessian, b)
        change = 0.5 * minus_hessian(dX)  # F* − F
        iterations, worst = info.iterations, info.residual
        for _ in range(self.fluid_corrections):
            change = 0.5 * (displaced_forces(dX) - F)
            delta, info = self._solve(mobility, minus_hessian, dX - b - mobility(change), CORRECTION_FORCING)
            dX = dX - delta
            iterations = iterations + info.iterations
            worst = jnp.maximum(worst, info.residual * (self.tolerance / CORRECTION_FORCING))
        if self.fluid_corrections:
            change = 0.5 * (displaced_forces(dX) - F)
        grid = self.fluid.grid
        du, omega_change = force_response(self.coefficients, to_spectral(spread(stencil, change, grid), grid))
        if self.midpoint_interpolation:
            omega_star = omega + to_physical(omega_change, grid)  # Γ(X)Ω* = ΔX (to the solve's or the trapezoidal residual)
            dX = interpolate(make_stencil(X + 0.5 * dX, grid, self.fluid.kernel_width), omega_star, grid)
        return u_next + du, dX, SolverInfo(iterations, worst)

    def solver_stats(self, state: State, iterations, residual) -> SolverStats:
        """The step's :class:`SolverStats`, its failures counted on from ``state``'s."""
        previous = state.solver if state.solver is not None else self.init(state.X).solver
        return SolverStats(iterations, residual, previous.failures + ~(residual <= self.tolerance))  # NaN fails


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ImplicitStepper(FluidSolveStepper):
    """The split linearly implicit θ = ½ step (docs/implicit.md). The step is the fluid channel
    over Δt (:class:`FluidSolveStepper`) followed by the slip channel in ``slip_substeps``
    substeps of δt = Δt/``slip_substeps`` (a config's default: :func:`automatic_slip_substeps`);
    in each part the force held over the (sub)step is the midpoint force of the linearized energy,
    F* = F(X) − ½ H(X) ΔX (H the Hessian of Ẽ), which gives

        fluid:  (I + ½ Δt M_f H) ΔX = Γ[Ωⁿ]                  (the explicit (3.58)–(3.60), M_f = its
                                                              response to forces), û^{n+1} with F*;
        slip:   (I + ½ δt Υ⁻¹ H) ΔX = δt Υ⁻¹ F + √(2k_BT δt Υ⁻¹) 𝒩.

    Each is solved by GMRES. For a quadratic energy and constant mobility each part leaves
    exp(−Ẽ/k_BT) invariant at any step, and so does their composition; the explicit step only as
    Δt → 0. The slip is substepped because the linearized step is singular where ½ δt Υ⁻¹ H has an
    eigenvalue −1, and a thermal membrane's Hessian has negative directions (docs/implicit.md)."""

    scheme: ClassVar[str] = "implicit"
    slip_substeps: int = _static(default=1)
    divergence_correction: bool = _static(default=False)

    @classmethod
    def create(cls, fluid: Fluid, system: ImmersedSystem, dt: float, tolerance: float = TOLERANCE,
               max_iterations: int = MAX_ITERATIONS, slip_substeps: Optional[int] = None, X=None,
               divergence_correction: bool = False):
        """The step at Δt = ``dt``; without ``slip_substeps``, :func:`automatic_slip_substeps` at
        ``X`` (required then). ``divergence_correction`` adds k_BT δt ∇·M_eff to each slip
        substep (:meth:`slip_divergence`; experimental, docs/implicit.md)."""
        if slip_substeps is None:
            if X is None:
                raise ValueError("ImplicitStepper.create: give slip_substeps, or X for the automatic number")
            kT = fluid.kT if fluid.thermal else 0.0
            slip_substeps = automatic_slip_substeps(system, X, kT, dt, fluid.kernel_width)
        cls.check_solver(tolerance, max_iterations)
        if int(slip_substeps) != slip_substeps or slip_substeps < 1:
            raise ValueError(f"slip_substeps = {slip_substeps!r}: must be a positive integer")
        explicit = ExplicitStepper.create(fluid, system, dt)
        return cls(fluid, explicit.dt, explicit.coefficients, system, tolerance=float(tolerance),
                   max_iterations=int(max_iterations), slip_substeps=int(slip_substeps),
                   divergence_correction=bool(divergence_correction))

    def slip_divergence(self, X, t, key, delta):
        """k_BT δt ∇_X·M_eff(X) by a random finite difference (k_BT/ε)[v(X + ½εη) − v(X − ½εη)],
        η ~ 𝒩(0, I), v(Y) = M_eff(Y)δtη the substep's response (I + ½δtΥ⁻¹H(Y))⁻¹δtΥ⁻¹η: the drift
        of the configuration dependence of the step's effective mobility, which the linearized
        step leaves out (docs/implicit.md). Returns (drift, iterations, worst residual)."""
        eta = jax.random.normal(key, X.shape)
        eps = RFD_FRACTION * self.fluid.kernel_width

        def response(Y):
            _, minus_hessian = self.linearized_forces(Y, t)
            slip, _ = self.system.slip_operators(Y)
            return self._solve(lambda w: slip(w, delta), minus_hessian, slip(eta, delta))

        plus, info_plus = response(X + 0.5 * eps * eta)
        minus, info_minus = response(X - 0.5 * eps * eta)
        drift = self.fluid.kT / eps * (plus - minus)
        return drift, info_plus.iterations + info_minus.iterations, jnp.maximum(info_plus.residual, info_minus.residual)

    def step(self, state: State, key, next_key=None) -> State:
        """One split θ = ½ step with the key of this step (``next_key`` unused)."""
        grid, t, n_sub = self.fluid.grid, state.step * self.dt, self.slip_substeps  # t for every substep
        delta = self.dt / n_sub
        stencil = make_stencil(state.X, grid, self.fluid.kernel_width)
        F, minus_hessian = self.linearized_forces(state.X, t)
        key_fluid, key_points = jax.random.split(key)
        u_next, dX, fluid_info = self.midpoint_fluid_update(state.u_hat, key_fluid, state.X, F, minus_hessian, stencil)

        def slip_substep(j, carry):
            X, iterations, worst = carry
            F, minus_hessian = self.linearized_forces(X, t)
            key_j = jax.random.fold_in(key_points, j)
            b, slip = self.slip_update(X, jax.random.normal(key_j, X.shape), F, delta)
            dX, info = self._solve(lambda w: slip(w, delta), minus_hessian, b)
            iterations, worst = iterations + info.iterations, jnp.maximum(worst, info.residual)
            if self.divergence_correction and self.fluid.thermal:
                drift, its, res = self.slip_divergence(X, t, jax.random.fold_in(key_j, 1), delta)
                dX, iterations, worst = dX + drift, iterations + its, jnp.maximum(worst, res)
            return X + dX, iterations, worst

        X, iterations, residual = jax.lax.fori_loop(
            0, n_sub, slip_substep, (state.X + dX, fluid_info.iterations, fluid_info.residual))
        return State(u_next, X, state.step + 1, self.solver_stats(state, iterations, residual))


SLIP_RATE_STEP = {"isotropic": 1.0, "normal": 0.5}
"""The automatic multirate substep keeps δt μ at most this for the slip's fastest rate μ at the
initial positions: half the explicit limit 2 for isotropic slip, a quarter for normal slip, whose
rate grows as thermal roughness tilts the normals into the stiff in-plane modes (measured on the
162-vertex vesicle within 30 steps: ×1.03 isotropic, ×1.6 normal; docs/multirate.md). Normal slip
on a mesh finer than the kernel takes the isotropic entry (:func:`multirate_slip_substeps`)."""


def mesh_finer_than_kernel(system: ImmersedSystem, X, kernel_width: float) -> bool:
    """Whether the membrane's mean edge at X is shorter than the kernel width c: there the fluid
    barely moves the mesh-scale in-plane modes (the kernel averages over them), so with normal
    slip they move through the tilted normals, where the slip substeps bias them
    (:func:`multirate_slip_substeps`)."""
    return bool(system.n_membrane) and finer_than(X, system.mesh, kernel_width)


def multirate_slip_substeps(system: ImmersedSystem, X, dt: float, kernel_width: float) -> int:
    """The smallest even n with (Δt/n) μ ≤ ``SLIP_RATE_STEP[slip]``, μ from
    :func:`sibm.stability.fastest_slip_rate` at X (at least 2). Normal slip on a mesh finer than
    the kernel (:func:`mesh_finer_than_kernel`) takes the isotropic rule, μ of isotropic slip of the same γ:
    on the 2562-vertex stiff vesicle (edge 0.9c) the normal rule's 18 substeps left the shear
    energy 6.1 % above Monte Carlo over 7000 ns, and in 300-step restarts 5.1 %, with 36 substeps
    1.9 %, 72 1.1 %, 144 0.1 % (docs/multirate.md); on
    the 642- and 162-vertex vesicles (edge 1.8–1.9c) the normal rule is exact within 0.3 %."""
    from sibm.stability import fastest_slip_rate

    slip = "isotropic" if system.slip == "normal" and mesh_finer_than_kernel(system, X, kernel_width) else system.slip
    rate = fastest_slip_rate(replace(system, slip=slip), X)
    if not np.isfinite(rate):
        raise ValueError(f"the fastest slip rate at the initial positions is {rate}: the forces there are not finite")
    needed = dt * rate / SLIP_RATE_STEP[slip]
    return max(2, 2 * int(np.ceil(needed / 2)))


def metropolis_slip_substeps(system: ImmersedSystem, X, dt: float, classes, slip_test: str = "class") -> int:
    """The smallest even n (at least 2) whose Metropolis-adjusted moves of δt = Δt/n have
    :func:`sibm.metropolis.predicted_slip_acceptance` ≥ :data:`sibm.metropolis.TARGET_ACCEPTANCE`
    at X, from :func:`sibm.stability.class_cubed_traces` of ``classes`` (or with the point test
    :func:`sibm.stability.point_cubed_traces`, the mean over the points of their own tests' first
    stage): the acceptance falls with δt³ tr(A³), so this number follows the class sizes and the
    energy's stiffness."""
    from sibm.stability import class_cubed_traces, point_cubed_traces

    traces = (point_cubed_traces if slip_test == "point" else class_cubed_traces)(system, X, classes)
    if not np.all(np.isfinite(traces) & (traces >= 0)):
        raise ConfigError(f"multirate.slip_substeps: the Metropolis rule needs tr(A_c³) ≥ 0 for each class at the "
                          f"initial positions, and they are {traces} (forces not finite there, or a Hessian far from "
                          "positive on a class); give multirate.slip_substeps")
    ok = lambda n: metropolis.predicted_slip_acceptance(traces, dt / n) >= metropolis.TARGET_ACCEPTANCE  # noqa: E731
    high = 2
    while not ok(high):
        high *= 2
        if high > 2 * MAX_SLIP_SUBSTEPS:
            raise ConfigError(f"multirate.slip_substeps: the Metropolis rule needs more than {MAX_SLIP_SUBSTEPS} "
                              f"substeps at the initial positions (class traces tr(A_c³) = {traces}); lower time.dt")
    low = high // 2  # ok(high), and not ok(low) unless high = 2
    while high - low > 2:
        middle = 2 * ((low + high) // 4)
        low, high = (low, middle) if ok(middle) else (middle, high)
    if high > MAX_SLIP_SUBSTEPS:
        raise ConfigError(f"multirate.slip_substeps: the Metropolis rule needs {high} substeps at the initial positions, "
                          f"more than {MAX_SLIP_SUBSTEPS}; lower time.dt")
    return high


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class MultirateStepper(FluidSolveStepper):
    """The fluid step over Δt with the slip subcycled explicitly (docs/multirate.md). From (ûⁿ, Xⁿ),
    with δt = Δt/n (n = ``slip_substeps``, even):

        slip, j = 0 … n/2 − 1:   X_{j+1} = X_j + δt Υ⁻¹F(X_j) + √(2k_BT δt Υ⁻¹) (𝒩_j + 𝒩_{j+1})/2
        fluid:                    û^{n+1}, ΔX_f of (3.52)–(3.60) at X_{n/2} with the force F̄ held over
                                  Δt, F̄ the mean of F(X_j) over the first half;  X_{n/2} += ΔX_f
        slip, j = n/2 … n − 1:    as above.

    With ``fluid_solve`` the fluid part is the midpoint solve of :class:`FluidSolveStepper` with
    F(X_{n/2}) and H(X_{n/2}), the force and Hessian at one point: in a linear model that keeps
    the Gibbs variances to 1e-4 at every Δt tried, where the mean force F̄ biased the modes only
    the fluid moves by up to −8 % (docs/multirate.md, "The whole step, linear case"); with
    ``fluid_corrections`` it is taken on towards the trapezoidal rule. The explicit fluid part keeps F̄,
    which averages the stiff slip modes' fluctuating force that it cannot damp.

    The slip noise is averaged over consecutive draws (Leimkuhler–Matthews), chained across steps:
    𝒩_n of step n is 𝒩_0 of step n + 1 (:meth:`draw_keys`). Every substep takes the energy at the
    step's start time t (as the implicit step's substeps do), and Θ over the solutes' neighbour
    lists built at the step's start (exact, docs/solutes.md). The fluid solve is the default for
    normal slip, whose in-plane modes only the fluid moves, and on a mesh finer than the kernel,
    where the explicit part ran the shear energy 0.7 % hot with isotropic slip (docs/stability.md);
    without it, the explicit (3.58)–(3.60).

    With ``slip_metropolis`` each slip substep is instead a Metropolis-adjusted Langevin move of
    each class of ``slip_classes`` in turn, with fresh noise (:mod:`sibm.metropolis`): the slip
    part alone then keeps exp(−Ẽ/k_BT) exactly at any δt, and ``State.slip_acceptance`` is the
    fraction of the step's class moves accepted. With ``slip_test = "point"`` the classes are
    those of :func:`sibm.metropolis.point_classes` and each point of a class has its own test
    (:func:`sibm.metropolis.point_substeps`); the acceptance is then the fraction of point moves."""

    scheme: ClassVar[str] = "multirate"
    slip_substeps: int = _static(default=2)
    fluid_solve: bool = _static(default=False)
    slip_metropolis: bool = _static(default=False)
    slip_test: str = _static(default="class")
    slip_classes: Optional[jnp.ndarray] = None  # (classes, points) masks (sibm.metropolis.slip_classes)
    slip_owners: Optional[tuple] = None  # with the point test (sibm.metropolis.point_classes)

    @classmethod
    def create(cls, fluid: Fluid, system: ImmersedSystem, dt: float, slip_substeps: Optional[int] = None, X=None,
               fluid_solve: Optional[bool] = None, tolerance: float = TOLERANCE, max_iterations: int = MAX_ITERATIONS,
               fluid_corrections: int = 0, midpoint_interpolation: Optional[bool] = None,
               slip_metropolis: bool = False, slip_test: str = "class"):
        """The step at Δt = ``dt``; without ``slip_substeps``, :func:`multirate_slip_substeps` at
        ``X`` (required then), or with ``slip_metropolis`` :func:`metropolis_slip_substeps`;
        ``fluid_solve`` by default for normal slip, and for a mesh finer than the kernel at ``X``
        (:func:`mesh_finer_than_kernel`; as ``RunConfig.solves``); ``midpoint_interpolation``
        (:class:`FluidSolveStepper`) by default where the fluid is solved on a mesh finer than the
        kernel; ``slip_metropolis`` needs thermal fluctuations, and ``slip_test = "point"``
        (:func:`sibm.metropolis.point_substeps`) needs ``slip_metropolis`` and a membrane."""
        if slip_metropolis and not fluid.thermal:
            raise ValueError("slip_metropolis: the Metropolis test samples exp(−Ẽ/k_BT), it needs thermal fluctuations")
        if slip_test not in ("class", "point"):
            raise ValueError(f"slip_test = {slip_test!r}: must be 'class' or 'point'")
        if slip_test == "point" and not (slip_metropolis and system.n_membrane):
            raise ValueError("slip_test = 'point': tests the Metropolis-adjusted moves of membrane vertices point by point, "
                             "it needs slip_metropolis and a membrane")
        classes, owners = None, None
        if slip_metropolis:
            classes, owners = (metropolis.point_classes(system) if slip_test == "point"
                               else (metropolis.slip_classes(system), None))
        if slip_substeps is None:
            if X is None:
                raise ValueError("MultirateStepper.create: give slip_substeps, or X for the automatic number")
            slip_substeps = (metropolis_slip_substeps(system, X, dt, classes, slip_test) if slip_metropolis
                             else multirate_slip_substeps(system, X, dt, fluid.kernel_width))
        if int(slip_substeps) != slip_substeps or slip_substeps < 2 or slip_substeps % 2:
            raise ValueError(f"slip_substeps = {slip_substeps!r}: must be an even integer ≥ 2")
        cls.check_solver(tolerance, max_iterations)
        explicit = ExplicitStepper.create(fluid, system, dt)
        finer = X is not None and mesh_finer_than_kernel(system, X, fluid.kernel_width)
        if fluid_solve is None:
            fluid_solve = system.slip == "normal" or finer
        if midpoint_interpolation is None:
            midpoint_interpolation = fluid_solve and finer
        if midpoint_interpolation and not fluid_solve:
            raise ValueError("midpoint_interpolation: interpolates the fluid solve's field, which this step does not take")
        return cls(fluid, explicit.dt, explicit.coefficients, system, tolerance=float(tolerance),
                   max_iterations=int(max_iterations), slip_substeps=int(slip_substeps),
                   fluid_corrections=int(fluid_corrections), midpoint_interpolation=bool(midpoint_interpolation),
                   fluid_solve=bool(fluid_solve), slip_metropolis=bool(slip_metropolis), slip_test=slip_test,
                   slip_classes=None if classes is None else jnp.asarray(classes),
                   slip_owners=None if owners is None else tuple(jnp.asarray(o) for o in owners))

    def init(self, X, u_hat=None) -> State:
        state = super().init(X, u_hat) if self.fluid_solve else ExplicitStepper.init(self, X, u_hat)
        return state._replace(slip_acceptance=jnp.ones((), jnp.float64)) if self.slip_metropolis else state

    def subcycle_slip(self, system, X, xi, keys, t, delta):
        """Explicit slip substeps of δt = ``delta`` with averaged noise, one per key (the key of the
        next draw), from X with the pending draw ``xi``, the forces of ``system`` (this step's, with
        its neighbour lists); returns (X, the last draw, the sum of the forces). Alone, without
        the fluid, they sample exp(−Ẽ/k_BT) with isotropic slip (examples/multirate_slip_alone.py)."""
        def substep(carry, key):
            X, xi, F_sum = carry
            F = system.forces(X, t)
            xi_next = jax.random.normal(key, X.shape)
            X, _ = self.slip_update(X, 0.5 * (xi + xi_next), F, delta, base=X)
            return (X, xi_next, F_sum + F), None

        (X, xi, F_sum), _ = jax.lax.scan(substep, (X, xi, jnp.zeros_like(X)), keys)
        return X, xi, F_sum

    def metropolis_substeps(self, system, X, keys, t, delta):
        """The Metropolis-adjusted substeps of δt = ``delta``, one per key, by class or point by
        point (``slip_test``); returns (X, the sum of the forces, the moves accepted)."""
        kT = self.fluid.kT
        if self.slip_test == "point":
            return metropolis.point_substeps(system, kT, delta, X, keys, self.slip_classes, self.slip_owners, t)
        return metropolis.substeps(system, kT, delta, X, keys, self.slip_classes, t)

    def draw_keys(self, key, next_key):
        """The keys of the slip draws 𝒩_0 … 𝒩_n of a step: fold_in(points key, j) for j < n, and
        for 𝒩_n the next step's 𝒩_0 key (the points key is the second half of split(key))."""
        points, next_points = jax.random.split(key)[1], jax.random.split(next_key)[1]
        keys = jax.vmap(lambda j: jax.random.fold_in(points, j))(jnp.arange(self.slip_substeps))
        return jnp.concatenate([keys, jax.random.fold_in(next_points, 0)[None]])

    def step(self, state: State, key, next_key=None) -> State:
        """One multirate step with the key of this step and the next (whose first slip draw ends
        this step's last substep)."""
        if next_key is None:
            raise ValueError("the multirate step needs the next step's key (sibm.integrator.advance passes it)")
        n, t = self.slip_substeps, state.step * self.dt
        delta = self.dt / n
        key_fluid = jax.random.split(key)[0]
        draws = self.draw_keys(key, next_key)
        system = self.system.with_neighbour_lists(state.X)  # built once, for the step's substeps
        if self.slip_metropolis:
            X, F_sum, accepted = self.metropolis_substeps(system, state.X, draws[: n // 2], t, delta)
        else:
            xi = jax.random.normal(draws[0], state.X.shape)
            X, xi, F_sum = self.subcycle_slip(system, state.X, xi, draws[1: n // 2 + 1], t, delta)
        stencil = make_stencil(X, self.fluid.grid, self.fluid.kernel_width)
        solver = None
        if self.fluid_solve:  # the midpoint solve linearizes at X_{n/2}, so its force is F(X_{n/2})
            F, minus_hessian = self.linearized_forces(X, t)
            u_next, dX_fluid, info = self.midpoint_fluid_update(
                state.u_hat, key_fluid, X, F, minus_hessian, stencil, lambda dX: self.system.forces(X + dX, t))
            solver = self.solver_stats(state, info.iterations, info.residual)
        else:
            u_next, dX_fluid = self.fluid_update(state.u_hat, key_fluid, F_sum / (n // 2), stencil)
        if self.slip_metropolis:
            X, _, more = self.metropolis_substeps(system, X + dX_fluid, draws[n // 2: n], t, delta)
            moves = self.slip_classes.shape[1] if self.slip_test == "point" else self.slip_classes.shape[0]
            acceptance = (accepted + more) / (n * moves)
            return State(u_next, X, state.step + 1, solver, acceptance)
        X, _, _ = self.subcycle_slip(system, X + dX_fluid, xi, draws[n // 2 + 1:], t, delta)
        return State(u_next, X, state.step + 1, solver)


def schemes() -> dict:
    """``time.scheme`` → the stepper class; each has ``scheme``, ``create(fluid, system, dt, **options)``,
    ``init`` and ``step``: the explicit step here and the Monte Carlo reference of :mod:`sibm.mc`
    (which builds on this module, hence imported here, when asked for)."""
    from sibm.mc import MonteCarloStepper

    return {cls.scheme: cls for cls in (ExplicitStepper, ImplicitStepper, MultirateStepper, MonteCarloStepper)}


def make_stepper(fluid: Fluid, system: ImmersedSystem, dt: float, scheme: str = "explicit", **options):
    """The step of ``scheme`` for this fluid and system at time step ``dt`` (the one place Δt
    enters), with the scheme's ``options`` (for "mc": step_size, leapfrog_steps, jitter,
    solute_step_size, dilation_step, X)."""
    known = schemes()
    if scheme not in known:
        raise ValueError(f"scheme = {scheme!r}: must be one of {tuple(known)}")
    return known[scheme].create(fluid, system, dt, **options)


def advance(stepper, state: State, key, n_steps: int) -> State:
    """``n_steps`` steps, each with ``fold_in(key, step)`` (and the next step's key)."""

    def body(_, s):
        return stepper.step(s, jax.random.fold_in(key, s.step), jax.random.fold_in(key, s.step + 1))

    return jax.lax.fori_loop(0, n_steps, body, state)


@partial(jit, static_argnames=("n_records", "record_every", "observe", "accumulate", "record_after"))
def simulate(stepper, state: State, key, n_records: int, record_every: int, observe: Callable,
             accumulate: Optional[Callable] = None, record_after: bool = False):
    """Record ``observe(stepper, state)`` at steps s₀, s₀ + k, …, s₀ + (n_records − 1)k
    (k = ``record_every``), advancing k steps after each record, all on the device; with
    ``record_after`` the k steps come first, so the records are at s₀ + k, …, s₀ + n_records k and
    the last is the final state.

    ``accumulate(stepper, state)``, if given, is summed over the same recorded states (for time
    averages of large fields, such as the modal temperatures). ``observe`` and ``accumulate`` are
    static: pass the same function objects to reuse the compiled program. Returns (final state,
    records, sum or None).
    """
    acc0 = None if accumulate is None else jax.tree_util.tree_map(jnp.zeros_like, accumulate(stepper, state))

    def body(carry, _):
        s, acc = carry
        if record_after:
            s = advance(stepper, s, key, record_every)
        record = observe(stepper, s)
        if accumulate is not None:
            acc = jax.tree_util.tree_map(jnp.add, acc, accumulate(stepper, s))
        if not record_after:
            s = advance(stepper, s, key, record_every)
        return (s, acc), record

    (state, acc), records = jax.lax.scan(body, (state, acc0), None, length=n_records)
    return state, records, acc


@partial(jit, static_argnames=("n_records", "record_every", "observe", "accumulate", "record_after"))
def simulate_batch(stepper, states: State, keys, n_records: int, record_every: int, observe: Callable,
                   accumulate: Optional[Callable] = None, record_after: bool = False):
    """:func:`simulate` of independent replicas, their states and keys stacked on a leading axis,
    as one vmapped program (the same stepper for all); the results are stacked likewise. Without
    neighbour lists: under ``vmap`` the ``lax.cond`` of their fallback evaluates both branches, so
    they would cost more than they save (docs/solutes.md)."""
    stepper = replace(stepper, system=stepper.system.without_neighbour_lists())
    return jax.vmap(lambda s, k: simulate(stepper, s, k, n_records, record_every, observe, accumulate, record_after))(
        states, keys)
