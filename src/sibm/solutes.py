"""Solute particles: the solute–membrane potential Θ (3.9), (3.11), dimer springs Ψ (3.12), the
spherically symmetric well (4.8), and a cell list that makes Θ cost O(N_p + N_v) (§3.3).

All energies are pure functions of positions; forces are −∇ by automatic differentiation, so
(3.13)–(3.16) hold exactly and Newton's third law for Θ is automatic.
"""

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sibm.kernel import phi
from sibm.mesh import face_areas


def minimum_image(d, L):
    """Displacements wrapped into [−L/2, L/2) per component (periodic box of side L)."""
    return d - L * jnp.round(d / L)


def theta(R, c):
    """Θ(R)/λ = φ(R/c)/c, eq. (3.11): the solute–vertex potential per unit λ, support R < 2c."""
    return phi(R / c) / c


def _pair_distance(d):
    """|d| with a gradient that stays finite at d = 0 (where Θ′ = 0 anyway)."""
    sq = jnp.sum(d**2, axis=-1)
    safe = jnp.where(sq > 0, sq, 1.0)
    return jnp.where(sq > 0, jnp.sqrt(safe), 0.0)


def wall_energy_all_pairs(X_membrane, X_solutes, strength, c, L):
    """Σ_ℓ Σ_k λΔq Θ(|X_k − X_ℓ|)/λ of (3.9) over every pair, O(N_p N_v); ``strength`` = λΔq."""
    d = minimum_image(X_solutes[:, None, :] - X_membrane[None, :, :], L)
    return strength * jnp.sum(theta(_pair_distance(d), c))


@partial(jax.tree_util.register_dataclass, data_fields=[], meta_fields=["L", "cells_per_side", "capacity"])
@dataclass(frozen=True)
class CellGrid:
    """A periodic lattice of cubic cells of width ≥ 2c (the support of Θ) over the box, §3.3.

    ``capacity`` is the most membrane vertices a cell may hold; :func:`cell_overflow` tells when a
    configuration exceeds it. A pytree without leaves: all of it is static under ``jit``.
    """

    L: float
    cells_per_side: int
    capacity: int

    @property
    def width(self) -> float:
        return self.L / self.cells_per_side


CELL_AREA_FACTOR = 4.0
"""A cell of width w holds at most about CELL_AREA_FACTOR w² of membrane: a flat patch cuts at most
√2 w² (the cube's largest cross-section); the rest is room for curvature and roughness."""


CELL_SLOT_COST = 3.0
"""The threshold of the cost rule: one cell-list slot (a gathered vertex and its scattered force)
counted as this many pairs of the dense all-pairs sum. ``python benchmarks/bench_wall.py`` measures
0.6–4 (docs/performance.md); 3 picks the faster method in every measured case (162–10242 vertices,
100–1000 solutes). The rule ignores N_p and the per-step sort, which favour all pairs below ~100
solutes on large meshes (not measured)."""


def make_cell_grid(X_membrane, c, L, margin: float = 2.0, area_per_vertex: float | None = None,
                   cost_rule: bool = True) -> CellGrid | None:
    """Cells of width ≥ 2c with room for ``margin`` × the largest occupancy of ``X_membrane``,
    and, given the membrane's ``area_per_vertex``, for ``CELL_AREA_FACTOR`` w² of membrane (a few
    vertices per cell can double by thermal motion alone); ``None`` (all pairs) when the box holds
    fewer than 3 cells per side or, with ``cost_rule``, when a solute's 27 · capacity slots cost
    more than its N_v pairs at ``CELL_SLOT_COST`` pairs per slot."""
    n = int(math.floor(L / (2.0 * c)))
    if n < 3:
        return None
    probe = CellGrid(float(L), n, 1)
    counts = np.bincount(np.asarray(jax.jit(_cell_index, static_argnums=1)(jnp.asarray(X_membrane), probe)), minlength=n**3)
    capacity = margin * max(1, counts.max())
    if area_per_vertex is not None:
        capacity = max(capacity, CELL_AREA_FACTOR * probe.width**2 / area_per_vertex)
    cells = CellGrid(float(L), n, int(math.ceil(capacity)))
    if cost_rule and CELL_SLOT_COST * 27 * cells.capacity >= len(X_membrane):
        return None
    return cells


def _cell_coordinates(X, cells: CellGrid):
    n = cells.cells_per_side
    return jnp.clip(jnp.floor(jnp.mod(X, cells.L) / cells.width).astype(jnp.int32), 0, n - 1)


def _cell_index(X, cells: CellGrid):
    n = cells.cells_per_side
    ijk = _cell_coordinates(X, cells)
    return (ijk[..., 0] * n + ijk[..., 1]) * n + ijk[..., 2]


class CellLookup(NamedTuple):
    order: jnp.ndarray  # membrane vertices sorted by cell
    start: jnp.ndarray  # (n³,) first sorted position of each cell
    count: jnp.ndarray  # (n³,) vertices in each cell


