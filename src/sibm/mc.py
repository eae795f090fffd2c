"""Exact Monte Carlo sampling of the immersed points' equilibrium, exp(−Ẽ(X)/k_BT), with no fluid.

The SIBM dynamics (3.55)–(3.62) must have the Gibbs distribution of Ẽ (3.37) as the stationary
distribution of the positions X; this module samples that distribution directly, so it is the
reference every equilibrium number of a run is checked against.

Kernel. Hybrid (Hamiltonian) Monte Carlo on all M points at once, X of shape (M, 3): momenta
p ~ 𝒩(0, I) (identity mass, in units where the potential is U = Ẽ/k_BT, so that the step size ε
is a length in nm), L leapfrog steps of size ε, and a Metropolis test on the change of
H = U + |p|²/2. The leapfrog map is volume preserving and reversible, so the test makes the chain
exact (detailed balance w.r.t. exp(−Ẽ/k_BT)) for any ε and L; a proposal whose H is not finite
is rejected. With ``jitter`` > 0 each move draws its step size uniformly from ε(1 ± jitter),
independently of X (still exact, Neal 2011 §5.4); this breaks the resonances of a fixed ε L with
the periods of stiff harmonic modes. Measured on 20 identical springs (ε in units of
(k_BT/2K)^½, effective samples of |X_k − X_j|² per 1000 gradient evaluations, jitter 0 / 0.2 /
0.5): ε = 1, L = 3 is a leapfrog half-turn, which with jitter 0 never changes |X_k − X_j| at all
(0.1 / 14 / 32); ε = 0.5, L = 12 is nearly a full turn (2.3 / 15 / 20); off resonance, ε = 0.5,
L = 10, jitter costs a little (52 / 37 / 21). MALA is the case L = 1 (a Langevin proposal of time step
ε²/2). The energy and its gradient are ``system.energy`` and its exact ``jax.grad``; a move costs
L + 1 gradient evaluations (the first at the current X, which a ``(X, key)`` kernel cannot cache).

Why HMC and not MALA. Measured (2-core CPU, 60 000 gradient evaluations per chain, ε tuned to an
acceptance of 0.6 or 0.8, the better one shown): effective samples per 1000 gradient evaluations
of σA (membranes) or of one spring's |X_k − X_j|² (20 dimers), counting the L + 1 evaluations of
a move (in brackets L, as if the first were cached, which favours MALA most):

==========================================  ===========  ===========  ===========  ===========
problem                                     MALA (L=1)   HMC L=3      HMC L=10     HMC L=30
==========================================  ===========  ===========  ===========  ===========
20 dimer springs (Gaussian)                 107 (213)    167 (223)    17 (19)      6.7 (6.9)
42-vertex membrane, tension only            8.0 (16)     16 (21)      26 (28)      13 (13)
42 vertices, tension + bending + shear      0.9 (1.7)    2.9 (3.8)    10 (11)      16 (17)
==========================================  ===========  ===========  ===========  ===========

(bending κ_b = 5e6, shear κ_s = 1e5, R₀ = 35 nm; at 162 vertices with κ_s = 1e6: 0.6, 2.7, 4.5,
2.6 for L = 10, 30, 60, 120.) The area is the membrane's slow variable: a Langevin proposal moves
it diffusively, in steps limited by the stiffest (shape) modes, while a trajectory of length εL
moves it ballistically; the more the stiff shape modes (bending, shear, finer meshes) separate
from it, the larger HMC's advantage (3× over MALA with tension alone, 1.8× over a MALA that
caches its gradient; 18× and 10× with bending and shear). MALA wins only where the observed mode
is itself the stiffest one (the springs). The default L = 10; raise it for finer or stiffer
membranes (L = 60 at 162 vertices).

Step size. :func:`default_step_size` takes the largest curvature λ_max of Ẽ at the initial X,
from a power iteration on the Hessian–vector product ``jax.jvp(jax.grad(Ẽ))``, and returns
ε = c·(k_BT/λ_max)^½ with c = :data:`STEP_FACTOR` = 0.5. The leapfrog is unstable on a mode of
curvature λ for ε(λ/k_BT)^½ > 2; c = 0.5 gives acceptance rates near 0.8 for smooth energies (the
tuned ε is 0.9–1.25 times it for the springs and for bending + shear). The curvature is measured
at one X: a membrane under tension alone folds its triangles in equilibrium, where the area
energy has kinks (|a × b| at zero area) and the largest curvature is 8.5× that of the initial
sphere; there the tuned ε is 0.35 times the default. :func:`tune_step_size` adapts ε by pilot
runs to an acceptance target (0.8), after which a chain at the fixed ε is exact; check the
acceptance of a run with :func:`acceptance_rate`.

:class:`MonteCarloStepper` wraps the kernel in the interface of
:class:`sibm.integrator.ExplicitStepper` (``create``, ``init``, ``step``, ``force_density``) so
that a run can use it as a scheme (``time.scheme = "mc"``): one step is one HMC move of X, the
fluid is not sampled (û = 0 throughout) and the "time" of step n is n·Δt, a sample index.
"""

