"""The SIBM time step (3.55)–(3.62), built once for a time step Δt by :func:`make_stepper`, and
blocks of steps fused under ``jit`` with ``lax.scan``.

One explicit step, from (ûⁿ, Xⁿ):
  1. Fⁿ = −∇_X Ẽ(Xⁿ)                                   (3.38)
  2. fⁿ = Λ Fⁿ + k_BT ∇_X·Λ                             (3.27), (3.32)–(3.34)
  3. û^{n+1}, Ω̂ⁿ from the exponential integrator       (3.52)–(3.60)
  4. X^{n+1} = Xⁿ + Γ[Ωⁿ] + Δt Υ⁻¹ Fⁿ + √(2 k_BT Δt Υ⁻¹) 𝒩  (3.61)–(3.62)
The energy and the slip mobility Υ⁻¹ come from the :class:`sibm.energy.ImmersedSystem`; this
module knows nothing of membranes or solutes.

Random numbers: the key of step n is ``fold_in(key, n)``, so a run is reproducible from its seed
and can be continued from any step bit for bit.
"""

from dataclasses import dataclass, field
from functools import partial
from typing import Callable, ClassVar, NamedTuple, Optional

import jax
import jax.numpy as jnp

from sibm.coupling import interpolate, make_stencil, spread
from sibm.energy import ImmersedSystem
from sibm.fluid import FluidCoefficients, draw_noise, fluid_coefficients, fluid_step
from sibm.grid import Grid, to_physical, to_spectral


class State(NamedTuple):
    """The dynamical state: fluid velocity (half spectrum), immersed points, step counter."""

    u_hat: jnp.ndarray  # (3, N, N, N//2+1) complex
    X: jnp.ndarray  # (M, 3)
    step: jnp.ndarray  # int scalar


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


def force_density(fluid: Fluid, system: ImmersedSystem, X, t):
    """fⁿ = Λ Fⁿ + k_BT ∇_X·Λ of (3.34) on the grid, shape (3, N, N, N) (the drift only when
    ``fluid.thermal``); also Fⁿ = −∇Ẽ(Xⁿ) and the stencil."""
    stencil = make_stencil(X, fluid.grid, fluid.kernel_width)
    F = system.forces(X, t)
    f = spread(stencil, F, fluid.grid, fluid.kT if fluid.thermal else None)
    return f, F, stencil


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ExplicitStepper:
    """The explicit step (3.55)–(3.62) at one Δt: ``init(X, u_hat)`` makes a :class:`State` and
    ``step(state, key)`` advances it (jax-md's ``(init_fn, apply_fn)`` pair, carried as one pytree
    so that ``jit`` traces its arrays instead of baking them in)."""

    scheme: ClassVar[str] = "explicit"
    fluid: Fluid = _static()
    dt: float = _static()
    coefficients: FluidCoefficients = None
    system: ImmersedSystem = None

    @classmethod
    def create(cls, fluid: Fluid, system: ImmersedSystem, dt: float):
        kT = fluid.kT if fluid.thermal else 0.0
        return cls(fluid, float(dt), fluid_coefficients(fluid.grid, fluid.rho, fluid.mu, kT, dt), system)

    def init(self, X, u_hat=None) -> State:
        """The immersed points at ``X`` (M, 3) in a fluid at rest, or with velocity ``u_hat``
        (for instance :func:`sibm.fluid.equilibrium_velocity`)."""
        if u_hat is None:
            u_hat = jnp.zeros((3,) + self.fluid.grid.spectral_shape, dtype=jnp.complex128)
        return State(u_hat, jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3), jnp.asarray(0, dtype=jnp.int64))

    def force_density(self, X, t):
        """:func:`force_density` of this step's fluid and system."""
        return force_density(self.fluid, self.system, X, t)

    def step(self, state: State, key) -> State:
        """One SIBM step (3.55)–(3.62) with the key of this step."""
        fluid, grid, dt = self.fluid, self.fluid.grid, self.dt
        f, F, stencil = self.force_density(state.X, state.step * dt)
        key_fluid, key_points = jax.random.split(key)
        noise = draw_noise(self.coefficients, key_fluid, grid) if fluid.thermal else None
        u_next, omega_hat = fluid_step(self.coefficients, state.u_hat, to_spectral(f, grid), noise)
        slip, slip_noise = self.system.slip_operators(state.X)
        X_next = state.X + interpolate(stencil, to_physical(omega_hat, grid), grid) + slip(F, dt)
        if fluid.thermal:
            X_next = X_next + slip_noise(jax.random.normal(key_points, state.X.shape), 2.0 * fluid.kT * dt)
        return State(u_next, X_next, state.step + 1)


def schemes() -> dict:
    """``time.scheme`` → the stepper class; each has ``scheme``, ``create(fluid, system, dt, **options)``,
    ``init`` and ``step``: the explicit step here and the Monte Carlo reference of :mod:`sibm.mc`
    (which builds on this module, hence imported here, when asked for)."""
    from sibm.mc import MonteCarloStepper

    return {cls.scheme: cls for cls in (ExplicitStepper, MonteCarloStepper)}


def make_stepper(fluid: Fluid, system: ImmersedSystem, dt: float, scheme: str = "explicit", **options):
    """The step of ``scheme`` for this fluid and system at time step ``dt`` (the one place Δt
    enters), with the scheme's ``options`` (for "mc": step_size, leapfrog_steps, jitter, X)."""
    known = schemes()
    if scheme not in known:
        raise ValueError(f"scheme = {scheme!r}: must be one of {tuple(known)}")
    return known[scheme].create(fluid, system, dt, **options)


def advance(stepper, state: State, key, n_steps: int) -> State:
    """``n_steps`` steps, each with ``fold_in(key, step)``."""

    def body(_, s):
        return stepper.step(s, jax.random.fold_in(key, s.step))

    return jax.lax.fori_loop(0, n_steps, body, state)


@partial(jax.jit, static_argnames=("n_records", "record_every", "observe", "accumulate", "record_after"))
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