def build_cells(X_membrane, cells: CellGrid) -> CellLookup:
    """Sort the membrane vertices into cells: O(N_v log N_v + n³); the counts by a histogram and
    the starts by their running sum (cheaper than two binary searches over all n³ cells)."""
    index = _cell_index(X_membrane, cells)
    order = jnp.argsort(index)
    count = jnp.bincount(index, length=cells.cells_per_side**3)
    return CellLookup(order, jnp.cumsum(count) - count, count)


def cell_overflow(X_membrane, cells: CellGrid):
    """True when some cell holds more vertices than ``cells.capacity`` (forces would be wrong)."""
    return jnp.max(build_cells(X_membrane, cells).count) > cells.capacity


_NEIGHBOUR_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])


def wall_energy_cells(X_membrane, X_solutes, strength, c, cells: CellGrid):
    """The same energy as :func:`wall_energy_all_pairs`, visiting for each solute only the vertices
    in its own and the 26 neighbouring cells: O(N_p · 27 · capacity + N_v log N_v + n³)."""
    lookup = build_cells(X_membrane, cells)
    n = cells.cells_per_side
    home = _cell_coordinates(X_solutes, cells)  # (N_p, 3)
    neighbour = jnp.mod(home[:, None, :] + _NEIGHBOUR_OFFSETS[None], n)  # (N_p, 27, 3)
    flat = (neighbour[..., 0] * n + neighbour[..., 1]) * n + neighbour[..., 2]
    slot = jnp.arange(cells.capacity)
    position = lookup.start[flat][..., None] + slot  # (N_p, 27, cap)
    valid = slot < lookup.count[flat][..., None]
    vertex = lookup.order[jnp.clip(position, 0, X_membrane.shape[0] - 1)]
    d = minimum_image(X_solutes[:, None, None, :] - X_membrane[vertex], cells.L)
    return strength * jnp.sum(jnp.where(valid, theta(_pair_distance(d), c), 0.0))


NEIGHBOUR_REACH = 4.0
"""A solute's neighbour list holds the membrane vertices within NEIGHBOUR_REACH · c of it: a margin
of 2c beyond Θ's support 2c, so that a list built at the start of a step holds over its substeps
(thermal slip over 1 ns, √(2k_BTΔt/γ), is 1.0–2.3 nm at γ = 5e6–1e6)."""

NEIGHBOUR_ROOM = 2.0
"""A list has room for NEIGHBOUR_ROOM × the vertices that a flat membrane through the solute puts
within the reach (curvature, roughness, a fold); vertices past its end shorten the reach."""


@partial(jax.tree_util.register_dataclass, data_fields=[], meta_fields=["count", "radius"])
@dataclass(frozen=True)
class NeighbourRule:
    """Each solute's neighbour list: the membrane vertices within ``radius``, at most ``count``
    of them (static under ``jit``)."""

    count: int
    radius: float


def neighbour_rule(n_vertices: int, n_solutes: int, area_per_vertex: float, c: float) -> NeighbourRule | None:
    """radius NEIGHBOUR_REACH · c, count ⌈NEIGHBOUR_ROOM π radius² / area_per_vertex⌉; ``None`` (no
    lists) without solutes or when the count is more than half the mesh (a list saves little then)."""
    radius = NEIGHBOUR_REACH * c
    count = int(math.ceil(NEIGHBOUR_ROOM * math.pi * radius**2 / area_per_vertex))
    if n_solutes == 0 or 2 * count > n_vertices:
        return None
    return NeighbourRule(count, float(radius))


class NeighbourList(NamedTuple):
    """Each solute's listed membrane vertices at the positions the lists were built at."""

    vertex: jnp.ndarray  # (N_p, count) vertex indices
    listed: jnp.ndarray  # (N_p, count) whether the slot holds a vertex
    reach: jnp.ndarray  # (N_p,) distance from each solute to its nearest vertex not listed, at build (a lower bound)
    membrane: jnp.ndarray  # (N_v, 3) the positions at build
    solutes: jnp.ndarray  # (N_p, 3)


def nearest_vertices(X_membrane, X_solutes, rule: NeighbourRule, L) -> NeighbourList:
    """The neighbour lists at (X_membrane, X_solutes), by one pass over all pairs: the vertices within
    ``rule.radius`` in index order (the s-th found by a binary search of their running count), and
    as reach the smaller of the radius and the distance of the nearest vertex past the list's end."""
    n_v = X_membrane.shape[0]
    distance = _pair_distance(minimum_image(X_solutes[:, None, :] - X_membrane[None, :, :], L))
    inside = distance < rule.radius
    found = jnp.cumsum(inside, axis=1)  # (N_p, N_v): vertices within the radius up to and including j
    slots = jnp.arange(1, rule.count + 1)
    vertex = jax.vmap(lambda row: jnp.searchsorted(row, slots, side="left"))(found)  # the slot-th vertex found
    reach = jnp.min(jnp.where(inside & (found > rule.count), distance, rule.radius), axis=1)
    return NeighbourList(jnp.minimum(vertex, n_v - 1), vertex < n_v, reach, X_membrane, X_solutes)