from dataclasses import dataclass, field
from functools import partial
from typing import Callable, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sibm.energy import ImmersedSystem
from sibm.fluid import FluidCoefficients, fluid_coefficients
from sibm.integrator import Fluid, State, force_density
from sibm.metropolis import accepts

STEP_FACTOR = 0.5
"""c of the default step size ε = c·(k_BT/λ_max)^½ (acceptance near 0.8 on smooth energies)."""

LEAPFROG_STEPS = 10
"""Default L."""

JITTER = 0.2
"""Default relative spread of the step size, ε(1 ± jitter)."""

TARGET_ACCEPTANCE = 0.8
"""Acceptance rate that :func:`tune_step_size` aims at."""


def _check_settings(leapfrog_steps: int, jitter: float):
    if int(leapfrog_steps) != leapfrog_steps or leapfrog_steps < 1:
        raise ValueError(f"leapfrog_steps = {leapfrog_steps!r}: must be an integer ≥ 1")
    if not 0.0 <= jitter < 1.0:
        raise ValueError(f"jitter = {jitter!r}: must be in [0, 1)")


def hmc_kernel(energy: Callable, kT: float, step_size, leapfrog_steps: int = LEAPFROG_STEPS,
               jitter: float = JITTER, step_scale=None, allowed: Callable = None) -> Callable:
    """One exact HMC move for the density exp(−energy(X)/kT): a pure ``(X, key) -> (X_new,
    accepted)``, ``energy(X) -> scalar``. ``leapfrog_steps`` = 1 is MALA. ``step_scale`` (M,)
    multiplies the step of each point (the leapfrog of the variables X_i/s_i with identity mass, a
    constant linear change of variables, so the chain stays exact); None is 1 for all.
    ``allowed(X) -> bool`` restricts the density to a set A: a proposal outside A is rejected,
    which is the Metropolis test for exp(−energy/kT)·1_A (the chain must start in A)."""
    _check_settings(leapfrog_steps, jitter)
    potential = jax.value_and_grad(lambda X: energy(X) / kT)
    scale = 1.0 if step_scale is None else jnp.asarray(step_scale, dtype=jnp.float64)[:, None]

    def kernel(X, key):
        key_p, key_eps, key_accept = jax.random.split(key, 3)
        U0, g = potential(X)
        p0 = jax.random.normal(key_p, X.shape, X.dtype)
        eps = scale * step_size * (1.0 + jitter * jax.random.uniform(key_eps, (), X.dtype, -1.0, 1.0))

        def leapfrog(_, carry):  # p is half a step behind x: drift, then a full kick
            x, p, _, _ = carry
            x = x + eps * p
            U, g = potential(x)
            return x, p - eps * g, U, g

        x, p, U1, g = jax.lax.fori_loop(0, leapfrog_steps, leapfrog, (X, p0 - 0.5 * eps * g, U0, g))
        p = p + 0.5 * eps * g  # the last kick was a half one
        accepted = accepts((U0 + 0.5 * jnp.sum(p0**2)) - (U1 + 0.5 * jnp.sum(p**2)), key_accept)
        if allowed is not None:
            accepted = accepted & allowed(x)
        return jnp.where(accepted, x, X), accepted

    return kernel


DILATION_FACTOR = 2.0
"""c of the default dilation step δ = c·f''(0)^{-½} (:func:`default_dilation_step`)."""


