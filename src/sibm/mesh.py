"""Triangulated closed surfaces: the icosphere, triangle and vertex geometry, enclosed volume,
and mesh-quality measures usable as run-time diagnostics.

Topology (faces, edges) is NumPy integer data fixed for a run; geometry functions are pure JAX
functions of the vertex positions ``X`` of shape (V, 3), so they can be differentiated and jitted.
Faces are oriented counter-clockwise seen from outside, so face normals point outward.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Mesh(NamedTuple):
    """Topology of a closed oriented triangle mesh (a pytree of integer arrays)."""

    faces: np.ndarray  # (F, 3) vertex indices, counter-clockwise from outside
    edges: np.ndarray  # (E, 2) vertex indices (i, j), i < j
    edge_faces: np.ndarray  # (E, 2) the two faces sharing each edge: the one holding i→j first

    @property
    def n_vertices(self) -> int:
        return int(np.max(self.faces)) + 1


def mesh_from_faces(faces) -> Mesh:
    """Build edges and edge–face adjacency; raises if the surface is not closed and oriented."""
    faces = np.asarray(faces, dtype=np.int64)
    directed = {}
    for f, (a, b, c) in enumerate(faces):
        for i, j in ((a, b), (b, c), (c, a)):
            if (i, j) in directed:
                raise ValueError(f"edge {i}->{j} appears twice: faces are not consistently oriented")
            directed[(i, j)] = f
    edges, edge_faces = [], []
    for (i, j), f in directed.items():
        if i < j:
            if (j, i) not in directed:
                raise ValueError(f"edge {i}-{j} has one face: the surface is not closed")
            edges.append((i, j))
            edge_faces.append((f, directed[(j, i)]))
    if len(edges) * 2 != len(directed):
        raise ValueError("the surface is not closed")
    return Mesh(faces, np.array(edges, dtype=np.int64), np.array(edge_faces, dtype=np.int64))


def vertex_colouring(mesh: Mesh) -> np.ndarray:
    """A colour per vertex (0, 1, …), no two adjacent vertices alike (:func:`dsatur` on the edges):
    four or five colours on the icospheres of levels 1–5 (a triangulation with odd-degree vertices
    needs at least four)."""
    return dsatur(mesh.n_vertices, np.asarray(mesh.edges))


def dsatur(n: int, pairs) -> np.ndarray:
    """A colour per node 0 … n−1, no two nodes of a pair in ``pairs`` (an (M, 2) array) alike, by
    DSatur (Brélaz 1979): colour next the node whose neighbours show the most distinct colours
    (ties: the most uncoloured neighbours), with the least colour its neighbours leave."""
    neighbours = [set() for _ in range(n)]
    for i, j in np.asarray(pairs).reshape(-1, 2):
        if i != j:
            neighbours[i].add(j)
            neighbours[j].add(i)
    colour = np.full(n, -1)
    seen = [set() for _ in range(n)]
    saturation, uncoloured = np.zeros(n), np.array([len(nb) for nb in neighbours], dtype=float)
    for _ in range(n):
        v = int(np.argmax(np.where(colour < 0, saturation * n + uncoloured, -1.0)))
        colour[v] = next(c for c in range(n) if c not in seen[v])
        for u in neighbours[v]:
            seen[u].add(colour[v])
            saturation[u], uncoloured[u] = len(seen[u]), uncoloured[u] - 1
    return colour


def fewer_colours(n: int, pairs, colour, seed: int = 0, max_iterations: int = 5000) -> np.ndarray:
    """A proper colouring of the graph on nodes 0 … n−1 with edges ``pairs`` in as few colours as
    tabu search finds from the proper ``colour`` (TabuCol, Hertz and de Werra 1987): for k one
    fewer than the colours held, the nodes of the last colour take random others, and each
    iteration moves one node in conflict to the colour that lowers the conflicts most (ties at
    random), a node not going back to a colour it left within 7–16 iterations unless that ends
    the conflicts. The first k at which ``max_iterations`` leave a conflict ends it; the last
    proper colouring is returned. Deterministic for a ``seed``. On the graph of the point test
    (:func:`sibm.metropolis.point_classes`) it takes DSatur's 12 colours to 9 on the 2562-vertex
    icosphere (the largest vertex with its neighbours, 7 nodes that all conflict, bounds it below)."""
    pairs = np.asarray(pairs).reshape(-1, 2)
    pairs = np.unique(np.sort(pairs[pairs[:, 0] != pairs[:, 1]], axis=1), axis=0)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    heads, tails = both[:, 0], both[:, 1]
    start = np.searchsorted(heads, np.arange(n + 1))
    nodes, barred = np.arange(n), np.iinfo(np.int64).max
    rng = np.random.default_rng(seed)
    best = np.asarray(colour).copy()
    while best.max() > 0:
        k = int(best.max())
        c = best.copy()
        c[c == k] = rng.integers(0, k, np.sum(c == k))
        conflicting = np.zeros((n, k), np.int64)  # node, colour: neighbours of that colour
        np.add.at(conflicting, (heads, c[tails]), 1)
        tabu_until = np.zeros((n, k), np.int64)
        conflicts = int(conflicting[nodes, c].sum()) // 2
        for iteration in range(1, max_iterations + 1):
            if not conflicts:
                break
            bad = np.flatnonzero(conflicting[nodes, c] > 0)
            delta = conflicting[bad] - conflicting[bad, c[bad]][:, None]
            allowed = (tabu_until[bad] <= iteration) | (conflicts + delta == 0)
            allowed[np.arange(bad.size), c[bad]] = False
            delta = np.where(allowed, delta, barred)
            if delta.min() == barred:
                continue
            rows, cols = np.nonzero(delta == delta.min())
            pick = rng.integers(rows.size)
            v, new, old = bad[rows[pick]], cols[pick], c[bad[rows[pick]]]
            around = tails[start[v]:start[v + 1]]
            conflicting[around, old] -= 1
            conflicting[around, new] += 1
            c[v] = new
            tabu_until[v, old] = iteration + 7 + rng.integers(10)
            conflicts += int(delta.min())
        if conflicts:
            return best
        best = c
    return best


def closed_rings(mesh: Mesh) -> np.ndarray:
    """Each vertex and its neighbours, (V, 1 + the largest degree), the vertex first, padded with
    −1: the vertices a vertex term of the bending energy depends on
    (:func:`sibm.membrane.bending_energies`)."""
    n_v = mesh.n_vertices
    rings = [[i] for i in range(n_v)]
    for i, j in np.asarray(mesh.edges):
        rings[i].append(j)
        rings[j].append(i)
    out = np.full((n_v, max(len(r) for r in rings)), -1)
    for i, ring in enumerate(rings):
        out[i, :len(ring)] = ring
    return out


ICOSPHERE_VERTEX_COUNTS = {level: 10 * 4**level + 2 for level in range(7)}


def icosphere(level: int):
    """Vertices (on the unit sphere) and :class:`Mesh` of the icosahedron subdivided ``level`` times:
    12, 42, 162, 642, 2562, 10242, 40962 vertices for levels 0–6."""
    if not isinstance(level, (int, np.integer)) or level < 0:
        raise ValueError(f"subdivision level {level!r}: must be a non-negative integer")
    t = (1.0 + 5.0**0.5) / 2.0
    vertices = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
                (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    V = [np.array(v, dtype=float) / np.linalg.norm(v) for v in vertices]
    F = np.array(faces)
    for _ in range(level):
        midpoint = {}

        def middle(i, j):
            key = (min(i, j), max(i, j))
            if key not in midpoint:
                m = V[i] + V[j]
                V.append(m / np.linalg.norm(m))
                midpoint[key] = len(V) - 1
            return midpoint[key]

        new = []
        for a, b, c in F:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = np.array(new)
    return np.array(V), mesh_from_faces(F)


def _face_vertices(X, mesh: Mesh):
    """(x₀, x₁, x₂) of every face, each (F, 3), from one gather."""
    corners = jnp.asarray(X)[mesh.faces]
    return corners[:, 0], corners[:, 1], corners[:, 2]


def face_area_vectors(X, mesh: Mesh):
    """½ (x₁ − x₀) × (x₂ − x₀) per face: outward normal times area, shape (F, 3)."""
    x0, x1, x2 = _face_vertices(X, mesh)
    return 0.5 * jnp.cross(x1 - x0, x2 - x0)


def face_areas(X, mesh: Mesh):
    """Triangle areas, shape (F,)."""
    return jnp.linalg.norm(face_area_vectors(X, mesh), axis=-1)


def face_normals(X, mesh: Mesh):
    """Outward unit normals of the triangles, shape (F, 3)."""
    a = face_area_vectors(X, mesh)
    return a / jnp.linalg.norm(a, axis=-1, keepdims=True)


def vertex_areas(X, mesh: Mesh):
    """Barycentric vertex areas: one third of the area of every incident triangle, shape (V,).
    They sum to the total area."""
    third = jnp.broadcast_to(face_areas(X, mesh)[:, None] / 3.0, mesh.faces.shape)
    return jnp.zeros(X.shape[0]).at[mesh.faces].add(third)


def mixed_voronoi_areas(X, mesh: Mesh):
    """Mixed Voronoi vertex areas (Meyer, Desbrun, Schröder & Barr 2003), shape (V,): the
    circumcentric Voronoi cell inside non-obtuse triangles; half the triangle for the vertex at an
    obtuse angle and a quarter for the other two. They sum to the total area and are the areas
    for which the area gradient −∂A/∂x_i equals 2 H_mean n A_i on smooth surfaces."""
    X = jnp.asarray(X)
    f = mesh.faces
    angles = triangle_angles(X, mesh)  # at vertex 0, 1, 2
    areas = face_areas(X, mesh)
    cot = 1.0 / jnp.tan(angles)
    p = [X[f[:, i]] for i in range(3)]
    contributions = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        # Voronoi part of vertex i: (|x_i − x_k|² cot θ_j + |x_i − x_j|² cot θ_k)/8
        voronoi = (jnp.sum((p[i] - p[k]) ** 2, axis=-1) * cot[:, j] + jnp.sum((p[i] - p[j]) ** 2, axis=-1) * cot[:, k]) / 8.0
        obtuse_here = angles[:, i] > jnp.pi / 2
        obtuse_elsewhere = jnp.any(angles > jnp.pi / 2, axis=-1) & ~obtuse_here
        contributions.append(jnp.where(obtuse_here, areas / 2, jnp.where(obtuse_elsewhere, areas / 4, voronoi)))
    return jnp.zeros(X.shape[0]).at[f].add(jnp.stack(contributions, axis=1))


def vertex_normals(X, mesh: Mesh):
    """Unit normals at the vertices: the normalized sum of incident area vectors, shape (V, 3)."""
    a = face_area_vectors(X, mesh)
    summed = jnp.zeros((X.shape[0], 3)).at[mesh.faces].add(jnp.repeat(a[:, None, :], 3, axis=1))
    return summed / jnp.linalg.norm(summed, axis=-1, keepdims=True)


def enclosed_volume(X, mesh: Mesh):
    """Signed volume Σ_f x₀·(x₁ × x₂)/6 (divergence theorem), positive for outward faces."""
    x0, x1, x2 = _face_vertices(X, mesh)
    return jnp.sum(jnp.einsum("fi,fi->f", x0, jnp.cross(x1, x2))) / 6.0


def total_area(X, mesh: Mesh):
    return jnp.sum(face_areas(X, mesh))


def triangle_angles(X, mesh: Mesh):
    """Interior angles of every triangle in radians, shape (F, 3) (angle at vertex 0, 1, 2)."""
    x0, x1, x2 = _face_vertices(X, mesh)

    def angle(p, q, r):  # angle at p
        u, v = q - p, r - p
        return jnp.arctan2(jnp.linalg.norm(jnp.cross(u, v), axis=-1), jnp.einsum("fi,fi->f", u, v))

    return jnp.stack([angle(x0, x1, x2), angle(x1, x2, x0), angle(x2, x0, x1)], axis=-1)


def edge_lengths(X, mesh: Mesh):
    X = jnp.asarray(X)
    return jnp.linalg.norm(X[mesh.edges[:, 1]] - X[mesh.edges[:, 0]], axis=-1)


def finer_than(X, mesh: Mesh, length: float) -> bool:
    """Whether the mesh's mean edge at X is shorter than ``length`` (the kernel width c: there the
    fluid barely moves the mesh-scale in-plane modes, docs/multirate.md)."""
    return bool(edge_lengths(X, mesh).mean() < length)


class MeshQuality(NamedTuple):
    smallest_angle_deg: float
    edge_length_ratio: float  # longest / shortest edge
    inverted_triangles: int


def inverted_triangles(X, mesh: Mesh):
    """Number of triangles whose outward normal points towards the vertex centroid (4.21).

    This definition suits the star-shaped vesicles of the paper; a triangle folded over its
    neighbours on a near-spherical membrane is caught by it.
    """
    x0, x1, x2 = _face_vertices(X, mesh)
    center = jnp.mean(jnp.asarray(X), axis=0)
    outward = jnp.einsum("fi,fi->f", face_area_vectors(X, mesh), (x0 + x1 + x2) / 3.0 - center)
    return jnp.sum(outward <= 0.0)


def mesh_quality(X, mesh: Mesh) -> MeshQuality:
    """Run-time diagnostics of a deformed mesh."""
    lengths = edge_lengths(X, mesh)
    return MeshQuality(
        float(jnp.degrees(jnp.min(triangle_angles(X, mesh)))),
        float(jnp.max(lengths) / jnp.min(lengths)),
        int(inverted_triangles(X, mesh)),
    )


def winding_number(points, X, mesh: Mesh):
    """Generalized winding number of the closed mesh around each point, shape (P,): 1 inside,
    0 outside (solid angles of the triangles, Van Oosterom & Strackee 1983, summed over 4π).
    Costs O(P · F); used by run-time checks, not in the step."""
    x0, x1, x2 = _face_vertices(X, mesh)
    a = x0[None] - points[:, None]
    b = x1[None] - points[:, None]
    c = x2[None] - points[:, None]
    la, lb, lc = (jnp.linalg.norm(v, axis=-1) for v in (a, b, c))
    numerator = jnp.einsum("pfi,pfi->pf", a, jnp.cross(b, c))
    dot = lambda u, v: jnp.einsum("pfi,pfi->pf", u, v)  # noqa: E731
    denominator = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la
    return jnp.sum(2.0 * jnp.arctan2(numerator, denominator), axis=-1) / (4.0 * jnp.pi)
