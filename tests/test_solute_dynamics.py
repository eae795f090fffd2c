"""Coupled solute dynamics: dimer springs in equilibrium, the cut event, the divergence guard and a
reduced spherical-well run against van 't Hoff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm import terms
from sibm.builder import build
from sibm.config import parse_config
from sibm.energy import ImmersedSystem, Term
from sibm.fluid import equilibrium_velocity
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper
from sibm.mesh import icosphere
from sibm.observables import wall_pressure
from sibm.run import BlockRunner, DivergenceError, ball_escape_guard, finite_guard, guard_status
from sibm.solutes import well_strength_for_barrier
from sibm.statistics import mean_stderr
from sibm.theory import soft_well_wall_pressure
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def _thermal(grid, system, seed, X0, **options):
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, KT, grid.h), system, 1.0, **options)
    key, key0 = jax.random.split(jax.random.key(seed))
    return stepper, key, stepper.init(X0, equilibrium_velocity(stepper.coefficients, key0, grid, DENSITY, KT))


def _springs(pairs, K, L, cut_time=jnp.inf):
    return Term("springs", terms.springs, {"pairs": jnp.asarray(pairs), "K": K, "L": L, "cut_time": cut_time})


def _well(center, R, strength, c):
    return Term("interaction", terms.well, {"center": jnp.asarray(center), "radius": R, "strength": strength, "c": c})


def _dimer_extension(a, stokes_radius, seed, record_every, n_records, drop=0, **options):
    """(mean ± SE of ⟨|X_k − X_j|²⟩ over 50 dimers, 3k_BT/K) for springs with a = 2KΔt/γ at Δt = 1 ns."""
    grid = Grid(16, 125.0)
    n_dimers = 50
    gamma = 6 * np.pi * VISCOSITY * stokes_radius
    K = a * gamma / 2.0
    pairs = jnp.asarray(np.arange(2 * n_dimers).reshape(n_dimers, 2))
    system = ImmersedSystem(0, 2 * n_dimers, terms=(_springs(pairs, K, grid.L),), mobility=jnp.full(2 * n_dimers, 1 / gamma))
    rng = np.random.default_rng(seed)
    centers = rng.uniform(0, grid.L, size=(n_dimers, 3))
    X0 = np.repeat(centers, 2, axis=0) + rng.normal(scale=np.sqrt(KT / (2 * K)), size=(2 * n_dimers, 3))
    stepper, key, state = _thermal(grid, system, seed + 1, X0, **options)

    def observe(stepper, s):
        d = s.X[0::2] - s.X[1::2]
        return {"extension_sq": jnp.sum(d**2, axis=-1)}

    series = BlockRunner(stepper, key, observe, record_every).records(state, n_records, per_block=n_records // 2).records
    ext = series["extension_sq"][drop:]  # (records, dimers)
    estimates = [mean_stderr(ext[:, j]) for j in range(n_dimers)]
    stderr = np.sqrt(np.sum([e.stderr**2 for e in estimates])) / n_dimers
    return np.mean([e.mean for e in estimates]), stderr, 3 * KT / K


def test_dimer_extension_has_boltzmann_variance():
    """⟨|X_k − X_j|²⟩ = 3k_BT/K for zero-rest-length springs (3.12). The explicit update of the
    relative coordinate (rate a = 2KΔt/γ per step through slip) has stationary variance
    (3k_BT/K)/(1 − a/2) (weak first order); a = 0.02 here, so the expected value includes that 1%."""
    a = 0.02
    mean, stderr, exact = _dimer_extension(a, 1.0, 0, 10, 600)  # records 10 steps apart: nearly independent
    expected = exact / (1 - a / 2)
    assert stderr < 0.03 * expected
    assert abs(mean - expected) < 4 * stderr, (mean, expected, stderr)


@pytest.mark.parametrize("slip_noise, overheating", [("independent", 4.0), ("averaged", 1.0)])
def test_averaged_slip_noise_samples_a_stiff_spring_exactly(slip_noise, overheating):
    """At a = 2KΔt/γ = 1.5 (stable below 2) the paper's independent noise gives the relative
    coordinate the variance (3k_BT/K)/(1 − a/2) = 4 × 3k_BT/K; the averaged noise (𝒩ⁿ + 𝒩ⁿ⁺¹)/2
    gives 3k_BT/K exactly (docs/stability.md). The fluid barely moves the relative coordinate of two
    points closer than h, so the slip channel is the whole of it."""
    mean, stderr, exact = _dimer_extension(1.5, 0.1, 3, 5, 400, drop=20, slip_noise=slip_noise)
    expected = overheating * exact
    assert stderr < 0.03 * expected
    assert abs(mean - expected) < 4 * stderr, (mean, expected, stderr)


def test_cut_event_removes_the_springs():
    system = ImmersedSystem(0, 4, terms=(_springs([[0, 1], [2, 3]], 5.0, 100.0, cut_time=10.0),), mobility=jnp.ones(4))
    X = jnp.asarray(np.random.default_rng(2).uniform(0, 100, size=(4, 3)))
    assert float(jnp.abs(system.forces(X, 9.0)).max()) > 0
    assert float(jnp.abs(system.forces(X, 10.0)).max()) == 0.0
    assert float(system.energy(X, 10.5)) == 0.0


def test_guard_stops_on_escape_and_keeps_last_good_state():
    """A solute launched outside the well (no barrier outward) is caught at the first record."""
    grid = Grid(8, 100.0)
    c = grid.h
    center = np.full(3, 50.0)
    system = ImmersedSystem(0, 2, terms=(_well(center, 20.0, well_strength_for_barrier(15 * KT, c), c),),
                            mobility=jnp.full(2, 1 / (6 * np.pi * VISCOSITY)))
    X0 = np.array([center, center + [20.0 + 1.5 * c, 0, 0]])  # beyond the peak: pushed outward
    stepper, key, state = _thermal(grid, system, 3, X0)
    guards = (finite_guard(), ball_escape_guard(center, 20.0 + 2 * c))  # as a run of this well builds them
    runner = BlockRunner(stepper, key, lambda st, s: {"x": s.X[1, 0]}, 5, guard_status(guards), [g.message for g in guards])
    with pytest.raises(DivergenceError, match="solute left its confinement") as info:
        runner.records(state, 200, per_block=50)
    err = info.value
    assert err.code == 2
    assert str(err).startswith("a solute left its confinement at step") and err.step > 0
    r_last = np.linalg.norm(np.asarray(err.last_good.X[1]) - center)
    assert r_last <= 20.0 + 2 * c and int(err.last_good.step) < err.step
    assert len(err.records["x"]) == (err.step - 0) // 5  # every record before the failure was kept


def test_guard_flags_non_finite_and_inverted_triangles():
    V, mesh = icosphere(2)
    X = 50.0 + 20.0 * V
    sim = build(parse_config({"grid": {"N": 8, "L": 100.0}, "membrane": {"enabled": True, "subdivisions": 2, "radius": 20.0}}))
    np.testing.assert_array_equal(sim.system.mesh.faces, mesh.faces)  # the guards read the stepper's positions and mesh

    def problem(X):
        """The message of the failing guard, or None."""
        code = int(sim.status(sim.stepper, sim.stepper.init(X)))
        return None if code == 0 else sim.messages[code - 1]

    assert problem(X) is None
    bad = X.copy()
    neighbour = mesh.edges[mesh.edges[:, 0] == 0][0, 1]
    bad[0] = 2 * X[neighbour] - X[0]
    assert problem(bad) == "a membrane triangle inverted"
    nan = X.copy()
    nan[5, 1] = np.nan
    assert problem(nan) == "a non-finite value appeared in the fluid velocity or the positions"


def test_reduced_spherical_well_reproduces_van_t_hoff():
    """§4.2 at reduced size: ⟨p_wall⟩ equals the soft-well van 't Hoff value within 3 standard errors."""
    grid = Grid(16, 250.0)
    c = grid.h
    n, R = 60, 60.0
    center = np.full(3, grid.L / 2)
    strength = well_strength_for_barrier(15 * KT, c)
    gamma = 6 * np.pi * VISCOSITY * 1.0
    system = ImmersedSystem(0, n, terms=(_well(center, R, strength, c),), mobility=jnp.full(n, 1 / gamma))
    rng = np.random.default_rng(4)
    u = rng.normal(size=(n, 3))
    X0 = center + u / np.linalg.norm(u, axis=1, keepdims=True) * (R - 2 * c) * rng.uniform(size=(n, 1)) ** (1 / 3)
    stepper, key, state = _thermal(grid, system, 5, X0)
    observe = lambda st, s: {"p": wall_pressure(s.X, jnp.asarray(center), R, strength, c)}  # noqa: E731
    guard = build(parse_config({"grid": {"N": grid.N, "L": grid.L}, "solutes": {"count": n},
                                "confinement": {"kind": "sphere", "radius": R}}))  # the guard of this run
    series = BlockRunner(stepper, key, observe, 1, guard.status, guard.messages).records(state, 6000, per_block=2000).records
    est = mean_stderr(series["p"][1000:])
    expected = soft_well_wall_pressure(n, KT, R, strength, c)
    assert est.stderr < 0.1 * expected
    assert abs(est.mean - expected) < 3 * est.stderr, (est, expected)