def dilation_kernel(energy: Callable, kT: float, dilation_step, allowed: Callable = None) -> Callable:
    """One exact dilation move for exp(−energy(X)/kT): ``(X, key) -> (X_new, accepted)``.

    All M points are scaled about their centroid c, X' = c + λ(X − c), with ln λ uniform in
    (−δ, δ), a proposal symmetric in ln λ. The map keeps c and scales the 3(M − 1) relative
    coordinates, so its Jacobian is λ^{3(M−1)} and the Metropolis ratio is
    λ^{3(M−1)} exp(−ΔẼ/k_BT). The membrane's area is its slow variable under HMC (docs/mc.md);
    bending (2.4) and shear (2.9) are scale invariant (2.11), so this move changes only the
    tension, the scale-entropy term and the solutes' wall energy, and large moves are accepted.
    ``allowed`` restricts the density to a set as in :func:`hmc_kernel`."""

    def kernel(X, key):
        key_scale, key_accept = jax.random.split(key)
        log_scale = dilation_step * jax.random.uniform(key_scale, (), X.dtype, -1.0, 1.0)
        center = jnp.mean(X, axis=0)
        Y = center + jnp.exp(log_scale) * (X - center)
        accepted = accepts(3 * (X.shape[0] - 1) * log_scale - (energy(Y) - energy(X)) / kT, key_accept)
        if allowed is not None:
            accepted = accepted & allowed(Y)
        return jnp.where(accepted, Y, X), accepted

    return kernel


@jax.jit
def _dilation_curvature(system: ImmersedSystem, X, t, kT):
    M = X.shape[0]
    center = jnp.mean(X, axis=0)

    def f(log_scale):  # −ln of the density of ln λ along the dilation of X
        return system.energy(center + jnp.exp(log_scale) * (X - center), t) / kT - 3 * (M - 1) * log_scale

    return jax.grad(jax.grad(f))(0.0)


def default_dilation_step(system: ImmersedSystem, X, kT: float, t: float = 0.0,
                          factor: float = DILATION_FACTOR) -> float:
    """δ = factor·f''(0)^{-½}: f(ℓ) = Ẽ(c + e^ℓ(X − c))/k_BT − 3(M − 1)ℓ is minus the log density
    of ln λ for the dilations of X (:func:`dilation_kernel`), so f''^{-½} is the width of that
    density where it is locally Gaussian (for tension alone, f'' = 4σA/k_BT)."""
    X = jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3)
    curvature = float(_dilation_curvature(system, X, t, kT))
    if not np.isfinite(curvature) or curvature <= 0:
        raise ValueError(f"the energy along the dilation of X has curvature {curvature!r}: no default "
                         "dilation step, give dilation_step (0 turns the move off)")
    return factor / float(np.sqrt(curvature))


def sample(kernel: Callable, X, key, n_steps: int, observe: Callable = lambda X: X):
    """``n_steps`` moves of ``kernel`` from X with keys ``fold_in(key, i)``: returns (final X,
    ``observe(X)`` after every move stacked, accepted flags (n_steps,)). Jit it by closing over
    the kernel: ``jax.jit(lambda X, key: sample(kernel, X, key, n))``."""

    def body(X, i):
        X, accepted = kernel(X, jax.random.fold_in(key, i))
        return X, (observe(X), accepted)

    X, (records, accepted) = jax.lax.scan(body, X, jnp.arange(n_steps))
    return X, records, accepted


def hmc_sampler(energy: Callable, kT: float, moves: int, leapfrog_steps: int = LEAPFROG_STEPS,
                jitter: float = JITTER, observe: Callable = lambda X: None, step_scale=None) -> Callable:
    """A compiled block of ``moves`` HMC moves with the step size as an argument:
    ``(X, key, step_size) -> (X, records, accepted)`` as :func:`sample`. One program serves the
    pilot runs of :func:`tune_step_size` and the chain after them (call it block after block,
    with a fresh key each)."""
    _check_settings(leapfrog_steps, jitter)

    @jax.jit
    def run(X, key, step_size):
        return sample(hmc_kernel(energy, kT, step_size, leapfrog_steps, jitter, step_scale), X, key, moves, observe)

    return run


def tune_step_size(sampler: Callable, X, key, step_size, target: float = TARGET_ACCEPTANCE, rounds: int = 20):
    """Pilot runs that adapt ε to the acceptance ``target``: ``rounds`` blocks of an
    :func:`hmc_sampler` from X (each continuing the last), with log ε += 2(rate − target) after
    each. Returns (ε, final X). The chain is exact only at a fixed ε: start a new chain with the
    result (the pilot runs also serve as its equilibration)."""
    X, eps = jnp.asarray(X, dtype=jnp.float64), float(step_size)
    for i in range(rounds):
        X, _, accepted = sampler(X, jax.random.fold_in(key, i), eps)
        eps *= float(np.exp(2.0 * (float(jnp.mean(accepted)) - target)))
    return eps, X


