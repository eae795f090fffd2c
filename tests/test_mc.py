"""The Monte Carlo reference sampler (sibm.mc): exactness on Gaussians and on the discrete
membrane's scale entropy, ⟨σA⟩ = (3/2)(N_v − 1)k_BT with σA/k_BT Gamma distributed (docs/theory.md),
and the stepper interface (simulate, reproducibility, continuation bit for bit).

Every tolerance is a multiple of the standard error that :func:`sibm.statistics.mean_stderr`
estimates from the chain itself; each test also asserts that the error is small enough for the
test to tell the exact value from a plausibly wrong one.
"""

from statistics import NormalDist

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

from sibm import terms
from sibm.builder import build
from sibm.config import parse_config
from sibm.energy import ImmersedSystem, Term
from sibm.grid import Grid
from sibm.integrator import ExplicitStepper, Fluid, simulate
from sibm.mc import (
    DILATION_FACTOR,
    LEAPFROG_STEPS,
    STEP_FACTOR,
    MonteCarloStepper,
    acceptance_rate,
    default_dilation_step,
    default_step_size,
    dilation_kernel,
    hmc_kernel,
    hmc_sampler,
    largest_curvature,
    sample,
    tune_step_size,
)
from sibm.mesh import total_area
from sibm.observables import pressure_field
from sibm.solutes import minimum_image
from sibm.statistics import mean_stderr
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE
Z3 = 3.0  # one comparison at 3 standard errors: false alarm 0.27%


def _z_family(m: int) -> float:
    """z for m comparisons with the family-wise false-alarm rate of one at 3σ (Bonferroni)."""
    return NormalDist().inv_cdf(1 - (1 - NormalDist().cdf(Z3)) / m)


