"""The SIBM step: reproducibility, continuation, momentum of the mean flow, slip."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from sibm import terms
from sibm.energy import ImmersedSystem, Term
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.observables import temperature

GRID = Grid(8, 40.0)
RHO, MU, KT, DT = 1.0, 2.0, 0.5, 0.5


def _stepper(system, thermal=True):
    return make_stepper(Fluid(GRID, RHO, MU, KT, GRID.h, thermal), system, DT)


def _free(M, mobility=0.01, energy_terms=()):
    """M free points (no membrane), slip mobility ``mobility`` each."""
    return ImmersedSystem(0, M, terms=tuple(energy_terms), mobility=jnp.full(M, mobility))


def _constant_force(F):
    """The term E = −Σ_k F·X_k: the same force F on every point."""
    return Term("push", lambda points, p, t: -jnp.sum(p * points.solutes), jnp.asarray(F))


def _without_fluid_response(stepper):
    """All force-to-displacement coefficients of the fluid zeroed."""
    c = stepper.coefficients
    return replace(stepper, coefficients=c._replace(force_to_displacement=jnp.zeros_like(c.force_to_displacement)))


def _observe(stepper, s):
    return temperature(s.u_hat, GRID, RHO)


def test_continuation_is_bit_for_bit():
    X = np.random.default_rng(0).uniform(0, GRID.L, size=(5, 3))
    stepper, key = _stepper(_free(5)), jax.random.key(1)
    full, rec_full, _ = simulate(stepper, stepper.init(X), key, 20, 1, _observe)
    half, rec_a, _ = simulate(stepper, stepper.init(X), key, 10, 1, _observe)
    rest, rec_b, _ = simulate(stepper, half, key, 10, 1, _observe)
    assert int(rest.step) == int(full.step) == 20
    np.testing.assert_array_equal(np.asarray(rest.u_hat), np.asarray(full.u_hat))
    np.testing.assert_array_equal(np.asarray(rest.X), np.asarray(full.X))
    np.testing.assert_array_equal(np.concatenate([rec_a, rec_b]), np.asarray(rec_full))


def test_net_force_drives_only_the_mean_flow_exactly():
    """A constant net force F on one point: û₀ grows by Δt F/(ρL³) per step, (3.52) at k = 0."""
    F = np.array([1.0, -2.0, 0.5])
    stepper = _stepper(_free(1, energy_terms=[_constant_force(F)]), thermal=False)
    state = stepper.init(np.array([[3.0, 7.0, 11.0]]))
    for _ in range(4):
        state = stepper.step(state, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(state.u_hat[:, 0, 0, 0]).real, 4 * DT * F / (RHO * GRID.L**3), rtol=1e-12)


def test_deterministic_slip_moves_points_by_mobility_times_force():
    """With no fluid response (all coefficients of the fluid zeroed) X moves by Δt F/γ."""
    F = np.array([0.3, 0.0, -0.1])
    stepper = _without_fluid_response(_stepper(_free(2, mobility=0.25, energy_terms=[_constant_force(F)]), thermal=False))
    X0 = np.array([[1.0, 2.0, 3.0], [20.0, 30.0, 39.0]])
    state = stepper.step(stepper.init(X0), jax.random.key(0))
    np.testing.assert_allclose(np.asarray(state.X), X0 + DT * 0.25 * F, rtol=1e-14)


def _tension(mesh, sigma):
    return Term("tension", terms.tension, {"mesh": mesh, "sigma": sigma})


def _sphere_system(level=1, mobility=0.3, slip="isotropic"):
    """A rough sphere under tension σ = 3 (no bending, no shear) and one solute at its centre."""
    from sibm.mesh import icosphere

    V, mesh = icosphere(level)
    rng = np.random.default_rng(3)
    X = GRID.L / 2 + 10.0 * V * (1 + 0.05 * rng.normal(size=(len(V), 1)))
    system = ImmersedSystem(len(V), 1, slip=slip, terms=(_tension(mesh, 3.0),), mobility=jnp.full(len(V) + 1, mobility),
                            mesh=mesh)
    return system, np.concatenate([X, [[GRID.L / 2] * 3]]), mesh


def test_normal_slip_moves_membrane_vertices_along_their_normals():
    from sibm.mesh import vertex_normals

    system, X0, mesh = _sphere_system(slip="normal")
    stepper = _without_fluid_response(_stepper(system, thermal=False))
    X1 = np.asarray(stepper.step(stepper.init(X0), jax.random.key(0)).X)
    n = np.asarray(vertex_normals(jnp.asarray(X0[:-1]), mesh))
    d = X1[:-1] - X0[:-1]
    assert np.abs(d).max() > 0
    np.testing.assert_allclose(d - n * np.sum(d * n, axis=1, keepdims=True), 0.0, atol=1e-14)
    # the Lagrangian thermal displacement is normal too (fluid noise switched off to isolate it)
    thermal = _without_fluid_response(_stepper(replace(system, terms=(_tension(mesh, 0.0),)), thermal=True))
    c = thermal.coefficients
    thermal = replace(thermal, coefficients=c._replace(noise_velocity=jnp.zeros_like(c.noise_velocity),
                                                        noise_independent=jnp.zeros_like(c.noise_independent)))
    X2 = np.asarray(thermal.step(thermal.init(X0), jax.random.key(1)).X)
    stochastic = X2[:-1] - X0[:-1]
    assert np.abs(stochastic).max() > 0
    np.testing.assert_allclose(stochastic - n * np.sum(stochastic * n, axis=1, keepdims=True), 0.0, atol=1e-12)


def test_normal_slip_mobility_has_zero_divergence():
    """(∇·Υ⁻¹)_i = Σ_β ∂(n_i n_iᵀ)_{αβ}/∂X_{iβ} = 0 for area-weighted vertex normals: no Itô drift is missing."""
    from sibm.mesh import vertex_normals

    _, X0, mesh = _sphere_system()
    X = jnp.asarray(X0[:-1])
    M = lambda Y: jnp.einsum("va,vb->vab", vertex_normals(Y, mesh), vertex_normals(Y, mesh))  # noqa: E731
    J = jax.jacfwd(M)(X)  # (V, 3, 3, V, 3): ∂M_v,ab / ∂X_w,c
    divergence = np.stack([np.einsum("abb->a", np.asarray(J)[v, :, :, v, :]) for v in range(len(X))])
    assert np.abs(divergence).max() < 1e-12 * np.abs(np.asarray(J)).max()
    assert np.abs(np.asarray(J)).max() > 0.01  # the mobility does depend on the positions


def test_bad_slip_model_is_rejected():
    import pytest

    with pytest.raises(ValueError, match="slip"):
        ImmersedSystem(0, 1, slip="tangential", mobility=jnp.ones(1))
    with pytest.raises(ValueError, match="needs a membrane"):
        ImmersedSystem(0, 1, slip="normal", mobility=jnp.ones(1))


def test_averaged_slip_noise_uses_this_and_the_next_steps_draws():
    """One step from the same state: the averaged and the independent slip noise differ by exactly
    √(2k_BTΔt m)(𝒩¹ − 𝒩⁰)/2, with 𝒩ⁿ the points' draw of step n's key fold_in(key, n) (the draw
    step n itself uses), and by (𝒩² − 𝒩¹)/2 from a state at step 1."""
    from sibm.integrator import State, advance

    n, mobility = 5, 0.01
    X0 = jnp.asarray(np.random.default_rng(0).uniform(0, GRID.L, size=(n, 3)))
    fluid = Fluid(GRID, RHO, MU, KT, GRID.h)
    key = jax.random.key(7)
    draw = lambda step: jax.random.normal(jax.random.split(jax.random.fold_in(key, step))[1], X0.shape)  # noqa: E731
    scale = np.sqrt(2 * KT * DT * mobility)
    for start in (0, 1):
        state = State(jnp.zeros((3,) + GRID.spectral_shape, dtype=jnp.complex128), X0, jnp.asarray(start, jnp.int64))
        moved = {noise: advance(make_stepper(fluid, _free(n, mobility), DT, slip_noise=noise), state, key, 1).X
                 for noise in ("independent", "averaged")}
        expected = scale * (draw(start + 1) - draw(start)) / 2
        assert np.max(np.abs(np.asarray(moved["averaged"] - moved["independent"] - expected))) < 1e-12