def _power_iteration(energy: Callable, X, v, iterations: int):
    """|Rayleigh quotient| of the Hessian of ``energy`` at X after ``iterations`` power steps from v."""
    grad = jax.grad(energy)

    def hvp(v):
        return jax.jvp(grad, (X,), (v,))[1]

    def body(_, v):
        w = hvp(v)
        return w / jnp.linalg.norm(w)

    v = jax.lax.fori_loop(0, iterations, body, v / jnp.linalg.norm(v))
    return jnp.abs(jnp.vdot(v, hvp(v)))


POWER_ITERATIONS = 100


def _start_vector(X, seed):
    X = jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3)
    return X, jax.random.normal(jax.random.key(seed), X.shape, X.dtype)


def largest_curvature(energy: Callable, X, iterations: int = POWER_ITERATIONS, seed: int = 0) -> float:
    """λ_max, the largest |eigenvalue| of the Hessian of ``energy(X)`` at X (M, 3), by power
    iteration on the Hessian–vector product ``jax.jvp(jax.grad(energy))`` from a random start."""
    X, v = _start_vector(X, seed)
    return float(jax.jit(lambda X, v: _power_iteration(energy, X, v, iterations))(X, v))


@partial(jax.jit, static_argnames="iterations")
def _system_curvature(system: ImmersedSystem, X, t, v, iterations: int):
    return _power_iteration(lambda Y: system.energy(Y, t), X, v, iterations)


def default_step_size(system: ImmersedSystem, X, kT: float, t: float = 0.0, factor: float = STEP_FACTOR,
                      iterations: int = POWER_ITERATIONS) -> float:
    """ε = factor·(k_BT/λ_max)^½ in nm, λ_max the largest |Hessian eigenvalue| of Ẽ at (X, t)
    (:func:`largest_curvature`; compiled once per system structure)."""
    X, v = _start_vector(X, 0)
    lam = float(_system_curvature(system, X, t, v, iterations))
    if not np.isfinite(lam) or lam <= 0:
        raise ValueError(f"the energy has curvature {lam!r} at X: no default step size, give step_size")
    return factor * float(np.sqrt(kT / lam))


def _static(**kw):
    return field(metadata=dict(static=True), **kw)


