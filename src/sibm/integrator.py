"""The SIBM time step (3.55)–(3.62) and blocks of steps fused under ``jit`` with ``lax.scan``.

One step, from (ûⁿ, Xⁿ):
  1. Fⁿ = −∇_X Ẽ(Xⁿ)                                   (3.38), zero when no force is given
  2. fⁿ = Λ Fⁿ + k_BT ∇_X·Λ                             (3.27), (3.32)–(3.34)
  3. û^{n+1}, Ω̂ⁿ from the exponential integrator       (3.52)–(3.60)
  4. X^{n+1} = Xⁿ + Γ[Ωⁿ] + Δt Υ⁻¹ Fⁿ + √(2 k_BT Δt Υ⁻¹) 𝒩  (3.61)–(3.62)
Υ⁻¹ is 1/γ_k per point (``slip_mobility``, 0 for no slip): isotropic, as in the paper, or for the
membrane vertices normal-only, γ_k⁻¹ n_k n_kᵀ (§2), with n_k the area-weighted vertex normal.
For that mobility the Itô drift k_BT ∇_X·Υ⁻¹ vanishes (docs/coupling.md), so the noise
γ_k^{−½} n_k (n_k·𝒩) is all the fluctuation–dissipation balance needs.

Random numbers: the key of step n is ``fold_in(key, n)``, so a run is reproducible from its seed
and can be continued from any step bit for bit.
"""

from dataclasses import dataclass
from functools import partial
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from sibm.coupling import interpolate, make_stencil, spread
from sibm.fluid import FluidCoefficients, draw_noise, fluid_step, pressure_hat
from sibm.grid import Grid, to_physical, to_spectral
from sibm.mesh import vertex_normals

SLIP_MODELS = ("isotropic", "normal")


class State(NamedTuple):
    """The dynamical state: fluid velocity (half spectrum), immersed points, step counter."""

    u_hat: jnp.ndarray  # (3, N, N, N//2+1) complex
    X: jnp.ndarray  # (M, 3)
    step: jnp.ndarray  # int scalar


class Model(NamedTuple):
    """The arrays a step needs (a pytree, traced by ``jit``)."""

    fluid: FluidCoefficients
    slip_mobility: jnp.ndarray  # (M,) Υ⁻¹ = 1/γ_k per point
    force_params: Any = None  # passed to ``Setup.force``


@dataclass(frozen=True)
class Setup:
    """The static description of a step (hashable; changing it recompiles).

    ``force(X, force_params, t) -> F`` gives the Lagrangian forces −∇Ẽ at time t (for instance a
    :class:`sibm.model.System`), or ``None`` for free points.
    ``thermal`` switches the fluid noise, the Lagrangian noise and the drift field together.
    ``slip`` is "isotropic" or "normal"; "normal" needs a ``force`` with a membrane (a
    :class:`sibm.model.System`) and applies to its vertices, the solutes keeping isotropic slip.
    """

    grid: Grid
    dt: float
    kT: float
    kernel_width: float
    thermal: bool = True
    force: Optional[Callable] = None
    slip: str = "isotropic"

    def __post_init__(self):
        if self.slip not in SLIP_MODELS:
            raise ValueError(f"slip = {self.slip!r}: must be one of {SLIP_MODELS}")
        if self.slip == "normal" and not getattr(self.force, "n_membrane", 0):
            raise ValueError("slip = 'normal' needs a membrane (a sibm.model.System force with n_membrane > 0)")


def initial_state(grid: Grid, X, u_hat=None) -> State:
    """The immersed points at ``X`` (M, 3) in a fluid at rest, or with velocity ``u_hat``
    (for instance :func:`sibm.fluid.equilibrium_velocity`)."""
    if u_hat is None:
        u_hat = jnp.zeros((3,) + grid.spectral_shape, dtype=jnp.complex128)
    return State(u_hat, jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3), jnp.asarray(0, dtype=jnp.int64))


def forces(setup: Setup, model: Model, X, t):
    """Fⁿ of (3.38) at time t, zero for free points."""
    if setup.force is None:
        return jnp.zeros_like(X)
    return setup.force(X, model.force_params, t)


