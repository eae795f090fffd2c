"""Membrane energies (2.4)–(2.10) and their exact forces."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.membrane import (
    area_energy,
    bending_energy,
    integrated_mean_curvature,
    reference_geometry,
    shear_energy,
    shear_stretch_invariant,
    tension_energy,
)
from sibm.mesh import Mesh, face_areas, icosphere, mixed_voronoi_areas, total_area, vertex_areas
from sibm import theory

KAPPA_B, SIGMA, KAPPA_S = 1.7, 0.9, 2.3


def _rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _deformed_sphere(level=2, amplitude=0.08, seed=0):
    V, mesh = icosphere(level)
    rng = np.random.default_rng(seed)
    X = V * (1.0 + amplitude * rng.normal(size=(len(V), 1))) + amplitude * rng.normal(size=V.shape)
    return V, X, mesh


def _energies(mesh, reference):
    return {
        "bending": lambda X: bending_energy(X, mesh, KAPPA_B),
        "tension": lambda X: tension_energy(X, mesh, SIGMA),
        "shear": lambda X: shear_energy(X, mesh, KAPPA_S, reference),
        "area m=2": lambda X: area_energy(X, mesh, SIGMA, reference, 2.0),
    }


# --- sphere values -----------------------------------------------------------------------------

def test_bending_energy_of_sphere_converges_fourfold():
    errors = []
    for level in range(1, 6):
        V, mesh = icosphere(level)
        energies = [float(bending_energy(R * V, mesh, KAPPA_B)) for R in (0.01, 1.0, 250.0)]
        np.testing.assert_allclose(energies, energies[1], rtol=1e-12)  # independent of the radius
        errors.append(energies[1] / (8 * np.pi * KAPPA_B) - 1.0)
    errors = np.array(errors)
    ratios = errors[:-1] / errors[1:]
    assert np.all(errors > 0) and np.all((ratios > 3.7) & (ratios < 4.3)), (errors, ratios)
    assert errors[-1] < 2e-4


def test_mean_curvature_of_sphere_integrates_to_4_pi_R():
    V, mesh = icosphere(4)
    R = 7.0
    assert abs(float(jnp.sum(integrated_mean_curvature(R * V, mesh))) / (4 * np.pi * R) - 1) < 2e-3


def test_tension_energy_is_sigma_times_area():
    _, X, mesh = _deformed_sphere()
    assert abs(float(tension_energy(X, mesh, SIGMA)) - SIGMA * float(total_area(X, mesh))) < 1e-13


def test_area_energy_of_uniform_dilation():
    V, mesh = icosphere(2)
    ref = reference_geometry(V, mesh)
    for s, m in [(1.1, 2.0), (0.9, 1.0), (1.3, 3.0)]:
        expected = SIGMA * abs(s**2 - 1) ** m * float(total_area(V, mesh))
        assert abs(float(area_energy(s * V, mesh, SIGMA, ref, m)) - expected) < 1e-12 * expected


# --- invariances ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["bending", "shear"])
def test_scale_translation_rotation_invariance(name):
    V, X, mesh = _deformed_sphere(seed=1)
    energy = _energies(mesh, reference_geometry(V, mesh))[name]
    e0 = float(energy(X))
    Q = _rotation(2)
    for Y in (3.7 * X, 0.2 * X, X + np.array([10.0, -4.0, 2.5]), X @ Q.T, 5.0 * X @ Q.T - 3.0):
        assert abs(float(energy(Y)) - e0) < 1e-11 * abs(e0)


def test_shear_zero_for_reference_and_similarity_transforms():
    V, X, mesh = _deformed_sphere(seed=3)
    reference = reference_geometry(X, mesh)  # a deformed reference, not a sphere
    Q = _rotation(4)
    for Y in (X, 2.5 * X, X @ Q.T + 1.0, 0.3 * X @ Q.T):
        assert abs(float(shear_energy(Y, mesh, KAPPA_S, reference))) < 1e-12 * KAPPA_S * float(total_area(Y, mesh))


def test_shear_invariant_equals_principal_stretch_form():
    V, X, mesh = _deformed_sphere(amplitude=0.2, seed=5)
    reference = reference_geometry(V, mesh)
    invariant = np.asarray(shear_stretch_invariant(X, mesh, reference))
    f = mesh.faces
    for t in range(0, len(f), 7):
        D = np.stack([X[f[t, 1]] - X[f[t, 0]], X[f[t, 2]] - X[f[t, 0]]], axis=1)
        D0 = np.stack([V[f[t, 1]] - V[f[t, 0]], V[f[t, 2]] - V[f[t, 0]]], axis=1)
        stretch_sq = np.linalg.eigvals((D.T @ D) @ np.linalg.inv(D0.T @ D0)).real  # λ₁², λ₂²
        l1, l2 = np.sqrt(stretch_sq)
        expected = (l1**2 + l2**2) / (l1 * l2) - 2
        assert abs(invariant[t] - expected) < 1e-12 * (1 + expected)


@pytest.mark.parametrize("gamma", [1e-3, 0.3])
def test_simple_shear_energy_is_half_modulus_gamma_squared_area(gamma):
    """For simple shear λ₁λ₂ = 1 and λ₁² + λ₂² = 2 + γ², so (2.9) gives ½ κ_s γ² A₀ exactly."""
    mesh = Mesh(np.array([[0, 1, 2]]), np.zeros((0, 2), dtype=int), np.zeros((0, 2), dtype=int))
    Z = np.array([[0.0, 0.0, 0.0], [2.0, 0.3, 0.0], [0.4, 1.5, 0.0]])
    shear = np.array([[1.0, gamma, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    X = Z @ shear.T
    A0 = float(face_areas(Z, mesh)[0])
    energy = float(shear_energy(X, mesh, KAPPA_S, reference_geometry(Z, mesh)))
    assert abs(energy - 0.5 * KAPPA_S * gamma**2 * A0) < 1e-12 * KAPPA_S * A0


# --- forces (finite differences, net force and torque: tests/test_terms.py, for every term) --------

def forces(energy):
    return lambda X: -jax.grad(energy)(X)


def test_virial_of_scale_invariant_and_tension_energies():
    """Σ x·F = −d/ds E(sX)|_{s=1}: 0 for bending and shear (2.11), −2σA for tension."""
    V, X, mesh = _deformed_sphere(seed=9)
    e = _energies(mesh, reference_geometry(V, mesh))
    scale = lambda F: np.abs(F).sum() * np.abs(X).max()  # noqa: E731
    for name in ("bending", "shear"):
        F = np.asarray(forces(e[name])(X))
        assert abs(np.sum(X * F)) < 1e-12 * scale(F)
    F = np.asarray(forces(e["tension"])(X))
    assert abs(np.sum(X * F) + 2 * SIGMA * float(total_area(X, mesh))) < 1e-12 * scale(F)


def test_laplace_law_on_sphere():
    """Tension force at a vertex of a sphere ≈ −(2σ/R) A_i n_i with A_i the mixed Voronoi area,
    to an error that falls about fourfold per level. (With barycentric areas the twelve
    five-valent vertices keep an O(1) error of 14.6%; see docs/membrane.md.)"""
    R = 50.0
    errors = []
    for level in (2, 3, 4, 5):
        V, mesh = icosphere(level)
        X = R * V
        F = np.asarray(forces(lambda Y: tension_energy(Y, mesh, SIGMA))(X))
        expected = (2 * SIGMA / R) * np.asarray(mixed_voronoi_areas(X, mesh))
        magnitude = np.linalg.norm(F, axis=1)
        inward = -np.sum(F * V, axis=1) / magnitude  # cosine of the angle with −n
        assert np.all(inward > 0.99)
        errors.append((np.max(np.abs(magnitude / expected - 1)), np.max(1 - inward)))
    errors = np.array(errors)
    # magnitude: second order; direction: the tangential part is first order (irregular vertices)
    assert errors[0, 0] < 2e-4 and np.all(errors[1:, 0] < errors[:-1, 0] / 3.5), errors
    assert np.all(errors[1:, 1] < errors[:-1, 1] / 3), errors
    # the barycentric areas sum to the same total, and Σ n·F = −2σA/R holds exactly
    assert abs(np.sum(np.sum(F * V, axis=1)) + 2 * SIGMA * float(np.sum(vertex_areas(X, mesh))) / R) < 1e-10 * np.abs(F).sum()


# --- §4.3 sphere formulas ------------------------------------------------------------------------

def test_sphere_tension_energy_of_volume():
    V = 4 * np.pi / 3 * 80.0**3
    assert abs(theory.tension_energy_of_volume(V, SIGMA) - SIGMA * 4 * np.pi * 80.0**2) < 1e-9
    dE = float(jax.grad(lambda v: 4 * np.pi * SIGMA * (v / (4 * np.pi / 3)) ** (2 / 3))(V))
    assert abs(theory.tension_energy_derivative(V, SIGMA) - dE) < 1e-12 * dE
    assert abs(theory.tension_energy_derivative(V, SIGMA) - 2 * SIGMA / 80.0) < 1e-15


def test_table_1_theory_columns():
    """(4.19)–(4.20) with Table 2's values give Table 1's theory columns to 1e-5: Table 2 prints σ
    to five figures (3088.2; R = 100.0000 needs σ = 3088.156), and R ∝ σ^{−½}, p ∝ σ^{3/2}."""
    from sibm.units import BOLTZMANN, SURFACE_TENSION, TEMPERATURE

    kT = BOLTZMANN * TEMPERATURE
    Np = np.array([50, 100, 200, 300])
    np.testing.assert_allclose(theory.equilibrium_radius(Np, kT, SURFACE_TENSION),
                               [70.7107, 100.0000, 141.4214, 173.2051], rtol=1e-5)
    # (4.20) is 2σ/R at the radius (4.19)
    np.testing.assert_allclose(theory.equilibrium_pressure(Np, kT, SURFACE_TENSION),
                               2 * SURFACE_TENSION / theory.equilibrium_radius(Np, kT, SURFACE_TENSION), rtol=1e-13)
    # Table 1's p_theory column is van 't Hoff at the *simulated* radius, not (4.20): all four rows
    # agree with it to 3e-5–6e-5 (the paper's k_BT or rounding), while (4.20) is off by up to 8%
    R_sim = np.array([70.7333, 99.1332, 137.8191, 169.8998])
    np.testing.assert_allclose(theory.van_t_hoff_pressure(Np, kT, 4 * np.pi / 3 * R_sim**3),
                               [87.2598, 63.3955, 47.1865, 37.7785], rtol=1e-4)
    assert np.max(np.abs(theory.equilibrium_pressure(Np, kT, SURFACE_TENSION) / [87.2598, 63.3955, 47.1865, 37.7785] - 1)) > 0.07
    # with σ adjusted so that R(100) = 100 exactly, every column agrees to the printed digits
    sigma = 3 * kT * 100 / (8 * np.pi * 100.0**2)
    np.testing.assert_allclose(theory.equilibrium_radius(Np, kT, sigma), [70.7107, 100.0000, 141.4214, 173.2051], atol=6e-5)
