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
from functools import partial
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sibm.coupling import make_stencil
from sibm.integrator import State, make_stepper
from sibm.run import BlockRunner, DivergenceError


class StabilityEstimate(NamedTuple):
    dt: float  # the time step examined
    spectral_radius: float  # ρ(J) at dt
    stable: bool  # ρ ≤ 1 + tolerance
    fastest_rate: float  # μ_max at dt_max (1/ns); 0 when nothing restores the structure (dt_max = inf)
    dt_max: float  # largest stable Δt, 2/μ_max(Δt_max)


@jax.jit
def _step_jvp(deterministic, primals, tangents):
    """∂S(primals)·tangents for the deterministic step S: (û, X) ↦ (û′, X′) of ``deterministic``;
    one compiled program for every Δt (Δt is a leaf of the stepper)."""
    def S(u_hat, X):
        s = deterministic.step(deterministic.init(X, u_hat), jax.random.key(0))
        return s.u_hat, s.X

    return jax.jvp(S, primals, tangents)[1]


def _linearized_step(stepper, dt: float, X):
    """The linearization at (û = 0, X) of the deterministic step of ``stepper``'s scheme at ``dt``."""
    deterministic = make_stepper(replace(stepper.fluid, thermal=False), stepper.system, dt, stepper.scheme)
    u0 = jnp.zeros((3,) + stepper.fluid.grid.spectral_shape, dtype=jnp.complex128)
    primals = (u0, jnp.asarray(X))
    return (lambda v: _step_jvp(deterministic, primals, tuple(v))), primals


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

        displaced = _power_iteration(displacement, (start_X,), iterations)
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


class ImplicitMargins(NamedTuple):
    """Extreme eigenvalues x of the operators ½ a that the split implicit step inverts as I + ½ a
    (:class:`sibm.integrator.ImplicitStepper`): a = Δt M_f H in the fluid channel and
    a = δt Υ⁻¹H in a slip substep. A mode with x ≥ 0 is damped (amplification (1 − x)/(1 + x));
    one with x < 0, a saddle direction of the energy, grows by (1 + |x|)/(1 − |x|) per (sub)step
    and the step is singular at x = −1."""

    fluid_smallest: float
    fluid_largest: float
    slip_smallest: float
    slip_largest: float


DENSE_MARGINS = 300
"""Up to this many coordinates :func:`implicit_margins` uses dense eigenvalues."""

SMALLEST_END_SHIFT = 1.0
"""The shift c of the solve for the smallest eigenvalue x of ½a, found as that of ½a + cI: ARPACK's
relative convergence test is then relative to |x + c| instead of |x|, which near the zero modes
(x ≈ 0) asked for machine precision and took 15× the products (751 against 51 on the 642-vertex
vesicle with normal slip, fluid channel; docs/implicit.md). c = 1 makes it relative to the
distance from the singular x = −1."""


def _force_derivative(system, X, t, v):
    """−H(X)v, the derivative of the forces at (X, t) along v: a jvp, traced inside the jitted
    products below with X an argument (an eager ``jax.linearize`` compiled every primitive of the
    force on its own, 40 s of each build of a 162-vertex vesicle; X closed over was constant-folded)."""
    return jax.jvp(lambda Y: system.forces(Y, t), (X,), (v,))[1]


@jax.jit
def _fluid_margin_product(stepper, X, t, v):
    """−½ M_f H v, M_f the fluid channel's mobility over Δt at X (:func:`implicit_margins`)."""
    fluid = stepper.fluid_mobility(make_stencil(X, stepper.fluid.grid, stepper.fluid.kernel_width))
    return -0.5 * fluid(_force_derivative(stepper.system, X, t, v.reshape(X.shape))).reshape(-1)


@jax.jit
def _slip_margin_product(stepper, X, t, v):
    """B H B v with B = (½ δt Υ⁻¹)^½ at X (:func:`implicit_margins`)."""
    _, root = stepper.system.slip_operators(X)
    c = 0.5 * stepper.dt / stepper.slip_substeps
    return -root(_force_derivative(stepper.system, X, t, root(v.reshape(X.shape), c)), c).reshape(-1)


