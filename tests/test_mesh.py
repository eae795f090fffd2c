"""Icosphere meshes, triangle and vertex geometry, quality diagnostics."""

import numpy as np
import pytest

from sibm.mesh import (
    ICOSPHERE_VERTEX_COUNTS,
    Mesh,
    closed_rings,
    dsatur,
    enclosed_volume,
    face_areas,
    fewer_colours,
    icosphere,
    inverted_triangles,
    mesh_from_faces,
    mesh_quality,
    total_area,
    vertex_areas,
    vertex_colouring,
    vertex_normals,
)


@pytest.mark.parametrize("level", range(7))
def test_icosphere_counts_and_euler_characteristic(level):
    V, mesh = icosphere(level)
    assert len(V) == ICOSPHERE_VERTEX_COUNTS[level] == [12, 42, 162, 642, 2562, 10242, 40962][level]
    assert len(V) - len(mesh.edges) + len(mesh.faces) == 2
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-15)


def test_volume_and_area_converge_to_sphere():
    R = 3.0
    vol_err, area_err = [], []
    for level in range(1, 6):
        V, mesh = icosphere(level)
        vol_err.append(4 * np.pi * R**3 / 3 - float(enclosed_volume(R * V, mesh)))
        area_err.append(4 * np.pi * R**2 - float(total_area(R * V, mesh)))
    for errors in (vol_err, area_err):
        ratios = np.array(errors[:-1]) / np.array(errors[1:])
        assert np.all(errors > np.zeros(5)) and np.all((ratios > 3.5) & (ratios < 4.5)), ratios
    assert vol_err[-1] < 1e-3 * 4 * np.pi * R**3 / 3


def test_geometry_against_direct_formulas():
    rng = np.random.default_rng(0)
    V, mesh = icosphere(2)
    X = V * (1 + 0.1 * rng.normal(size=(len(V), 1))) + 5.0
    a, b, c = (X[mesh.faces[:, i]] for i in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    np.testing.assert_allclose(face_areas(X, mesh), areas, rtol=1e-14)
    np.testing.assert_allclose(np.sum(vertex_areas(X, mesh)), areas.sum(), rtol=1e-14)
    # volume is translation invariant for a closed surface
    np.testing.assert_allclose(float(enclosed_volume(X, mesh)), float(enclosed_volume(X - 5.0, mesh)), rtol=1e-12)
    # sphere: vertex normal → position; area weighting is first-order accurate at the
    # icosphere's irregular vertices, so the largest error halves per level
    errors = []
    for level in (2, 3, 4):
        Vl, ml = icosphere(level)
        errors.append(np.max(np.linalg.norm(np.asarray(vertex_normals(Vl, ml)) - Vl, axis=1)))
    assert errors[0] < 0.03 and errors[1] < errors[0] / 1.8 and errors[2] < errors[1] / 1.8, errors


def test_quality_and_inversion_diagnostics():
    V, mesh = icosphere(3)
    q = mesh_quality(V, mesh)
    assert 54.0 < q.smallest_angle_deg < 60.0 and 1.0 < q.edge_length_ratio < 1.25 and q.inverted_triangles == 0
    X = V.copy()
    neighbour = mesh.edges[mesh.edges[:, 0] == 0][0, 1]
    X[0] = 2 * V[neighbour] - V[0]  # fold vertex 0 over a neighbour: its triangles flip
    assert int(inverted_triangles(X, mesh)) > 0
    assert mesh_quality(X, mesh).smallest_angle_deg < q.smallest_angle_deg


def test_open_or_misoriented_surfaces_are_rejected():
    _, mesh = icosphere(0)
    with pytest.raises(ValueError, match="not closed"):
        mesh_from_faces(mesh.faces[:-1])
    flipped = mesh.faces.copy()
    flipped[0] = flipped[0][::-1]
    with pytest.raises(ValueError, match="oriented"):
        mesh_from_faces(flipped)
    assert isinstance(mesh, Mesh)


@pytest.mark.parametrize("level, colours", [(1, 4), (2, 4), (3, 5), (4, 5), (5, 5)])
def test_vertex_colouring_leaves_no_edge_within_a_colour(level, colours):
    """DSatur on the icospheres: every edge joins two colours, with at most five colours (at
    least four: the icosahedron's degree-5 vertices rule out three)."""
    mesh = icosphere(level)[1]
    colour = vertex_colouring(mesh)
    assert np.all(colour[mesh.edges[:, 0]] != colour[mesh.edges[:, 1]])
    assert set(colour) == set(range(colours))


def _ring_conflicts(mesh):
    """The pairs of vertices in one closed ring (a vertex and its neighbours): the graph of the
    point-by-point Metropolis test's classes."""
    rings = closed_rings(mesh)
    return np.array([(a, b) for ring in rings for a in ring[ring >= 0] for b in ring[ring >= 0] if a < b])


@pytest.mark.parametrize("level, dsatur_colours, fewer", [(1, 10, 8), (2, 11, 9), (4, 12, 9)])
def test_tabu_search_takes_a_proper_colouring_to_fewer_colours(level, dsatur_colours, fewer):
    """sibm.mesh.fewer_colours from DSatur on the ring graph of the icospheres: still proper, with
    the colours measured (10 → 8, 11 → 9, 12 → 9), never below the largest ring (a clique), and the
    same for the same seed."""
    mesh = icosphere(level)[1]
    pairs = _ring_conflicts(mesh)
    start = dsatur(mesh.n_vertices, pairs)
    colour = fewer_colours(mesh.n_vertices, pairs, start)
    assert start.max() + 1 == dsatur_colours and colour.max() + 1 == fewer
    assert set(colour) == set(range(fewer)) and np.all(colour[pairs[:, 0]] != colour[pairs[:, 1]])
    assert fewer >= (closed_rings(mesh) >= 0).sum(axis=1).max()
    np.testing.assert_array_equal(colour, fewer_colours(mesh.n_vertices, pairs, start))


def test_tabu_search_keeps_an_optimal_colouring_and_an_edgeless_graph():
    """A triangle needs its three colours (the search for two fails and the start comes back); a
    graph without edges keeps its single colour."""
    triangle = np.array([[0, 1], [1, 2], [0, 2]])
    np.testing.assert_array_equal(fewer_colours(3, triangle, np.array([0, 1, 2]), max_iterations=50), [0, 1, 2])
    np.testing.assert_array_equal(fewer_colours(4, np.zeros((0, 2), int), np.zeros(4, int)), np.zeros(4))
