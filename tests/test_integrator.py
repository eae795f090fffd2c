"""The SIBM step: reproducibility, continuation, momentum of the mean flow, slip."""

import jax
import jax.numpy as jnp
import numpy as np

from sibm.fluid import fluid_coefficients
from sibm.grid import Grid
from sibm.integrator import Model, Setup, initial_state, simulate, step
from sibm.observables import temperature

GRID = Grid(8, 40.0)
RHO, MU, KT, DT = 1.0, 2.0, 0.5, 0.5


def _setup(force=None, thermal=True):
    return Setup(grid=GRID, dt=DT, kT=KT, kernel_width=GRID.h, thermal=thermal, force=force)


def _model(M, mobility=0.01):
    return Model(fluid_coefficients(GRID, RHO, MU, KT, DT), jnp.full(M, mobility))


def _observe(s):
    return temperature(s.u_hat, GRID, RHO)


def test_continuation_is_bit_for_bit():
    X = np.random.default_rng(0).uniform(0, GRID.L, size=(5, 3))
    setup, model, key = _setup(), _model(5), jax.random.key(1)
    full, rec_full, _ = simulate(setup, model, initial_state(GRID, X), key, 20, 1, _observe)
    half, rec_a, _ = simulate(setup, model, initial_state(GRID, X), key, 10, 1, _observe)
    rest, rec_b, _ = simulate(setup, model, half, key, 10, 1, _observe)
    assert int(rest.step) == int(full.step) == 20
    np.testing.assert_array_equal(np.asarray(rest.u_hat), np.asarray(full.u_hat))
    np.testing.assert_array_equal(np.asarray(rest.X), np.asarray(full.X))
    np.testing.assert_array_equal(np.concatenate([rec_a, rec_b]), np.asarray(rec_full))


def test_net_force_drives_only_the_mean_flow_exactly():
    """A constant net force F on one point: û₀ grows by Δt F/(ρL³) per step, (3.52) at k = 0."""
    F = np.array([1.0, -2.0, 0.5])
    force = lambda X, params, t: jnp.broadcast_to(params, X.shape)  # noqa: E731
    setup = _setup(force=force, thermal=False)
    model = _model(1)._replace(force_params=jnp.asarray(F))
    state = initial_state(GRID, np.array([[3.0, 7.0, 11.0]]))
    for _ in range(4):
        state = step(setup, model, state, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(state.u_hat[:, 0, 0, 0]).real, 4 * DT * F / (RHO * GRID.L**3), rtol=1e-12)


def test_deterministic_slip_moves_points_by_mobility_times_force():
    """With no fluid response (all coefficients of the fluid zeroed) X moves by Δt F/γ."""
    F = np.array([0.3, 0.0, -0.1])
    force = lambda X, params, t: jnp.broadcast_to(params, X.shape)  # noqa: E731
    model = _model(2, mobility=0.25)._replace(force_params=jnp.asarray(F))
    model = model._replace(fluid=model.fluid._replace(force_to_displacement=jnp.zeros_like(model.fluid.force_to_displacement)))
    X0 = np.array([[1.0, 2.0, 3.0], [20.0, 30.0, 39.0]])
    state = step(_setup(force=force, thermal=False), model, initial_state(GRID, X0), jax.random.key(0))
    np.testing.assert_allclose(np.asarray(state.X), X0 + DT * 0.25 * F, rtol=1e-14)
