"""Solute potentials (3.9)–(3.16), (4.8) and the cell list."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.energy import Points
from sibm.mesh import icosphere, total_area
from sibm.terms import membrane_wall
from sibm.solutes import (
    CELL_AREA_FACTOR,
    CELL_SLOT_COST,
    barrier_climbs,
    cell_overflow,
    make_cell_grid,
    minimum_image,
    nearest_vertices,
    neighbour_lists_hold,
    neighbour_rule,
    spring_energy,
    wall_energy_all_pairs,
    wall_energy_cells,
    wall_energy_listed,
    wall_strength_for_barrier,
    well_energy,
    well_strength_for_barrier,
)

L, C = 200.0, 200.0 / 32


def _vesicle(center, level=3, R=40.0, seed=0):
    V, mesh = icosphere(level)
    rng = np.random.default_rng(seed)
    return center + R * V * (1 + 0.02 * rng.normal(size=(len(V), 1))), mesh


def _solutes_near(X_membrane, n, seed):
    """Solutes within the interaction shell of random vertices."""
    rng = np.random.default_rng(seed)
    picks = X_membrane[rng.integers(0, len(X_membrane), n)]
    return picks + rng.uniform(-1.8 * C, 1.8 * C, size=(n, 3))


@pytest.mark.parametrize("center", [np.full(3, L / 2), np.array([1.0, L - 2.0, 0.5])])
def test_cell_list_equals_all_pairs(center):
    """Including a vesicle straddling the periodic boundary in all three directions."""
    X, _ = _vesicle(center)
    P = _solutes_near(X, 60, seed=1)
    cells = make_cell_grid(X, C, L, cost_rule=False)
    assert cells is not None and cells.cells_per_side == 16
    Xj, Pj = jnp.asarray(X), jnp.asarray(P)
    e_all = wall_energy_all_pairs(Xj, Pj, 3.0, C, L)
    e_cells = wall_energy_cells(Xj, Pj, 3.0, C, cells)
    assert float(e_all) > 0 and abs(float(e_cells) - float(e_all)) < 1e-12 * float(e_all)
    for argnum in (0, 1):
        g_all = jax.grad(wall_energy_all_pairs, argnums=argnum)(Xj, Pj, 3.0, C, L)
        g_cells = jax.grad(wall_energy_cells, argnums=argnum)(Xj, Pj, 3.0, C, cells)
        np.testing.assert_allclose(g_cells, g_all, atol=1e-12 * np.abs(g_all).max())
    assert not bool(cell_overflow(Xj, cells))
    crowded = np.concatenate([X, np.repeat(X[:1], cells.capacity + 1, axis=0)])
    assert bool(cell_overflow(jnp.asarray(crowded), cells))


def _listed_vesicle(center=np.full(3, L / 2)):
    X, mesh = _vesicle(center)
    P = _solutes_near(X, 60, seed=2)
    rule = neighbour_rule(len(X), len(P), float(total_area(jnp.asarray(X), mesh)) / len(X), C)
    return jnp.asarray(X), jnp.asarray(P), rule


@pytest.mark.parametrize("center", [np.full(3, L / 2), np.array([1.0, L - 2.0, 0.5])])
def test_neighbour_lists_hold_exactly_the_vertices_within_their_radius(center):
    """Each solute's list is the set of vertices within 4c (its room: twice a flat membrane's), the
    reach is the radius, and the energy and both gradients over the lists are all pairs' (across the
    periodic boundary too)."""
    X, P, rule = _listed_vesicle(center)
    assert rule.radius == 4 * C and 2 * rule.count <= len(X)
    lists = nearest_vertices(X, P, rule, L)
    distance = np.linalg.norm(np.asarray(minimum_image(P[:, None] - X[None], L)), axis=-1)
    for row, vertex, listed in zip(distance, np.asarray(lists.vertex), np.asarray(lists.listed)):
        assert set(vertex[listed]) == set(np.flatnonzero(row < rule.radius))
    np.testing.assert_array_equal(lists.reach, rule.radius)
    assert bool(neighbour_lists_hold(lists, X, P, C, L))
    e_all, e_listed = wall_energy_all_pairs(X, P, 3.0, C, L), wall_energy_listed(X, P, 3.0, C, L, lists)
    assert float(e_all) > 0 and abs(float(e_listed) - float(e_all)) < 1e-12 * float(e_all)
    for argnum in (0, 1):
        g_all = jax.grad(wall_energy_all_pairs, argnums=argnum)(X, P, 3.0, C, L)
        g_listed = jax.grad(wall_energy_listed, argnums=argnum)(X, P, 3.0, C, L, lists)
        np.testing.assert_allclose(g_listed, g_all, atol=1e-12 * np.abs(g_all).max())


def test_a_full_list_reaches_to_the_nearest_vertex_it_leaves_out():
    """A list with room for 3 holds the first 3 vertices within its radius in index order."""
    X, P, rule = _listed_vesicle()
    short = type(rule)(3, rule.radius)
    lists = nearest_vertices(X, P, short, L)
    distance = np.linalg.norm(np.asarray(minimum_image(P[:, None] - X[None], L)), axis=-1)
    for row, vertex, reach in zip(distance, np.asarray(lists.vertex), np.asarray(lists.reach)):
        inside = np.flatnonzero(row < rule.radius)
        np.testing.assert_array_equal(vertex, inside[:3])
        assert reach == pytest.approx(row[inside[3:]].min() if len(inside) > 3 else rule.radius, rel=1e-12)


def test_neighbour_lists_hold_until_the_triangle_inequality_says_a_pair_may_have_entered():
    """Moving one solute by reach − 2c ∓ 0.01 nm, or one vertex by as much, keeps or breaks the lists."""
    X, P, rule = _listed_vesicle()
    lists = nearest_vertices(X, P, rule, L)
    margin = rule.radius - 2 * C
    u = np.array([0.6, -0.8, 0.0])
    for step, holds in ((margin - 0.01, True), (margin + 0.01, False)):
        assert bool(neighbour_lists_hold(lists, X, P.at[5].add(step * u), C, L)) is holds
        assert bool(neighbour_lists_hold(lists, X.at[17].add(step * u), P, C, L)) is holds


def test_the_listed_interaction_falls_back_to_all_pairs_where_its_lists_no_longer_hold():
    """With lists built elsewhere (the solutes since moved onto other vertices), the listed sum alone
    is wrong, and the term (terms.membrane_wall) is still the exact energy and gradient."""
    X, P, rule = _listed_vesicle()
    P_new = _solutes_near(np.asarray(X), 60, seed=3)
    stale = nearest_vertices(X, P, rule, L)
    params = {"strength": 3.0, "c": C, "L": L, "cells": None}
    exact = lambda P_: membrane_wall(Points(X, P_), params, 0.0)  # noqa: E731
    listed = lambda P_: membrane_wall(Points(X, P_), {**params, "neighbours": stale}, 0.0)  # noqa: E731
    assert not bool(neighbour_lists_hold(stale, X, jnp.asarray(P_new), C, L))
    assert abs(float(wall_energy_listed(X, jnp.asarray(P_new), 3.0, C, L, stale)) - float(exact(P_new))) > 0.1 * float(exact(P_new))
    for P_ in (P, jnp.asarray(P_new)):
        assert abs(float(listed(P_)) - float(exact(P_))) <= 1e-12 * float(exact(P_))
        np.testing.assert_allclose(jax.grad(listed)(P_), jax.grad(exact)(P_), atol=1e-12 * np.abs(jax.grad(exact)(P_)).max())


def test_wall_forces_match_differences_and_obey_newtons_third_law():
    X, _ = _vesicle(np.full(3, L / 2))
    P = _solutes_near(X, 30, seed=2)
    energy = lambda Xm, Xp: wall_energy_all_pairs(Xm, Xp, 2.0, C, L)  # noqa: E731
    Fm, Fp = (-g for g in jax.grad(energy, argnums=(0, 1))(jnp.asarray(X), jnp.asarray(P)))
    np.testing.assert_allclose(np.sum(Fm, axis=0) + np.sum(Fp, axis=0), 0.0, atol=1e-13 * np.abs(Fp).sum())
    rng = np.random.default_rng(3)
    for _ in range(4):
        dX, dP = rng.normal(size=X.shape), rng.normal(size=P.shape)
        eps = 1e-6
        fd = (float(energy(X + eps * dX, P + eps * dP)) - float(energy(X - eps * dX, P - eps * dP))) / (2 * eps)
        assert abs(fd + np.sum(Fm * dX) + np.sum(Fp * dP)) < 1e-7 * (np.abs(Fm).sum() + np.abs(Fp).sum())


def test_solute_force_is_eq_3_13():
    """F_prt^(k) = Σ_ℓ Θ′(R_kℓ) (X_ℓ − X_k)/R_kℓ Δq with Θ′ = λ φ′(R/c)/c² (3.13), (3.16)."""
    from sibm.kernel import phi_prime

    X, _ = _vesicle(np.full(3, L / 2))
    P = _solutes_near(X, 5, seed=4)
    strength = 2.0
    F = -np.asarray(jax.grad(wall_energy_all_pairs, argnums=1)(jnp.asarray(X), jnp.asarray(P), strength, C, L))
    for k in range(len(P)):
        d = X - P[k]
        R = np.linalg.norm(d, axis=1)
        expected = np.sum((strength * np.asarray(phi_prime(R / C)) / C**2)[:, None] * d / R[:, None], axis=0)
        np.testing.assert_allclose(F[k], expected, atol=1e-12 * np.abs(expected).max())


def test_barrier_strength_gives_the_requested_climb():
    """On fresh directions the mean climb is the requested 15 within the two estimates' sampling error."""
    center = np.full(3, L / 2)
    X, _ = _vesicle(center, level=4, R=60.0)
    fit = barrier_climbs(X, center, C, L, directions=256, seed=0)
    strength = wall_strength_for_barrier(X, center, 15.0, C, L, directions=256, seed=0)
    check = strength * barrier_climbs(X, center, C, L, directions=256, seed=1)
    se = np.sqrt(np.var(check) / check.size + (15.0 * np.std(fit) / np.mean(fit)) ** 2 / fit.size)
    assert abs(check.mean() - 15.0) < 4 * se


