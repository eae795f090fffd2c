"""Coupled solute dynamics: dimer springs in equilibrium, the cut event, the divergence guard and a
reduced spherical-well run against van 't Hoff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.fluid import equilibrium_velocity, fluid_coefficients
from sibm.grid import Grid
from sibm.integrator import Model, Setup, initial_state
from sibm.mesh import icosphere
from sibm.model import System, SystemParams
from sibm.observables import wall_pressure
from sibm.run import DivergenceError, run_blocks, system_status
from sibm.solutes import well_strength_for_barrier
from sibm.statistics import mean_stderr
from sibm.theory import soft_well_wall_pressure
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def _thermal(grid, n, mobility, system, params, seed, X0):
    setup = Setup(grid=grid, dt=1.0, kT=KT, kernel_width=grid.h, force=system)
    coeffs = fluid_coefficients(grid, DENSITY, VISCOSITY, KT, 1.0)
    model = Model(coeffs, jnp.full(n, mobility), params)
    key, key0 = jax.random.split(jax.random.key(seed))
    return setup, model, key, initial_state(grid, X0, equilibrium_velocity(coeffs, key0, grid, DENSITY, KT))


def test_dimer_extension_has_boltzmann_variance():
    """⟨|X_k − X_j|²⟩ = 3k_BT/K for zero-rest-length springs (3.12). The explicit update of the
    relative coordinate (rate a = 2KΔt/γ per step through slip) has stationary variance
    (3k_BT/K)/(1 − a/2) (weak first order); a = 0.02 here, so the expected value includes that 1%."""
    grid = Grid(16, 125.0)
    n_dimers = 50
    gamma = 6 * np.pi * VISCOSITY * 1.0
    a = 0.02
    K = a * gamma / 2.0
    pairs = jnp.asarray(np.arange(2 * n_dimers).reshape(n_dimers, 2))
    system = System(n_membrane=0, n_solutes=2 * n_dimers, kernel_width=grid.h, L=grid.L)
    params = SystemParams(spring_pairs=pairs, spring_k=K)
    rng = np.random.default_rng(0)
    centers = rng.uniform(0, grid.L, size=(n_dimers, 3))
    X0 = np.repeat(centers, 2, axis=0) + rng.normal(scale=np.sqrt(KT / (2 * K)), size=(2 * n_dimers, 3))
    setup, model, key, state = _thermal(grid, 2 * n_dimers, 1 / gamma, system, params, 1, X0)

    def observe(s):
        d = s.X[0::2] - s.X[1::2]
        return {"extension_sq": jnp.sum(d**2, axis=-1)}

    series = run_blocks(setup, model, state, key, 600, 10, observe, records_per_block=300, quiet=True).records
    ext = series["extension_sq"]  # (records, dimers), records 10 steps apart: nearly independent
    estimates = [mean_stderr(ext[:, j]) for j in range(n_dimers)]
    mean = np.mean([e.mean for e in estimates])
    stderr = np.sqrt(np.sum([e.stderr**2 for e in estimates])) / n_dimers
    expected = 3 * KT / K / (1 - a / 2)
    assert stderr < 0.03 * expected
    assert abs(mean - expected) < 4 * stderr, (mean, expected, stderr)


def test_cut_event_removes_the_springs():
    system = System(n_membrane=0, n_solutes=4, kernel_width=1.0, L=100.0)
    params = SystemParams(spring_pairs=jnp.asarray([[0, 1], [2, 3]]), spring_k=5.0, cut_time=10.0)
    X = jnp.asarray(np.random.default_rng(2).uniform(0, 100, size=(4, 3)))
    assert float(jnp.abs(system(X, params, 9.0)).max()) > 0
    assert float(jnp.abs(system(X, params, 10.0)).max()) == 0.0
    assert float(system.energy(X, params, 10.5)) == 0.0


def test_guard_stops_on_escape_and_keeps_last_good_state():
    """A solute launched outside the well (no barrier outward) is caught at the first record."""
    grid = Grid(8, 100.0)
    c = grid.h
    center = np.full(3, 50.0)
    system = System(n_membrane=0, n_solutes=2, kernel_width=c, L=grid.L, confinement="sphere")
    params = SystemParams(well_center=jnp.asarray(center), well_radius=20.0, well_strength=well_strength_for_barrier(15 * KT, c))
    X0 = np.array([center, center + [20.0 + 1.5 * c, 0, 0]])  # beyond the peak: pushed outward
    setup, model, key, state = _thermal(grid, 2, 1 / (6 * np.pi * VISCOSITY), system, params, 3, X0)
    status = lambda s: system_status(system, params, s, escape_margin=2 * c)  # noqa: E731
    with pytest.raises(DivergenceError, match="solute left its confinement") as info:
        run_blocks(setup, model, state, key, 200, 5, lambda s: {"x": s.X[1, 0]}, records_per_block=50,
                   status=status, quiet=True)
    err = info.value
    assert err.status == 2 and err.step > 0
    r_last = np.linalg.norm(np.asarray(err.last_good.X[1]) - center)
    assert r_last <= 20.0 + 2 * c and int(err.last_good.step) < err.step
    assert len(err.records["x"]) == (err.step - 0) // 5  # every record before the failure was kept


def test_guard_flags_non_finite_and_inverted_triangles():
    grid = Grid(8, 100.0)
    V, mesh = icosphere(2)
    X = 50.0 + 20.0 * V
    system = System(n_membrane=len(V), n_solutes=0, kernel_width=grid.h, L=grid.L)
    params = SystemParams(mesh=mesh)
    ok = initial_state(grid, X)
    assert int(system_status(system, params, ok, 1.0)) == 0
    bad = X.copy()
    neighbour = mesh.edges[mesh.edges[:, 0] == 0][0, 1]
    bad[0] = 2 * X[neighbour] - X[0]
    assert int(system_status(system, params, initial_state(grid, bad), 1.0)) == 3
    nan = X.copy()
    nan[5, 1] = np.nan
    assert int(system_status(system, params, initial_state(grid, nan), 1.0)) == 1


def test_reduced_spherical_well_reproduces_van_t_hoff():
    """§4.2 at reduced size: ⟨p_wall⟩ equals the soft-well van 't Hoff value within 3 standard errors."""
    grid = Grid(16, 250.0)
    c = grid.h
    n, R = 60, 60.0
    center = np.full(3, grid.L / 2)
    strength = well_strength_for_barrier(15 * KT, c)
    system = System(n_membrane=0, n_solutes=n, kernel_width=c, L=grid.L, confinement="sphere")
    params = SystemParams(well_center=jnp.asarray(center), well_radius=R, well_strength=strength)
    rng = np.random.default_rng(4)
    u = rng.normal(size=(n, 3))
    X0 = center + u / np.linalg.norm(u, axis=1, keepdims=True) * (R - 2 * c) * rng.uniform(size=(n, 1)) ** (1 / 3)
    gamma = 6 * np.pi * VISCOSITY * 1.0
    setup, model, key, state = _thermal(grid, n, 1 / gamma, system, params, 5, X0)
    observe = lambda s: {"p": wall_pressure(s.X, params.well_center, R, strength, c)}  # noqa: E731
    status = lambda s: system_status(system, params, s, escape_margin=2 * c)  # noqa: E731
    series = run_blocks(setup, model, state, key, 6000, 1, observe, records_per_block=2000, status=status, quiet=True).records
    est = mean_stderr(series["p"][1000:])
    expected = soft_well_wall_pressure(n, KT, R, strength, c)
    assert est.stderr < 0.1 * expected
    assert abs(est.mean - expected) < 3 * est.stderr, (est, expected)
