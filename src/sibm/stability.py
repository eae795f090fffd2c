"""Linear stability of the explicit SIBM step (3.52)–(3.62) for a configuration.

The deterministic step S: (û, X) ↦ (û′, X′) is linearized exactly at (û = 0, X) by
``jax.linearize`` (Hessian–vector products of the energy, spreading, the fluid's integrated
response and interpolation all included). Two power iterations follow:

- on J = ∂S: its spectral radius ρ(J). Rigid motions give eigenvalue 1; the step is linearly
  stable when ρ ≤ 1 (to the iteration's tolerance) and a mode grows like ρⁿ otherwise.
- on δX ↦ δX − δX′(δû = 0, δX): the structure's displacement per step without fluid memory. Its
  largest eigenvalue modulus is Δt μ_max, μ_max the fastest relaxation rate of the configuration
  (slip and the fluid's integrated response over the step). An explicit update of a relaxation at
  rate μ is stable for μΔt < 2, so Δt_max ≈ 2/μ_max; μ depends on Δt through the fluid's response
  over a step, so the estimate is iterated to a fixed point Δt = 2/μ_max(Δt). (On I − J the fluid's
  own modes, with eigenvalues 1 − a_k ≤ 1, would mask soft structures.)

A smooth initial configuration can hide the stiffness that thermal roughness brings: once a
membrane's vertices have moved normally by a fraction of their spacing, the vertex normals tilt
and normal-only slip feels the stiff in-plane shear, and the fast rate grows by an order of
magnitude within a few steps. :func:`probe_stability` therefore runs a short thermal probe from
the initial state under the run guard and estimates again where it ends (docs/stability.md).
A roughened configuration is not at an energy minimum, so ρ(J) there may exceed 1 slightly from
physical relaxation away from a saddle; its verdict is the rate criterion Δt ≤ Δt_max.
"""

from dataclasses import replace
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sibm.integrator import State, make_stepper
from sibm.run import BlockRunner, DivergenceError


class StabilityEstimate(NamedTuple):
    dt: float  # the time step examined
    spectral_radius: float  # ρ(J) at dt
    stable: bool  # ρ ≤ 1 + tolerance
    fastest_rate: float  # μ_max at dt_max (1/ns); 0 when nothing restores the structure (dt_max = inf)
    dt_max: float  # largest stable Δt, 2/μ_max(Δt_max)


def _linearized_step(stepper, dt: float, X):
    """The linearization at (û = 0, X) of the deterministic step of ``stepper``'s scheme at ``dt``."""
    deterministic = make_stepper(replace(stepper.fluid, thermal=False), stepper.system, dt, stepper.scheme)
    u0 = jnp.zeros((3,) + stepper.fluid.grid.spectral_shape, dtype=jnp.complex128)
    key = jax.random.key(0)

    def S(u_hat, X):
        s = deterministic.step(State(u_hat, X, jnp.asarray(0, dtype=jnp.int64)), key)
        return s.u_hat, s.X

    _, jvp = jax.linearize(S, u0, jnp.asarray(X))
    return jax.jit(lambda v: jvp(*v)), (u0, jnp.asarray(X))


def _norm(v):
    return jnp.sqrt(sum(jnp.sum(jnp.abs(x) ** 2) for x in v))


def _power_iteration(apply, v, iterations, tail=20):
    """Largest eigenvalue modulus of a linear map of pytrees (geometric mean of the last growths)."""
    v = tuple(x / _norm(v) for x in v)
    logs = []
    for _ in range(iterations):
        w = apply(v)
        growth = float(_norm(w))
        if growth == 0.0:
            return 0.0
        logs.append(np.log(growth))
        v = tuple(x / growth for x in w)
    return float(np.exp(np.mean(logs[-tail:])))


def estimate_stability(stepper, X, iterations: int = 150, tolerance: float = 1e-3, refinements: int = 3,
                       seed: int = 0) -> StabilityEstimate:
    """ρ(J) at ``stepper.dt`` and the estimate Δt_max for the configuration ``X`` (the step is
    rebuilt by :func:`sibm.integrator.make_stepper` for each Δt tried)."""
    def at(dt):
        return _linearized_step(stepper, float(dt), X)

    rng = np.random.default_rng(seed)
    dt0 = stepper.dt
    J, (u0, X0) = at(dt0)
    start_u = jnp.asarray(rng.normal(size=u0.shape) + 1j * rng.normal(size=u0.shape)) * 1e-3
    start_X = jnp.asarray(rng.normal(size=X0.shape))
    radius = _power_iteration(J, (start_u, start_X), iterations)
    dt_max, rate = dt0, np.inf
    for _ in range(refinements):
        J_try, _ = at(dt_max)

        def displacement(v, J_try=J_try):
            (dX,) = v
            return (dX - J_try((jnp.zeros_like(u0), dX))[1],)

        displaced = _power_iteration(jax.jit(displacement), (start_X,), iterations)
        if not displaced > 1e-12:  # no restoring force here (free solutes): the structure sets no limit
            return StabilityEstimate(float(dt0), radius, bool(radius <= 1.0 + tolerance), 0.0, np.inf)
        rate = displaced / dt_max
        dt_max = 2.0 / rate
    return StabilityEstimate(float(dt0), radius, bool(radius <= 1.0 + tolerance), float(rate), float(dt_max))


class ProbeResult(NamedTuple):
    steps: int  # thermal steps run from the initial state
    estimate: Optional[StabilityEstimate]  # at the configuration reached; None when the probe diverged
    divergence: Optional[str]  # the guard's message when it diverged

    @property
    def stable(self) -> bool:
        """The probe ran and Δt is within the rate limit Δt_max where it ended."""
        return self.estimate is not None and self.estimate.dt <= self.estimate.dt_max


def probe_stability(stepper, state: State, key, n_steps: int, status: Optional[Callable] = None,
                    messages: Sequence[str] = (), **options) -> ProbeResult:
    """Run ``n_steps`` steps of the full (thermal) scheme from ``state``, checking the run guard
    ``status`` (with its ``messages``, as in :class:`sibm.run.BlockRunner`) after every step, then
    :func:`estimate_stability` (with ``options``) at the configuration reached."""
    runner = BlockRunner(stepper, key, lambda st, s: {}, 1, status, messages)
    try:
        result = runner(state, n_steps)
    except DivergenceError as error:
        return ProbeResult(n_steps, None, str(error))
    return ProbeResult(n_steps, estimate_stability(stepper, result.state.X, **options), None)