def test_spring_energy_and_force():
    rng = np.random.default_rng(6)
    P = rng.uniform(0, L, size=(6, 3))
    P[1] = P[0] + [1.0, -2.0, 0.5]
    pairs = jnp.asarray([[0, 1], [2, 3], [4, 5]])
    P[3] = [L - 1.0, 3.0, 4.0]
    P[2] = [1.0, 3.0, 4.0]  # across the periodic boundary: separation 2
    e = float(spring_energy(jnp.asarray(P), pairs, 4.0, L))
    d45 = P[4] - P[5]
    d45 -= L * np.round(d45 / L)
    assert abs(e - 0.5 * 4.0 * (1 + 4 + 0.25 + 4.0 + d45 @ d45)) < 1e-10
    F = -np.asarray(jax.grad(spring_energy)(jnp.asarray(P), pairs, 4.0, L))
    np.testing.assert_allclose(F[0], 4.0 * (P[1] - P[0]), rtol=1e-13)  # (3.15)
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-12)


def test_spherical_well_barrier_and_forces():
    center, R, c = np.zeros(3), 25.0, 2.0
    lam = well_strength_for_barrier(15.0, c)
    e = lambda r: float(well_energy(jnp.asarray([[r, 0.0, 0.0]]), center, R, lam, c))  # noqa: E731
    assert abs(e(R) - e(R - c) - 15.0) < 1e-12
    assert e(R - 2 * c) == 0.0 and e(10.0) == 0.0
    P = jnp.asarray([[R - 0.5, 1.0, 0.0], [0.0, R + 0.7, -1.0], [3.0, 4.0, 5.0]])
    F = -np.asarray(jax.grad(well_energy)(P, center, R, lam, c))
    rhat = np.asarray(P) / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.sum(F[0] * rhat[0]) < 0  # inside the peak: pushed inward
    assert np.sum(F[1] * rhat[1]) > 0  # outside the peak: pushed outward
    np.testing.assert_allclose(np.cross(F, rhat), 0.0, atol=1e-12)  # central
    assert np.all(F[2] == 0)