def force_density(setup: Setup, model: Model, X, t):
    """fⁿ = Λ Fⁿ + k_BT ∇_X·Λ of (3.34) on the grid, shape (3, N, N, N); also returns Fⁿ and the stencil."""
    stencil = make_stencil(X, setup.grid, setup.kernel_width)
    F = forces(setup, model, X, t)
    f = spread(stencil, F, setup.grid, setup.kT if setup.thermal else None)
    return f, F, stencil


def pressure_field(setup: Setup, model: Model, state: State):
    """The pressure p_m of (3.49) from the deterministic force density fⁿ, shape (N, N, N)."""
    f, _, _ = force_density(setup, model, state.X, state.step * setup.dt)
    p_hat = pressure_hat(model.fluid, to_spectral(f, setup.grid), setup.grid.h)
    return to_physical(p_hat[None], setup.grid)[0]


def step(setup: Setup, model: Model, state: State, key) -> State:
    """One SIBM step (3.55)–(3.62) with the key of this step."""
    grid = setup.grid
    f, F, stencil = force_density(setup, model, state.X, state.step * setup.dt)
    f_hat = to_spectral(f, grid)
    key_fluid, key_points = jax.random.split(key)
    noise = draw_noise(model.fluid, key_fluid, grid) if setup.thermal else None
    u_next, omega_hat = fluid_step(model.fluid, state.u_hat, f_hat, noise)
    omega = to_physical(omega_hat, grid)
    mobility = model.slip_mobility[:, None]
    project = _slip_projection(setup, model, state.X)
    X_next = state.X + interpolate(stencil, omega, grid) + setup.dt * mobility * project(F)
    if setup.thermal:
        normal = jax.random.normal(key_points, state.X.shape)
        X_next = X_next + jnp.sqrt(2.0 * setup.kT * setup.dt * mobility) * project(normal)
    return State(u_next, X_next, state.step + 1)


def _slip_projection(setup: Setup, model: Model, X):
    """v ↦ v (isotropic slip) or, on the membrane vertices, v ↦ n (n·v) (normal slip)."""
    if setup.slip == "isotropic":
        return lambda v: v
    n_membrane = setup.force.n_membrane
    normals = vertex_normals(X[:n_membrane], model.force_params.mesh)

    def project(v):
        along = jnp.sum(normals * v[:n_membrane], axis=-1, keepdims=True)
        return v.at[:n_membrane].set(normals * along)

    return project


def advance(setup: Setup, model: Model, state: State, key, n_steps: int) -> State:
    """``n_steps`` steps, each with ``fold_in(key, step)``."""

    def body(_, s):
        return step(setup, model, s, jax.random.fold_in(key, s.step))

    return jax.lax.fori_loop(0, n_steps, body, state)


@partial(jax.jit, static_argnames=("setup", "n_records", "record_every", "observe", "accumulate", "record_after"))
def simulate(setup: Setup, model: Model, state: State, key, n_records: int, record_every: int,
             observe: Callable, accumulate: Optional[Callable] = None, record_after: bool = False):
    """Record ``observe(state)`` at steps s₀, s₀ + k, …, s₀ + (n_records − 1)k (k = ``record_every``),
    advancing k steps after each record, all on the device; with ``record_after`` the k steps come
    first, so the records are at s₀ + k, …, s₀ + n_records k and the last is the final state.

    ``accumulate(state)``, if given, is summed over the same recorded states (for time averages
    of large fields, such as the modal temperatures). Returns (final state, records, sum or None).
    """
    acc0 = None if accumulate is None else jax.tree_util.tree_map(jnp.zeros_like, accumulate(state))

    def body(carry, _):
        s, acc = carry
        if record_after:
            s = advance(setup, model, s, key, record_every)
        record = observe(s)
        if accumulate is not None:
            acc = jax.tree_util.tree_map(jnp.add, acc, accumulate(s))
        if not record_after:
            s = advance(setup, model, s, key, record_every)
        return (s, acc), record

    (state, acc), records = jax.lax.scan(body, (state, acc0), None, length=n_records)
    return state, records, acc
