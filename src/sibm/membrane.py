"""Discrete membrane energies, eqs. (2.4)–(2.10), as pure functions of the vertex positions X (V, 3).

Forces are minus the exact gradient of the discrete energy, eq. (3.3), taken by automatic
differentiation where the energy is summed (:class:`sibm.energy.ImmersedSystem`). The
discretizations and their convergence are documented in ``docs/membrane/``.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from sibm.mesh import Mesh, face_area_vectors, face_areas, vertex_areas


def edge_dihedral_angles(X, mesh: Mesh):
    """Signed exterior dihedral angle θ_e at every edge, positive where the surface is convex:
    the angle between the outward normals of the two faces sharing the edge."""
    return _edge_lengths_and_angles(X, mesh)[1]


def _edge_lengths_and_angles(X, mesh: Mesh):
    """(ℓ_e, θ_e) of every edge, from one gather of the edges' ends and one of their faces' normals."""
    X = jnp.asarray(X)
    area_vectors = face_area_vectors(X, mesh)
    normals = (area_vectors / jnp.linalg.norm(area_vectors, axis=-1, keepdims=True))[mesh.edge_faces]
    n1, n2 = normals[:, 0], normals[:, 1]
    ends = X[mesh.edges]
    e = ends[:, 1] - ends[:, 0]
    lengths = jnp.linalg.norm(e, axis=-1)
    # face 0 of the edge traverses i→j; for a convex edge n1 × n2 points along i→j
    angles = jnp.arctan2(jnp.einsum("ei,ei->e", jnp.cross(n1, n2), e) / lengths, jnp.einsum("ei,ei->e", n1, n2))
    return lengths, angles


def integrated_mean_curvature(X, mesh: Mesh):
    """M_i = ¼ Σ_{edges e ∋ i} ℓ_e θ_e (Jülicher), the integral of the mean curvature (c₁ + c₂)/2
    over the barycentric cell of vertex i, shape (V,)."""
    lengths, angles = _edge_lengths_and_angles(X, mesh)
    quarter = 0.25 * lengths * angles
    return jnp.zeros(X.shape[0]).at[mesh.edges].add(jnp.stack([quarter, quarter], axis=1))


def bending_energies(X, mesh: Mesh, kappa_b):
    """The vertex terms 2 κ_b M_i² / A_i of :func:`bending_energy`, shape (V,): term i depends on
    vertex i and its neighbours only (:func:`sibm.mesh.closed_rings`)."""
    M = integrated_mean_curvature(X, mesh)
    return 2.0 * kappa_b * M**2 / vertex_areas(X, mesh)


def bending_energy(X, mesh: Mesh, kappa_b):
    """Helfrich energy (2.4), (κ_b/2) ∫ H² dA with H = c₁ + c₂, discretized after Jülicher as
    (κ_b/2) Σ_i (2 M_i / A_i)² A_i = 2 κ_b Σ_i M_i² / A_i with barycentric vertex areas A_i."""
    return jnp.sum(bending_energies(X, mesh, kappa_b))


def tension_energies(X, mesh: Mesh, sigma):
    """The face terms σ A_f of :func:`tension_energy`, shape (F,)."""
    return sigma * face_areas(X, mesh)


def tension_energy(X, mesh: Mesh, sigma):
    """Surface tension energy (2.5), σ × total area."""
    return jnp.sum(tension_energies(X, mesh, sigma))


class Reference(NamedTuple):
    """Reference (stress-free) geometry of each triangle, from a configuration Z."""

    metric_inverse: jnp.ndarray  # (F, 2, 2) G₀⁻¹ of eq. (2.8) in edge coordinates
    area: jnp.ndarray  # (F,) A₀ = ½ (det G₀)^½


def _edge_matrix(X, mesh: Mesh):
    """∂X/∂q for the linear triangle with q the barycentric edge coordinates: (F, 3, 2)."""
    X = jnp.asarray(X)
    f = mesh.faces
    return jnp.stack([X[f[:, 1]] - X[f[:, 0]], X[f[:, 2]] - X[f[:, 0]]], axis=-1)


def _metric(X, mesh: Mesh):
    D = _edge_matrix(X, mesh)
    return jnp.einsum("fia,fib->fab", D, D)  # G = (∂X/∂q)ᵀ(∂X/∂q), eq. (2.7)


@jax.jit
def reference_geometry(Z, mesh: Mesh) -> Reference:
    """The :class:`Reference` of configuration ``Z`` (compiled: it is called outside the step)."""
    G0 = _metric(Z, mesh)
    return Reference(jnp.linalg.inv(G0), 0.5 * jnp.sqrt(jnp.linalg.det(G0)))


def area_energies(X, mesh: Mesh, sigma, reference: Reference, m):
    """The face terms σ |(A_f − A₀,f)/A₀,f|^m A₀,f of :func:`area_energy`, shape (F,)."""
    A = face_areas(X, mesh)
    return sigma * jnp.abs((A - reference.area) / reference.area) ** m * reference.area


def area_energy(X, mesh: Mesh, sigma, reference: Reference, m):
    """Generalized area energy (2.6), σ Σ_f |(A_f − A₀,f)/A₀,f|^m A₀,f, with exponent m ≥ 1."""
    return jnp.sum(area_energies(X, mesh, sigma, reference, m))


def shear_stretch_invariant(X, mesh: Mesh, reference: Reference):
    """tr(G G₀⁻¹)(det G / det G₀)^{−½} − 2 per triangle, the integrand of (2.9); equals
    (λ₁² + λ₂²)/(λ₁λ₂) − 2 of (2.10). Uses (det G)^½ = 2A."""
    trace = jnp.einsum("fab,fba->f", _metric(X, mesh), reference.metric_inverse)
    return trace * reference.area / face_areas(X, mesh) - 2.0


def shear_energies(X, mesh: Mesh, kappa_s, reference: Reference):
    """The face terms (κ_s/2)[tr(G G₀⁻¹)(det G/det G₀)^{−½} − 2] A₀,f of :func:`shear_energy`, (F,)."""
    return 0.5 * kappa_s * shear_stretch_invariant(X, mesh, reference) * reference.area


def shear_energy(X, mesh: Mesh, kappa_s, reference: Reference):
    """2-D neo-Hookean shear energy (2.9), (κ_s/2) Σ_f [tr(G G₀⁻¹)(det G/det G₀)^{−½} − 2] A₀,f.

    The q-integral of (det G₀)^½ over a linear triangle is its reference area A₀ (docs/membrane/shear.md).
    Small simple shear γ costs ½ κ_s γ² A₀: the shear modulus is κ_s.
    """
    return jnp.sum(shear_energies(X, mesh, kappa_s, reference))