def test_cell_capacity_has_room_for_the_membrane_a_cell_can_hold():
    """A sparse initial occupancy (a few vertices per cell) is not the bound: with the membrane's
    area per vertex the capacity covers CELL_AREA_FACTOR w² of membrane."""
    V, mesh = icosphere(2)
    X = 50.0 + 30.0 * V
    a_v = float(total_area(jnp.asarray(X), mesh)) / len(X)
    plain = make_cell_grid(X, 6.25, 100.0, cost_rule=False)
    sized = make_cell_grid(X, 6.25, 100.0, area_per_vertex=a_v, cost_rule=False)
    assert sized.capacity == max(plain.capacity, int(np.ceil(CELL_AREA_FACTOR * sized.width**2 / a_v)))
    assert sized.capacity > plain.capacity  # here the area bound is the larger


def test_cell_list_only_where_its_slots_are_cheaper_than_all_pairs():
    """The cost rule: all pairs (None) when CELL_SLOT_COST · 27 · capacity ≥ N_v, as for the
    162-vertex reduced vesicle; the cell list for the 2562-vertex one."""
    for level, R, L_box, cheaper in ((2, 40.0, 156.25, False), (4, 100.0, 500.0, True)):
        V, mesh = icosphere(level)
        X = L_box / 2 + R * V
        a_v = float(total_area(jnp.asarray(X), mesh)) / len(X)
        cells = make_cell_grid(X, 7.8125, L_box, area_per_vertex=a_v, cost_rule=False)
        chosen = make_cell_grid(X, 7.8125, L_box, area_per_vertex=a_v)
        assert (CELL_SLOT_COST * 27 * cells.capacity < len(X)) == cheaper
        assert (chosen == cells) if cheaper else chosen is None