@jax.jit
def _slip_rate_product(system, X, t, v):
    """B H B v with B = (Υ⁻¹)^½ at X (:func:`fastest_slip_rate`)."""
    _, root = system.slip_operators(X)
    return -root(_force_derivative(system, X, t, root(v.reshape(X.shape), 1.0)), 1.0).reshape(-1)


CLASS_TRACE_PROBES = 32
"""Rademacher probes per class of Hutchinson's estimate in :func:`class_cubed_traces`."""


@jax.jit
def _class_cube_samples(system, X, t, masks, z):
    """zᵀA_c³z = (A_c z)ᵀA_c(A_c z) for each class c and probe z (``z``: classes × probes ×
    coordinates), A_c = P_c B H B P_c (:func:`class_cubed_traces`)."""
    def sample(mask, v):
        m = jnp.repeat(mask, X.shape[1])
        A = lambda u: m * _slip_rate_product(system, X, t, m * u)  # noqa: E731
        w = A(v)
        return w @ A(w)

    return jax.lax.map(lambda pair: jax.vmap(lambda v: sample(pair[0], v))(pair[1]), (masks, z))  # a class at a time


def class_cubed_traces(system, X, masks, t: float = 0.0, probes: int = CLASS_TRACE_PROBES,
                       dense_below: Optional[int] = None) -> np.ndarray:
    """tr(A_c³) for each class c (the rows of the 0/1 ``masks`` over the points), A_c = P_c B H B P_c
    with B = (Υ⁻¹)^½ at X (normal slip: the vertex normals at X) and P_c the class's coordinates:
    the sum of the cubed slip rates of the class's points with the others held, which sets the
    spread of a Metropolis-adjusted class move's log-ratio (:func:`sibm.metropolis.predicted_slip_acceptance`).
    Dense below ``dense_below`` coordinates (default ``DENSE_MARGINS``); otherwise Hutchinson's
    estimate, the mean of zᵀA_c³z over ``probes`` Rademacher vectors z of a fixed key."""
    X = jnp.asarray(X)
    masks = jnp.asarray(masks, jnp.float64)
    n = X.size
    if n <= (DENSE_MARGINS if dense_below is None else dense_below):
        BHB = np.asarray(jax.vmap(lambda v: _slip_rate_product(system, X, t, v))(jnp.eye(n)))
        traces = []
        for mask in np.asarray(masks):
            m = np.repeat(mask, X.shape[1])
            traces.append(float(np.sum(np.linalg.eigvalsh(m[:, None] * BHB * m[None, :]) ** 3)))
        return np.array(traces)
    z = jax.random.rademacher(jax.random.key(0), (masks.shape[0], probes, n), jnp.float64)
    return np.asarray(jnp.mean(_class_cube_samples(system, X, t, masks, z), axis=1))


@jax.jit
def _block_columns(system, X, t, masks):
    """B H B Σ_{i∈c} e_{i,d} for each class c and direction d: (classes, 3, points, 3)."""
    def columns(mask):
        return jax.vmap(lambda d: _slip_rate_product(
            system, X, t, (mask[:, None] * jnp.eye(3)[d]).reshape(-1)).reshape(X.shape))(jnp.arange(3))

    return jax.lax.map(columns, masks)


def point_cubed_traces(system, X, masks, t: float = 0.0) -> np.ndarray:
    """tr(A_ii³) for each point i of the point-by-point test (``masks`` of
    :func:`sibm.metropolis.point_classes`), which sets the spread of its own test: for a membrane
    vertex A_ii = B_i H_ii B_i, the 3×3 block of its slip rates with every other point held, H the
    Hessian of the terms with a local form (the first stage's energy), read off three products
    per class (exact: no element holds two movers of a class, so H_ij = 0 between them); for each
    solute, the class trace tr(A_c³) of the solutes' class under the other terms
    (:func:`class_cubed_traces`), its joint test's."""
    from sibm.metropolis import split_local

    X = jnp.asarray(X)
    masks = np.asarray(masks)
    n_v, n_p = system.n_membrane, system.n_solutes
    membrane = masks[: masks.shape[0] - (n_p > 0)]
    local, rest = split_local(system)
    columns = np.asarray(_block_columns(local, X, t, jnp.asarray(membrane, jnp.float64)))  # (classes, d, points, 3)
    traces = np.zeros(n_v + n_p)
    for c, mask in enumerate(membrane):
        points = np.flatnonzero(mask)
        blocks = np.transpose(columns[c][:, points, :], (1, 2, 0))  # (movers, 3, 3), column d = A e_d
        traces[points] = np.sum(np.linalg.eigvalsh(0.5 * (blocks + np.transpose(blocks, (0, 2, 1)))) ** 3, axis=1)
    if n_p:
        traces[n_v:] = class_cubed_traces(rest, X, masks[-1:], t)[0]
    return traces