class Acceptance(NamedTuple):
    """Whether (or how often) each part of a Monte Carlo step was accepted."""

    hmc: jax.Array
    dilation: jax.Array  # False (0) when the step has no dilation move


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class MonteCarloStepper:
    """Exact sampling of exp(−Ẽ/k_BT) behind the stepper interface of
    :class:`sibm.integrator.ExplicitStepper`: ``step(state, key)`` is one HMC move of X at time
    ``state.step·dt`` (membrane vertices at step ``step_size``, solutes at ``solute_step_size``),
    then, when ``dilation_step`` > 0, one dilation move (:func:`dilation_kernel`); û stays zero.
    Each kernel keeps the Gibbs distribution, so their composition does. ``restriction`` holds
    ``failed(system, state) -> bool`` checks (the run's guards, :class:`sibm.run.Guard`): a
    proposal that fails one is rejected, so the chain samples the Gibbs distribution restricted to
    the states a dynamic run's guards accept (docs/mc.md, "The confined ensemble").
    ``coefficients`` are the fluid's, for observables of the force density such as the pressure
    (3.49) (:func:`sibm.observables.pressure_field`)."""

    scheme: ClassVar[str] = "mc"
    fluid: Fluid = _static()
    dt: float = _static()
    step_size: float = _static()
    leapfrog_steps: int = _static(default=LEAPFROG_STEPS)
    jitter: float = _static(default=JITTER)
    solute_step_size: float = _static(default=None)
    dilation_step: float = _static(default=0.0)
    restriction: tuple = _static(default=())
    coefficients: FluidCoefficients = None
    system: ImmersedSystem = None

    @classmethod
    def create(cls, fluid: Fluid, system: ImmersedSystem, dt: float, step_size=None,
               leapfrog_steps: int = LEAPFROG_STEPS, jitter: float = JITTER, solute_step_size=None,
               dilation_step=None, X=None, restriction=()):
        """The sampler at k_BT = ``fluid.kT``. Without ``step_size``, :func:`default_step_size` at
        ``X`` (required then); without ``solute_step_size``, ``step_size``; without
        ``dilation_step``, :func:`default_dilation_step` at ``X`` when the system has a membrane
        and 0 (no dilation moves) when it has none. ``fluid.thermal`` = False has no Gibbs
        distribution to sample."""
        if not fluid.thermal:
            raise ValueError("fluid.thermal = false: Monte Carlo samples the thermal equilibrium, it needs k_BT > 0")
        needs_X = step_size is None or (dilation_step is None and system.n_membrane > 0)
        if needs_X and X is None:
            raise ValueError("MonteCarloStepper.create: give step_size and dilation_step, or X for their defaults")
        if step_size is None:
            step_size = default_step_size(system, X, fluid.kT)
        if solute_step_size is None:
            solute_step_size = step_size
        if dilation_step is None:
            dilation_step = default_dilation_step(system, X, fluid.kT) if system.n_membrane else 0.0
        for name, value in (("step_size", step_size), ("solute_step_size", solute_step_size)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} = {value!r}: must be positive")
        if not np.isfinite(dilation_step) or dilation_step < 0:
            raise ValueError(f"dilation_step = {dilation_step!r}: must be ≥ 0 (0: no dilation moves)")
        _check_settings(leapfrog_steps, jitter)
        coefficients = fluid_coefficients(fluid.grid, fluid.rho, fluid.mu, fluid.kT, dt)
        return cls(fluid, float(dt), float(step_size), int(leapfrog_steps), float(jitter), float(solute_step_size),
                   float(dilation_step), tuple(restriction), coefficients, system)

    def init(self, X, u_hat=None) -> State:
        """Points at ``X`` (M, 3); û = 0 whatever ``u_hat`` (the fluid is not sampled)."""
        u_hat = jnp.zeros((3,) + self.fluid.grid.spectral_shape, dtype=jnp.complex128)
        return State(u_hat, jnp.asarray(X, dtype=jnp.float64).reshape(-1, 3), jnp.asarray(0, dtype=jnp.int64))

    def allowed(self, state: State) -> Callable:
        """``X -> bool``: the positions X, with the rest of ``state``, pass every check of the
        restriction; None when there is none."""
        if not self.restriction:
            return None

        def allowed(X):
            trial = State(state.u_hat, X, state.step)
            return ~jnp.any(jnp.stack([failed(self.system, trial) for failed in self.restriction]))

        return allowed

    def kernel(self, t, allowed: Callable = None, system: ImmersedSystem = None) -> Callable:
        """The HMC move ``(X, key) -> (X_new, accepted)`` for Ẽ at time t, restricted to ``allowed``;
        Ẽ of ``system`` (the same energy, e.g. with neighbour lists), ``self.system`` by default."""
        system = self.system if system is None else system
        step_scale = None
        if self.solute_step_size != self.step_size:
            step_scale = np.concatenate([np.ones(self.system.n_membrane),
                                         np.full(self.system.n_solutes, self.solute_step_size / self.step_size)])
        return hmc_kernel(lambda X: system.energy(X, t), self.fluid.kT, self.step_size,
                          self.leapfrog_steps, self.jitter, step_scale, allowed)

    def force_density(self, X, t):
        """:func:`sibm.integrator.force_density` of this fluid and system (for the observables)."""
        return force_density(self.fluid, self.system, X, t)

    def move(self, state: State, key):
        """(next state, :class:`Acceptance`) of one step: the HMC move, then the dilation move."""
        t, allowed = state.step * self.dt, self.allowed(state)
        system = self.system.with_neighbour_lists(state.X)  # Θ's lists for the move's L + 1 gradients (docs/solutes.md)
        X, accepted = self.kernel(t, allowed, system)(state.X, key)
        dilated = jnp.asarray(False)
        if self.dilation_step > 0:
            X, dilated = dilation_kernel(lambda X: system.energy(X, t), self.fluid.kT, self.dilation_step,
                                         allowed)(X, jax.random.fold_in(key, 1))
        return State(state.u_hat, X, state.step + 1), Acceptance(accepted, dilated)

    def step(self, state: State, key, next_key=None) -> State:
        """One move with the key of this step (``next_key`` unused)."""
        return self.move(state, key)[0]


@partial(jax.jit, static_argnames="n_steps")
def acceptance_rate(stepper: MonteCarloStepper, state: State, key, n_steps: int):
    """``n_steps`` steps with the keys of :func:`sibm.integrator.advance` (``fold_in(key, step)``,
    so the final state is the same as advance's): returns (final state, :class:`Acceptance` of
    the accepted fractions)."""

    def body(_, carry):
        s, count = carry
        s, accepted = stepper.move(s, jax.random.fold_in(key, s.step))
        return s, jnp.stack(accepted) + count

    state, count = jax.lax.fori_loop(0, n_steps, body, (state, jnp.zeros(2, dtype=jnp.int64)))
    return state, Acceptance(*(count / n_steps))
