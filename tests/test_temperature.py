"""Thermal equilibrium of the fluid: mean temperature (4.5) and modal temperatures (4.7)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.energy import ImmersedSystem
from sibm.fluid import equilibrium_velocity, fluid_coefficients
from sibm.grid import Grid, in_K, unique_mode_mask
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.observables import modal_temperature, temperature
from sibm.statistics import mean_stderr
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def _run(N, L, steps, n_points, seed, observe):
    grid = Grid(N, L)
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, L, size=(n_points, 3))
    gamma = 6 * np.pi * VISCOSITY * 1.0  # Stokes drag of a 1 nm particle, (2.28)
    system = ImmersedSystem(0, n_points, terms=(), mobility=jnp.full(n_points, 1 / gamma))  # free solutes
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, KT, grid.h), system, 1.0)
    _, records, _ = simulate(stepper, stepper.init(X), jax.random.key(seed), steps, 1, observe)
    return grid, records


@pytest.mark.parametrize("N, L, n_points", [(8, 500.0, 0), (16, 500.0, 50)])
def test_mean_temperature_equals_input(N, L, n_points):
    grid = Grid(N, L)
    observe = lambda st, s: temperature(s.u_hat, grid, DENSITY)  # noqa: E731
    _, T = _run(N, L, 3000, n_points, seed=N, observe=observe)
    est = mean_stderr(np.asarray(T)[100:])  # equilibrated after ~10 relaxation times of the slowest mode
    assert est.stderr < 0.005 * TEMPERATURE
    assert abs(est.mean - TEMPERATURE) < 3 * est.stderr, est


def test_modal_temperatures_average_to_input_on_and_off_K():
    grid = Grid(8, 500.0)
    observe = lambda st, s: modal_temperature(s.u_hat, grid, DENSITY)  # noqa: E731
    _, Tk = _run(8, 500.0, 3000, 0, seed=3, observe=observe)
    Tk = np.asarray(Tk)[100:]
    unique = unique_mode_mask(grid)
    for mask in (unique & in_K(grid), unique & ~in_K(grid)):
        series = Tk[:, mask]
        estimates = [mean_stderr(series[:, j]) for j in range(series.shape[1])]
        mean = np.mean([e.mean for e in estimates])
        stderr = np.sqrt(np.sum([e.stderr**2 for e in estimates])) / len(estimates)
        assert abs(mean - TEMPERATURE) < 3 * stderr, (mask.sum(), mean, stderr)
    assert (unique & in_K(grid)).sum() == 7  # the eight modes of 𝒦 less k = 0


def test_equilibrium_velocity_has_the_input_temperature_and_is_stationary():
    """Draws of equilibrium_velocity have ⟨T⟩ = T; one step of the integrator keeps the law."""
    grid = Grid(8, 500.0)
    coeffs = fluid_coefficients(grid, DENSITY, VISCOSITY, KT, 1.0)
    keys = jax.random.split(jax.random.key(11), 400)
    u0 = jax.vmap(lambda k: equilibrium_velocity(coeffs, k, grid, DENSITY, KT))(keys)
    T0 = np.asarray(jax.vmap(lambda u: temperature(u, grid, DENSITY))(u0))
    se0 = T0.std() / np.sqrt(T0.size)
    assert abs(T0.mean() - TEMPERATURE) < 3 * se0
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, KT, grid.h), ImmersedSystem(0, 0, terms=(), mobility=jnp.zeros(0)), 1.0)
    observe = lambda st, s: temperature(s.u_hat, grid, DENSITY)  # noqa: E731

    def one_step(u, key):
        _, rec, _ = simulate(stepper, stepper.init(np.zeros((0, 3)), u), key, 2, 1, observe)
        return rec[1]

    T1 = np.asarray(jax.vmap(one_step)(u0, keys))
    assert abs(T1.mean() - TEMPERATURE) < 3 * T1.std() / np.sqrt(T1.size)
