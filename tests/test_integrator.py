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


def _sphere_system(level=1):
    from sibm.membrane import reference_geometry
    from sibm.mesh import icosphere
    from sibm.model import System, SystemParams

    V, mesh = icosphere(level)
    rng = np.random.default_rng(3)
    X = GRID.L / 2 + 10.0 * V * (1 + 0.05 * rng.normal(size=(len(V), 1)))
    system = System(n_membrane=len(V), n_solutes=1, kernel_width=GRID.h, L=GRID.L)
    params = SystemParams(mesh=mesh, reference=reference_geometry(jnp.asarray(X), mesh), sigma=3.0)
    return system, params, np.concatenate([X, [[GRID.L / 2] * 3]]), mesh


def test_normal_slip_moves_membrane_vertices_along_their_normals():
    from sibm.mesh import vertex_normals

    system, params, X0, mesh = _sphere_system()
    model = _model(len(X0), mobility=0.3)._replace(force_params=params)
    model = model._replace(fluid=model.fluid._replace(force_to_displacement=jnp.zeros_like(model.fluid.force_to_displacement)))
    setup = Setup(grid=GRID, dt=DT, kT=KT, kernel_width=GRID.h, thermal=False, force=system, slip="normal")
    X1 = np.asarray(step(setup, model, initial_state(GRID, X0), jax.random.key(0)).X)
    n = np.asarray(vertex_normals(jnp.asarray(X0[:-1]), mesh))
    d = X1[:-1] - X0[:-1]
    assert np.abs(d).max() > 0
    np.testing.assert_allclose(d - n * np.sum(d * n, axis=1, keepdims=True), 0.0, atol=1e-14)
    # the Lagrangian thermal displacement is normal too (fluid noise switched off to isolate it)
    thermal = Setup(grid=GRID, dt=DT, kT=KT, kernel_width=GRID.h, thermal=True, force=system, slip="normal")
    quiet_fluid = model.fluid._replace(noise_velocity=jnp.zeros_like(model.fluid.noise_velocity),
                                       noise_independent=jnp.zeros_like(model.fluid.noise_independent))
    model0 = model._replace(force_params=params._replace(sigma=0.0), fluid=quiet_fluid)
    X2 = np.asarray(step(thermal, model0, initial_state(GRID, X0), jax.random.key(1)).X)
    stochastic = X2[:-1] - X0[:-1]
    assert np.abs(stochastic).max() > 0
    np.testing.assert_allclose(stochastic - n * np.sum(stochastic * n, axis=1, keepdims=True), 0.0, atol=1e-12)


def test_normal_slip_mobility_has_zero_divergence():
    """(∇·Υ⁻¹)_i = Σ_β ∂(n_i n_iᵀ)_{αβ}/∂X_{iβ} = 0 for area-weighted vertex normals: no Itô drift is missing."""
    from sibm.mesh import vertex_normals

    _, _, X0, mesh = _sphere_system()
    X = jnp.asarray(X0[:-1])
    M = lambda Y: jnp.einsum("va,vb->vab", vertex_normals(Y, mesh), vertex_normals(Y, mesh))  # noqa: E731
    J = jax.jacfwd(M)(X)  # (V, 3, 3, V, 3): ∂M_v,ab / ∂X_w,c
    divergence = np.stack([np.einsum("abb->a", np.asarray(J)[v, :, :, v, :]) for v in range(len(X))])
    assert np.abs(divergence).max() < 1e-12 * np.abs(np.asarray(J)).max()
    assert np.abs(np.asarray(J)).max() > 0.01  # the mobility does depend on the positions


def test_bad_slip_model_is_rejected():
    import pytest

    with pytest.raises(ValueError, match="slip"):
        Setup(grid=GRID, dt=DT, kT=KT, kernel_width=GRID.h, slip="tangential")
    with pytest.raises(ValueError, match="needs a membrane"):
        Setup(grid=GRID, dt=DT, kT=KT, kernel_width=GRID.h, slip="normal")