def neighbour_lists_hold(lists: NeighbourList, X_membrane, X_solutes, c, L):
    """True when no pair left out of ``lists`` can be within Θ's support 2c: by the triangle
    inequality on the periodic box, reach_ℓ − |ΔX_ℓ| − max_k |ΔX_k| ≥ 2c for every solute ℓ, the
    displacements taken from the positions the lists were built at."""
    moved = lambda X, X0: jnp.linalg.norm(minimum_image(X - X0, L), axis=-1)  # noqa: E731
    return jnp.all(lists.reach - moved(X_solutes, lists.solutes) - jnp.max(moved(X_membrane, lists.membrane)) >= 2.0 * c)


def wall_energy_listed(X_membrane, X_solutes, strength, c, L, lists: NeighbourList):
    """The energy of :func:`wall_energy_all_pairs` over the listed pairs only: equal to it while
    :func:`neighbour_lists_hold`, O(N_p · count)."""
    d = minimum_image(X_solutes[:, None, :] - X_membrane[lists.vertex], L)
    return strength * jnp.sum(jnp.where(lists.listed, theta(_pair_distance(d), c), 0.0))


def barrier_climbs(X_membrane, center, c, L, directions: int = 64, seed: int = 0):
    """Per unit λΔq, the rise of Θ summed over the mesh as a solute moves radially from R − c to R
    along ``directions`` random directions, R the radius of the vertex nearest in direction.
    NumPy array of shape (directions,); computed once per run with all pairs."""
    X = np.asarray(X_membrane, dtype=float)
    rel = X - center
    radius = np.linalg.norm(rel, axis=1)
    u = np.random.default_rng(seed).normal(size=(directions, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    R = radius[np.argmax(u @ (rel / radius[:, None]).T, axis=1)][:, None]

    climbs = _theta_sums(jnp.asarray(center + R * u), X, c, L) - _theta_sums(jnp.asarray(center + (R - c) * u), X, c, L)
    return np.asarray(climbs)


@jax.jit
def _theta_sums(points, X_membrane, c, L):
    """Σ_ℓ Θ(|p − X_ℓ|)/λ for every point p (all pairs; compiled, as it is called outside the step)."""
    d = minimum_image(points[:, None, :] - X_membrane[None], L)
    return jnp.sum(theta(_pair_distance(d), c), axis=1)


def weakest_crossing_energy(X_membrane, mesh, strength, c, L):
    """Θ summed over the vertices (3.9) at the centroid of the largest triangle: the lowest energy
    a solute must reach to cross the membrane through a triangle (bulk energy 0)."""
    X = jnp.asarray(X_membrane)
    face = mesh.faces[int(np.argmax(np.asarray(face_areas(X, mesh))))]
    point = jnp.mean(X[face], axis=0)
    return float(strength * jnp.sum(theta(_pair_distance(minimum_image(point - X, L)), c)))


def wall_strength_for_barrier(X_membrane, center, barrier, c, L, directions: int = 64, seed: int = 0):
    """λΔq such that the mean of :func:`barrier_climbs` equals ``barrier`` (energy units): the
    solute–membrane barrier of Fig. 1 and §4.2, given in k_BT by the user and computed on the mesh."""
    climb = float(np.mean(barrier_climbs(X_membrane, center, c, L, directions, seed)))
    if climb <= 0:
        raise ValueError("the membrane gives no barrier between R − c and R: is the mesh too coarse for c?")
    return barrier / climb


def spring_energy(X_solutes, pairs, K, L):
    """Σ_{(k,j)∈𝒟} ½ K |X_k − X_j|², eq. (3.12): zero-rest-length dimer springs; ``pairs`` (D, 2)."""
    if pairs.shape[0] == 0:
        return jnp.asarray(0.0)
    d = minimum_image(X_solutes[pairs[:, 0]] - X_solutes[pairs[:, 1]], L)
    return 0.5 * K * jnp.sum(d**2)


def well_energy(X_solutes, center, R, strength, c):
    """Spherically symmetric well (4.8): λ Σ_k φ_c(|X_k − center| − R) with φ_c(r) = φ(r/c)/c as in
    (3.11); ``strength`` = λ. Not periodic: it confines to a ball, not to the box."""
    r = _pair_distance(X_solutes - center)
    return strength * jnp.sum(theta(r - R, c))


def well_strength_for_barrier(barrier, c):
    """λ of (4.8) with λ[φ_c(0) − φ_c(−c)] = barrier: φ(0) − φ(1) = ½ − ¼, so λ = 4c × barrier."""
    return barrier * c / (phi(0.0) - phi(1.0))