def implicit_margins(stepper, X, t: float = 0.0, tolerance: float = 1e-3, dense_below: Optional[int] = None
                     ) -> ImplicitMargins:
    """:class:`ImplicitMargins` at X by ARPACK (``scipy.sparse.linalg``) on the operators, applied
    by jitted JAX products. The slip operator is symmetrized as B H B with B = (½ δt Υ⁻¹)^½ (same
    nonzero eigenvalues); the fluid one is not symmetric in the coordinates (its eigenvalues are
    real, those of the symmetric M_f^½ H M_f^½), so its extremes come from the non-symmetric
    solver and are rounded to their real parts. The largest ends are found to relative
    ``tolerance``, the smallest, which lie near the zero modes, to ``tolerance`` relative to |x + 1|: the
    solve runs on the operator + I (:data:`SMALLEST_END_SHIFT`), where x = −1 is singular. Below
    ``dense_below`` coordinates (default ``DENSE_MARGINS``) the operators are formed densely instead."""
    from scipy.sparse.linalg import LinearOperator, eigs, eigsh

    X = jnp.asarray(X)
    n = X.size
    fluid_op = partial(_fluid_margin_product, stepper, X, t)
    slip_op = partial(_slip_margin_product, stepper, X, t)

    if n <= (DENSE_MARGINS if dense_below is None else dense_below):  # ARPACK wants n ≫ k = 1
        extremes = []
        for f in (fluid_op, slip_op):
            eig = np.linalg.eigvals(np.stack([np.asarray(f(jnp.eye(n)[i])) for i in range(n)], axis=1)).real
            extremes += [float(eig.min()), float(eig.max())]
        return ImplicitMargins(*extremes)
    start = np.random.default_rng(0).normal(size=n)

    def extreme(f, solver, which, shift=0.0):
        """The eigenvalue ``which`` of f, solved on f + shift I."""
        matvec = lambda v: np.asarray(f(jnp.asarray(v, dtype=jnp.float64))) + shift * v  # noqa: E731
        value = solver(LinearOperator((n, n), matvec=matvec, dtype=np.float64), k=1, which=which, tol=tolerance,
                       v0=start, return_eigenvectors=False)[0]
        return float(np.real(value)) - shift

    fluid_ends = extreme(fluid_op, eigs, "SR", SMALLEST_END_SHIFT), extreme(fluid_op, eigs, "LR")
    slip_ends = extreme(slip_op, eigsh, "SA", SMALLEST_END_SHIFT), extreme(slip_op, eigsh, "LA")
    return ImplicitMargins(*fluid_ends, *slip_ends)


def fastest_slip_rate(system, X, t: float = 0.0, tolerance: float = 1e-3, dense_below: Optional[int] = None) -> float:
    """μ = the largest eigenvalue modulus of Υ⁻¹H(X) (H the Hessian of Ẽ, Υ⁻¹ the slip mobility at
    X, for normal slip (1/γ) n nᵀ with the vertex normals at X), by ARPACK on the symmetric B H B
    with B = (Υ⁻¹)^½ (dense below ``dense_below`` coordinates, default ``DENSE_MARGINS``)."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    X = jnp.asarray(X)
    n = X.size
    op = partial(_slip_rate_product, system, X, t)
    if n <= (DENSE_MARGINS if dense_below is None else dense_below):
        return float(np.abs(np.linalg.eigvalsh(np.asarray(jax.vmap(op)(jnp.eye(n))))).max())
    matvec = LinearOperator((n, n), matvec=lambda v: np.asarray(op(jnp.asarray(v, dtype=jnp.float64))), dtype=np.float64)
    start = np.random.default_rng(0).normal(size=n)
    return float(abs(eigsh(matvec, k=1, which="LM", tol=tolerance, v0=start, return_eigenvectors=False)[0]))