def _chain(energy, X0, key, n, observe, step_size, leapfrog_steps=LEAPFROG_STEPS, tune=False, block=50,
           step_scale=None):
    """(records of ``observe`` after each of n moves, acceptance fraction, ε): n/block blocks of one
    compiled :func:`hmc_sampler`, after tuning ε with it (pilot runs that also equilibrate) when
    ``tune``."""
    sampler = hmc_sampler(energy, KT, block, leapfrog_steps, observe=observe, step_scale=step_scale)
    X = jnp.asarray(X0, dtype=jnp.float64)
    if tune:
        step_size, X = tune_step_size(sampler, X, jax.random.fold_in(key, 1), step_size)
    records, accepted = [], []
    for i in range(n // block):
        X, r, a = sampler(X, jax.random.fold_in(key, 2 + i), step_size)
        records.append(r)
        accepted.append(a)
    return np.concatenate(records), float(np.mean(np.concatenate(accepted))), step_size


def _dimers(n_dimers, K, L=125.0, cut_time=jnp.inf):
    pairs = jnp.asarray(np.arange(2 * n_dimers).reshape(n_dimers, 2))
    term = Term("springs", terms.springs, {"pairs": pairs, "K": K, "L": L, "cut_time": cut_time})
    return ImmersedSystem(0, 2 * n_dimers, terms=(term,), mobility=jnp.ones(2 * n_dimers))


def _pooled(series):
    """Mean over columns of per-column means, with its standard error (independent columns)."""
    estimates = [mean_stderr(series[:, j]) for j in range(series.shape[1])]
    return np.mean([e.mean for e in estimates]), np.sqrt(np.sum([e.stderr**2 for e in estimates])) / len(estimates)


# ---------------------------------------------------------------- exactness on Gaussians


@pytest.mark.parametrize("factor, n_dimers, step_scale", [(STEP_FACTOR, 20, False), (1.5, 3, False),
                                                        (STEP_FACTOR, 20, True)])
def test_dimer_springs_sample_the_boltzmann_gaussian(factor, n_dimers, step_scale):
    """Zero-rest-length springs (3.12), ½K|X_k − X_j|²: d = X_k − X_j is Gaussian with
    ⟨|d|²⟩ = 3k_BT/K and each component of variance k_BT/K (fourth moment 3(k_BT/K)²). At the
    default step and at three times it (ε√(2K/k_BT) up to 1.8, where the leapfrog without the
    Metropolis test would inflate the variance by 1/(1 − ε²K/2k_BT) ≥ 1.5): the test is exact
    at any step size, only the acceptance changes. Also with per-point steps (``step_scale``
    from 0.4 to 1, as the solutes' larger steps are used), which must not bias it either."""
    K, L = 1e5, 125.0
    system = _dimers(n_dimers, K, L)
    X0 = np.repeat(np.random.default_rng(0).uniform(0, L, size=(n_dimers, 3)), 2, axis=0)
    eps = default_step_size(system, X0, KT) * factor / STEP_FACTOR
    scale = np.random.default_rng(10).uniform(0.4, 1.0, 2 * n_dimers) if step_scale else None
    records, rate, _ = _chain(system.energy, X0, jax.random.key(1), 6000,
                              lambda X: minimum_image(X[0::2] - X[1::2], L), eps, step_scale=scale)
    d = records[500:]  # (n, dimers, 3)
    var = KT / K
    for value, exact in ((np.sum(d**2, axis=-1), 3 * var), (d[..., 0] ** 2, var), (d[..., 0] ** 4, 3 * var**2)):
        mean, stderr = _pooled(value)
        assert stderr < 0.06 * exact, (stderr, exact)
        assert abs(mean - exact) < Z3 * stderr, (mean, exact, stderr)
    assert (0.6 if factor == STEP_FACTOR else 0.05) < rate < 0.99, rate


def test_non_finite_energies_are_rejected():
    """A hard wall (Ẽ = ∞ for x > a) gives the truncated Gaussian; NaN proposals are never taken."""
    K, a = KT, 0.5  # unit variance per coordinate, wall at half a standard deviation

    def wall(X):
        return jnp.where(X[0, 0] > a, jnp.inf, 0.5 * K * jnp.sum(X**2))

    records, rate, _ = _chain(wall, jnp.zeros((1, 3)), jax.random.key(2), 20000, lambda X: X[0, 0], 0.15)
    assert np.all(records <= a)
    normal = NormalDist()
    exact = -normal.pdf(a) / normal.cdf(a)  # the mean of 𝒩(0, 1) truncated to x < a
    est = mean_stderr(records)
    assert est.stderr < 0.02 and abs(est.mean - exact) < Z3 * est.stderr, (est, exact)
    assert 0.3 < rate < 0.99, rate

    X0 = jnp.ones((2, 3))
    nan_away = hmc_kernel(lambda X: jnp.where(jnp.all(X == X0), 0.0, jnp.nan), KT, 0.1, 3)
    X, _, accepted = jax.jit(lambda X, k: sample(nan_away, X, k, 50))(X0, jax.random.key(3))
    assert not np.any(np.asarray(accepted)) and np.array_equal(np.asarray(X), np.asarray(X0))


def test_a_restricted_chain_samples_the_gibbs_density_on_the_allowed_set():
    """HMC then a dilation move, both restricted to |d| < a for a spring ½K|d|², d = X₁ − X₀: the
    law of r = |d| is ∝ r² exp(−Kr²/2k_BT) on (0, a), so ⟨r²⟩ = (2k_BT/K) P(5/2, u)/P(3/2, u)·Γ(5/2)/Γ(3/2)
    with u = Ka²/2k_BT (regularized lower incomplete gamma P). a = 1.2 (k_BT/K)^½ cuts off most of
    the free law (⟨r²⟩ = 3k_BT/K), and no sample may leave the set."""
    K, a = KT, 1.2  # unit variance per coordinate

    def energy(X):
        return 0.5 * K * jnp.sum((X[1] - X[0]) ** 2)

    def allowed(X):
        return jnp.sum((X[1] - X[0]) ** 2) < a**2

    hmc = hmc_kernel(energy, KT, 0.3, 5, allowed=allowed)
    dilate = dilation_kernel(energy, KT, 0.4, allowed=allowed)

    def move(X, key):
        X, hmc_accepted = hmc(X, key)
        X, dilated = dilate(X, jax.random.fold_in(key, 1))
        return X, jnp.stack([hmc_accepted, dilated])

    X0 = jnp.asarray([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    _, r2, accepted = jax.jit(lambda X, k: sample(move, X, k, 40000, lambda X: jnp.sum((X[1] - X[0]) ** 2)))(
        X0, jax.random.key(12))
    r2 = np.asarray(r2)[1000:]
    assert np.all(r2 < a**2)
    u = K * a**2 / (2 * KT)
    exact = 2 * KT / K * 1.5 * float(mpmath.gammainc(2.5, 0, u, regularized=True)
                                     / mpmath.gammainc(1.5, 0, u, regularized=True))
    est = mean_stderr(r2)
    assert est.stderr < 0.01 * exact and abs(est.mean - exact) < Z3 * est.stderr, (est, exact)
    rates = np.mean(np.asarray(accepted), axis=0)
    assert 0.3 < rates[0] < 0.99 and 0.3 < rates[1] < 0.99, rates  # both moves move, and both are refused at times


def test_default_step_size_is_the_curvature_rule():
    K = 1e5
    system = _dimers(4, K)
    X0 = np.random.default_rng(4).uniform(0, 125, size=(8, 3))
    assert abs(largest_curvature(system.energy, X0) / (2 * K) - 1) < 1e-9  # λ of d/√2 is 2K
    assert abs(default_step_size(system, X0, KT) - STEP_FACTOR * np.sqrt(KT / (2 * K))) < 1e-9
    free = ImmersedSystem(0, 2, mobility=jnp.ones(2))
    with pytest.raises(ValueError, match="no default step size"):
        default_step_size(free, np.zeros((2, 3)), KT)
    with pytest.raises(ValueError, match="leapfrog_steps"):
        hmc_kernel(system.energy, KT, 1.0, 0)


# ---------------------------------------------------------------- the membrane's scale entropy


def _membrane(subdivisions, kappa_b=0.0, kappa_s=0.0, radius=35.0):
    """A closed icosphere membrane from the builder, the paper's literal energy (no scale-entropy
    correction: with it and no solutes the weight of the scale s is s⁻¹ e^{−σA/k_BT}, which is not
    normalizable at s → 0, and the sampler shrinks the membrane to a point), σ such that
    (3/2)(N_v − 1)k_BT/σ is the area of the initial sphere; returns (simulation, σ, N_v)."""
    n_v = 10 * 4**subdivisions + 2
    sigma = 1.5 * (n_v - 1) * KT / (4 * np.pi * radius**2)
    sim = build(parse_config({"grid": {"N": 16, "L": 125.0}, "membrane": {
        "enabled": True, "subdivisions": subdivisions, "radius": radius, "scale_entropy_correction": False,
        "sigma": sigma, "kappa_b": kappa_b, "kappa_s": kappa_s}}))
    assert sim.system.n_membrane == n_v and sim.system.n_solutes == 0
    assert {t.name for t in sim.system.terms} <= {"tension", "bending", "shear"}
    return sim, sigma, n_v


def _check_gamma(x, n_v):
    """σA/k_BT ~ Gamma(k, 1), k = (3/2)(N_v − 1): the mean, the variance (= k) and the
    distribution function at seven points k + z√k, z = −1.5 … 1.5 (each an indicator mean with
    its own standard error)."""
    shape = 1.5 * (n_v - 1)
    est = mean_stderr(x)
    assert Z3 * est.stderr < 1.5, est  # tells N_v − 1 from N_v (a difference of 1.5) apart
    assert abs(est.mean - shape) < Z3 * est.stderr, (est, shape)
    var = mean_stderr((x - shape) ** 2)
    assert var.stderr < 0.1 * shape, var
    assert abs(var.mean - shape) < Z3 * var.stderr, (var, shape)
    zs = np.linspace(-1.5, 1.5, 7)
    z_max = _z_family(len(zs))
    for z in zs:
        q = shape + z * np.sqrt(shape)
        p = float(mpmath.gammainc(shape, 0, q, regularized=True))
        cdf = mean_stderr((x < q).astype(float))
        assert abs(cdf.mean - p) < z_max * cdf.stderr, (q, cdf, p)


@pytest.mark.parametrize("kappa_b, kappa_s, n_moves", [(0.0, 0.0, 6000), (5e6, 1e5, 8000)],
                         ids=["tension", "tension+bending+shear"])
def test_membrane_area_is_gamma_distributed(kappa_b, kappa_s, n_moves):
    """42 vertices, tension (2.5) alone and with bending (2.4) κ_b ≈ 2k_BT and shear (2.9)
    κ_s A₀ ≈ 7k_BT per triangle (both scale invariant): ⟨σA⟩ = (3/2)(N_v − 1)k_BT = 61.5 k_BT,
    σA/k_BT ~ Gamma(61.5, 1). ε from the curvature rule, then tuned to the target acceptance
    (with tension alone the folded triangles of equilibrium are ~8× stiffer than the sphere)."""
    sim, sigma, n_v = _membrane(1, kappa_b, kappa_s)
    energy, mesh = sim.system.energy, sim.system.mesh
    eps0 = default_step_size(sim.system, sim.X0, KT)
    x, rate, eps = _chain(energy, sim.X0, jax.random.key(5), n_moves,
                          lambda X: sigma * total_area(X, mesh) / KT, eps0, tune=True)
    _check_gamma(x[n_moves // 10:], n_v)
    assert 0.6 < rate < 0.95, (rate, eps / eps0)


@pytest.mark.slow
@pytest.mark.parametrize("kappa_b, kappa_s, leapfrog_steps, n_moves", [(0.0, 0.0, LEAPFROG_STEPS, 20000),
                                                                      (5e6, 1e6, 60, 8000)],
                         ids=["tension", "tension+bending+shear"])
def test_membrane_area_is_gamma_distributed_162_vertices(kappa_b, kappa_s, leapfrog_steps, n_moves):
    """The same at 162 vertices: ⟨σA⟩ = 241.5 k_BT. The shear modulus is 10× the 42-vertex one
    (κ_s A₀ ≈ 19 k_BT per triangle): at 1e5 the finer mesh crumples, edges fold to dihedral angles
    near ±π, where the bending energy (2.4) jumps (θ from arctan2), and the chain sticks
    (τ_int ≈ 1300 moves). The area mode is slower on the finer mesh: L = 60."""
    sim, sigma, n_v = _membrane(2, kappa_b, kappa_s)
    energy, mesh = sim.system.energy, sim.system.mesh
    x, rate, _ = _chain(energy, sim.X0, jax.random.key(6), n_moves, lambda X: sigma * total_area(X, mesh) / KT,
                        default_step_size(sim.system, sim.X0, KT), leapfrog_steps, tune=True)
    _check_gamma(x[n_moves // 10:], n_v)
    assert 0.6 < rate < 0.95, rate


@pytest.mark.parametrize("kappa_b, kappa_s", [(0.0, 0.0), (5e6, 1e5)], ids=["tension", "tension+bending+shear"])
def test_dilation_moves_sample_the_scale_exactly(kappa_b, kappa_s):
    """A chain of dilation moves alone keeps the shape Y of the (thermally roughened) 42-vertex
    membrane and samples its scale s from s^{3(N_v−1)−1} exp(−σA(Y)s²/k_BT) (bending and shear are
    scale invariant, (2.11)): σA/k_BT ~ Gamma((3/2)(N_v − 1), 1) exactly, for any Y. A Jacobian
    λ^{3N_v} instead of λ^{3(N_v−1)} would shift the mean by 1.5, which _check_gamma resolves; so
    would a bending or shear energy that is not scale invariant."""
    sim, sigma, n_v = _membrane(1, kappa_b, kappa_s)
    X = jnp.asarray(sim.X0) + 2.0 * jax.random.normal(jax.random.key(11), sim.X0.shape)  # a rough shape
    delta = default_dilation_step(sim.system, X, KT)
    kernel = dilation_kernel(sim.system.energy, KT, delta)
    run = jax.jit(lambda X, k: sample(kernel, X, k, 20000, lambda X: sigma * total_area(X, sim.system.mesh) / KT))
    _, x, accepted = run(X, jax.random.key(12))
    _check_gamma(np.asarray(x)[200:], n_v)
    assert 0.3 < float(np.mean(accepted)) < 0.8, float(np.mean(accepted))


def test_default_dilation_step_is_the_width_of_the_scale_density():
    """For tension alone f(ℓ) = σA e^{2ℓ}/k_BT − 3(M − 1)ℓ, so f''(0) = 4σA/k_BT exactly."""
    sim, sigma, _ = _membrane(1)
    area = float(total_area(jnp.asarray(sim.X0), sim.system.mesh))
    expected = DILATION_FACTOR / np.sqrt(4 * sigma * area / KT)
    assert abs(default_dilation_step(sim.system, sim.X0, KT) / expected - 1) < 1e-9
    with pytest.raises(ValueError, match="dilation step"):
        default_dilation_step(ImmersedSystem(0, 2, mobility=jnp.ones(2)), np.eye(2, 3), KT)


# ---------------------------------------------------------------- the stepper


@pytest.fixture(scope="module")
def membrane_stepper():
    sim, _, _ = _membrane(1, 5e6, 1e5)
    return sim, MonteCarloStepper.create(sim.fluid, sim.system, sim.config.time.dt, X=sim.X0)


def test_stepper_runs_through_simulate_reproducibly_and_continues_bit_for_bit(membrane_stepper):
    """simulate() with the builder's observers (pressure jump included): the same key gives the
    same run, two halves give the whole bit for bit, and :func:`acceptance_rate` takes the same
    steps as advance() (the keys fold_in(key, step))."""
    sim, stepper = membrane_stepper
    assert stepper.scheme == "mc" and stepper.leapfrog_steps == LEAPFROG_STEPS
    state = stepper.init(sim.X0, jnp.ones((3,) + sim.fluid.grid.spectral_shape, dtype=jnp.complex128))
    assert not np.any(np.asarray(state.u_hat))  # the fluid is not sampled
    key = sim.key
    whole, records, _ = simulate(stepper, state, key, 6, 4, sim.observe)
    again, records_again, _ = simulate(stepper, state, key, 6, 4, sim.observe)
    half, first, _ = simulate(stepper, state, key, 3, 4, sim.observe)
    end, second, _ = simulate(stepper, half, key, 3, 4, sim.observe)
    counted, rate = acceptance_rate(stepper, state, key, 24)
    for a, b in ((whole, again), (whole, end), (whole, counted)):
        assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))
    for name, series in records.items():
        assert np.array_equal(np.asarray(series), np.asarray(records_again[name])), name
        assert np.array_equal(np.asarray(series), np.concatenate([first[name], second[name]])), name
    assert int(whole.step) == 24
    assert np.array_equal(np.asarray(records["time"]), np.arange(0, 24, 4) * sim.config.time.dt)
    assert 0.5 < float(rate.hmc) < 1.0, rate
    assert stepper.dilation_step == default_dilation_step(sim.system, sim.X0, KT) > 0
    assert 0.2 < float(rate.dilation) < 0.9, rate
    assert not np.array_equal(np.asarray(whole.X), np.asarray(state.X))  # it moved
    assert np.all(np.isfinite(np.asarray(records["pressure_jump"])))
    assert not np.any(np.asarray(records["temperature"]))


def test_force_density_and_pressure_are_the_explicit_steppers(membrane_stepper):
    sim, stepper = membrane_stepper
    X = jnp.asarray(sim.X0) + jax.random.normal(jax.random.key(7), sim.X0.shape)
    explicit = ExplicitStepper.create(sim.fluid, sim.system, sim.config.time.dt)
    for a, b in zip(stepper.force_density(X, 3.0)[:2], explicit.force_density(X, 3.0)[:2]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    state = stepper.init(X)
    np.testing.assert_array_equal(np.asarray(pressure_field(stepper, state)), np.asarray(pressure_field(explicit, state)))


def test_stepper_samples_the_energy_at_the_time_of_its_step():
    """Springs cut at t = 5Δt (§4.4): from step 5 on the energy is zero, the leapfrog conserves
    H exactly and every move is accepted; before, the stiff springs reject the large step."""
    grid = Grid(16, 125.0)
    fluid = Fluid(grid, DENSITY, VISCOSITY, KT, grid.h)
    system = _dimers(10, 1e5, cut_time=5.0)
    X0 = np.repeat(np.random.default_rng(8).uniform(0, 125, size=(10, 3)), 2, axis=0)
    stepper = MonteCarloStepper.create(fluid, system, 1.0, step_size=4 * np.sqrt(KT / 2e5), leapfrog_steps=3)
    before, rate_before = acceptance_rate(stepper, stepper.init(X0), jax.random.key(9), 5)
    _, rate_after = acceptance_rate(stepper, before, jax.random.key(9), 20)
    assert float(rate_after.hmc) == 1.0 and float(rate_before.hmc) < 0.5
    assert stepper.dilation_step == 0 and float(rate_after.dilation) == 0  # no membrane: no dilation moves


def test_the_reference_of_a_run_is_restricted_to_the_states_its_guards_accept():
    """42 vertices at R = 35 nm with 12 solutes and the default 15 k_BT barrier, whose weakest
    crossing falls below 1 k_BT as the vesicle swells (tests/test_vesicle_model.py): the chain of
    the energy alone lets a solute out within a few hundred moves, and the run's escape guard stops
    it; the builder's chain, restricted to what the guards accept, runs on with every solute inside."""
    import dataclasses

    from sibm.run import BlockRunner, DivergenceError

    sim = build(parse_config({
        "grid": {"N": 16, "L": 125.0}, "time": {"scheme": "mc"},
        "membrane": {"enabled": True, "subdivisions": 1, "radius": 35.0, "kappa_b": 5e6, "kappa_s": 1e5},
        "solutes": {"count": 12}, "confinement": {"kind": "membrane"}}))
    assert len(sim.stepper.restriction) == len(sim.guards) and "a solute left its confinement" in sim.messages

    def run(stepper):
        runner = BlockRunner(stepper, sim.key, lambda st, s: {}, 50, sim.status, sim.messages, record_after=True)
        return runner(stepper.init(sim.X0), 8)

    with pytest.raises(DivergenceError, match="a solute left its confinement"):
        run(dataclasses.replace(sim.stepper, restriction=()))
    result = run(sim.stepper)
    assert int(result.state.step) == 400 and int(sim.status(sim.stepper, result.state)) == 0


def test_create_checks_its_settings(membrane_stepper):
    sim, stepper = membrane_stepper
    with pytest.raises(ValueError, match="give step_size and dilation_step"):
        MonteCarloStepper.create(sim.fluid, sim.system, 1.0)
    with pytest.raises(ValueError, match="give step_size and dilation_step"):
        MonteCarloStepper.create(sim.fluid, sim.system, 1.0, step_size=1.0)  # a membrane: the dilation default
    with pytest.raises(ValueError, match="thermal"):
        MonteCarloStepper.create(Fluid(sim.fluid.grid, 1.0, 1.0, KT, 1.0, thermal=False), sim.system, 1.0, step_size=1.0)
    for bad in (dict(step_size=-1.0), dict(step_size=1.0, solute_step_size=0.0)):
        with pytest.raises(ValueError, match=f"{list(bad)[-1]} = "):
            MonteCarloStepper.create(sim.fluid, sim.system, 1.0, dilation_step=0.0, **bad)
    with pytest.raises(ValueError, match="dilation_step = "):
        MonteCarloStepper.create(sim.fluid, sim.system, 1.0, step_size=1.0, dilation_step=-0.1)
    with pytest.raises(ValueError, match="jitter"):
        MonteCarloStepper.create(sim.fluid, sim.system, 1.0, step_size=1.0, jitter=1.0, dilation_step=0.0)
    assert stepper.step_size == default_step_size(sim.system, sim.X0, KT)
    leaves = jax.tree_util.tree_leaves(stepper)
    assert any(leaf is sim.system.mobility for leaf in leaves)  # the system is traced, not baked in


def test_sibm_run_with_the_mc_scheme_gives_the_exact_mean_area(tmp_path, capsys):
    """`sibm run` with time.scheme = "mc" writes the usual run folder; its summary.json gives the
    exact ⟨σA⟩ = (3/2)(N_v − 1) k_BT = 61.5 k_BT of the literal 42-vertex model (no fluid series).
    κ_s = 1e6: at 1e5 the equilibrium of this energy holds inverted triangles, and once dilation
    moves made the chain mix faster the run's guard stopped it at move 6988 (seed 4)."""
    import json

    from sibm.cli import main

    n_v, radius = 42, 35.0
    sigma = 1.5 * (n_v - 1) * KT / (4 * np.pi * radius**2)
    config = tmp_path / "mc.toml"
    config.write_text(f"""seed = 4
[grid]
N = 16
L = 125.0
[time]
scheme = "mc"
steps = 8000
[membrane]
enabled = true
subdivisions = 1
radius = {radius}
sigma = {sigma!r}
kappa_b = 5e6
kappa_s = 1e6
scale_entropy_correction = false
[output]
every = 4
snapshot_every = 4000
checkpoint_every = 4000
equilibration = 800.0
""")
    out = tmp_path / "run"
    assert main(["run", str(config), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert "temperature" not in summary  # no fluid is sampled
    mean, se = summary["energy_tension"]["mean"] / KT, summary["energy_tension"]["stderr"] / KT
    assert Z3 * se < 1.5 and abs(mean - 1.5 * (n_v - 1)) < Z3 * se, (mean, se)
    assert main(["status", str(out)]) == 0  # moves, not simulated time
    assert capsys.readouterr().out.splitlines()[1].split()[1:7] == ["done", "step", "8000", "of", "8000", "(100.0"]
    assert main(["status", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["monte_carlo"] is True


def test_neighbour_lists_leave_the_monte_carlo_moves_unchanged():
    """Twenty moves (HMC and dilation) with Θ over neighbour lists (the default) and over all pairs,
    from solutes at the wall: the same accepted moves and positions to rounding."""
    from dataclasses import replace

    from test_multirate import vesicle_with_solutes_at_the_wall

    _, sim, X = vesicle_with_solutes_at_the_wall("mc")
    unlisted = replace(sim.stepper, system=sim.system.without_neighbour_lists())
    results = []
    for stepper in (sim.stepper, unlisted):
        move = jax.jit(stepper.move)
        state, accepted = stepper.init(X), []
        for n in range(20):
            state, acceptance = move(state, jax.random.fold_in(sim.key, n))
            accepted.append(tuple(bool(a) for a in acceptance))
        results.append((np.asarray(state.X), accepted))
    (X_listed, acc_listed), (X_all, acc_all) = results
    assert acc_listed == acc_all and any(a for a, _ in acc_listed)
    moved = np.abs(X_listed - np.asarray(X)).max()
    np.testing.assert_allclose(X_listed, X_all, rtol=0, atol=1e-9 * moved)
