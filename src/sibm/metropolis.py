"""Metropolis-adjusted slip substeps (``multirate.slip_metropolis``; docs/multirate.md,
"Metropolis-adjusted slip substeps").

The slip channel of the multirate step is overdamped Langevin dynamics with the slip mobility,
dX = Υ⁻¹F dt + √(2k_BT Υ⁻¹) dW (3.61)–(3.62). Here each substep moves the points class by class,
each class by the Euler–Maruyama proposal of that dynamics over δt followed by a
Metropolis–Hastings test (MALA, Roberts & Tweedie 1996), so that the substeps alone keep
exp(−Ẽ/k_BT) exactly at any δt; a rejected class stands still for that substep.

A class is a set of membrane vertices no two of which are adjacent (:func:`vertex_colouring`),
and one class also holds the solutes. The mobility of a mover then depends only on points that
do not move: with isotropic slip it is the constant 1/γ, with normal slip n_i n_iᵀ/γ, and the
vertex normal n_i (the normalized sum of the area vectors of the faces around i,
:func:`sibm.mesh.vertex_normals`) does not depend on x_i, since Σ ½(x_j − x_i) × (x_k − x_i) over
a closed fan is ½ Σ x_j × x_k. So a proposal moves each mover along its own lines, the move
leaves those lines as they are, and the reverse proposal from Y has the same lines: the
proposal ratio is that of Gaussians in the lines' coordinates, and the move is reversible with
respect to the Gibbs law on each set of states that share the non-movers' positions and the
movers' coordinates across their lines.
"""

from dataclasses import replace
from itertools import combinations
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np

from sibm.energy import ImmersedSystem
from sibm.mesh import dsatur, fewer_colours, vertex_colouring
from sibm.terms import LOCAL_FORMS


def slip_classes(system: ImmersedSystem) -> np.ndarray:
    """(classes, points) 0/1 masks, every point in exactly one: the colour classes of the
    membrane's vertices (:func:`sibm.mesh.vertex_colouring`), with the solutes dealt out over them
    in turn, so that no one test holds them all (one class of solutes without a membrane)."""
    n_v, n_p = system.n_membrane, system.n_solutes
    if not n_v:
        return np.ones((1, n_p))
    colour = vertex_colouring(system.mesh)
    masks = np.zeros((colour.max() + 1, n_v + n_p))
    masks[colour, np.arange(n_v)] = 1.0
    masks[np.arange(n_p) % masks.shape[0], n_v + np.arange(n_p)] = 1.0
    return masks


def accepts(log_ratio, key):
    """The Metropolis–Hastings test of each entry of ``log_ratio``: whether log u < it for u
    uniform on (0, 1), independent per entry; a non-finite ratio (a proposal whose energy
    overflowed) is rejected."""
    log_ratio = jnp.where(jnp.isfinite(log_ratio), log_ratio, -jnp.inf)
    return jnp.log(jax.random.uniform(key, jnp.shape(log_ratio), jnp.float64)) < log_ratio


def proposal(system: ImmersedSystem, kT: float, dt: float, X, gradient, mask, draw, energy_and_gradient):
    """The Euler–Maruyama proposal over δt = ``dt`` for the points in ``mask`` from X, with the
    standard normal ``draw``: Y = X + δt Υ⁻¹(X)F(X) + √(2k_BTδt Υ⁻¹(X)) 𝒩 on the movers (F = −∇Ẽ,
    ``gradient`` = ∇Ẽ(X); ``energy_and_gradient(Y)`` returns Ẽ(Y), or any value, and ∇Ẽ(Y)).
    Returns Y, that value at Y, ∇Ẽ(Y), the terms of log q(Y→X) − log q(X→Y) coordinate by
    coordinate (the proposal is a product over them; their sum is the ratio), and the draw that proposes X from Y (module docstring: Υ⁻¹ of the
    movers is the same at Y)."""
    movers = mask[:, None] > 0
    on_movers = lambda v: jnp.where(movers, v, 0.0)  # noqa: E731  (a non-mover's NaN stays out)
    apply, noise = system.slip_operators(X)
    variance = 2.0 * kT * dt * system.mobility[:, None]
    forward = on_movers(noise(draw, 2.0 * kT * dt))
    move = on_movers(apply(-gradient, dt)) + forward
    Y = X + move
    energy_Y, gradient_Y = energy_and_gradient(Y)
    apply_Y, _ = system.slip_operators(Y)
    reverse = -move - on_movers(apply_Y(-gradient_Y, dt))  # the noise that takes Y back to X
    log_q_ratio = -0.5 * (reverse ** 2 - forward ** 2) / variance
    return Y, energy_Y, gradient_Y, log_q_ratio, reverse / jnp.sqrt(variance)


def class_move(system: ImmersedSystem, kT: float, dt: float, X, energy, gradient, mask, key, energy_and_gradient):
    """One Metropolis-adjusted move of the points in ``mask`` (:func:`proposal`), accepted with
    probability min(1, exp(−ΔẼ/k_BT) q(Y→X)/q(X→Y)); returns (X, Ẽ, ∇Ẽ, accepted)."""
    key_draw, key_test = jax.random.split(key)
    Y, energy_Y, gradient_Y, log_q_ratio, _ = proposal(
        system, kT, dt, X, gradient, mask, jax.random.normal(key_draw, X.shape), energy_and_gradient)
    accepted = accepts(-(energy_Y - energy) / kT + jnp.sum(log_q_ratio), key_test)
    pick = lambda a, b: jnp.where(accepted, a, b)  # noqa: E731
    return pick(Y, X), pick(energy_Y, energy), pick(gradient_Y, gradient), accepted


def substeps(system: ImmersedSystem, kT: float, dt: float, X, keys, masks, t):
    """One substep of δt = ``dt`` per key, each a :func:`class_move` of every class in ``masks``
    in turn, for Ẽ of ``system`` at time t. Returns (X, the sum of the forces at the substeps'
    starts, the number of accepted class moves)."""
    energy_and_gradient = jax.value_and_grad(lambda Y: system.energy(Y, t))

    def move(carry, inputs):
        X, energy, gradient, accepted = carry
        mask, key = inputs
        X, energy, gradient, ok = class_move(system, kT, dt, X, energy, gradient, mask, key, energy_and_gradient)
        return (X, energy, gradient, accepted + ok), None

    def substep(carry, key):
        X, energy, gradient, accepted, F_sum = carry
        F_sum = F_sum - gradient
        (X, energy, gradient, accepted), _ = jax.lax.scan(
            move, (X, energy, gradient, accepted), (masks, jax.random.split(key, masks.shape[0])))
        return (X, energy, gradient, accepted, F_sum), None

    start = (X, *energy_and_gradient(X), jnp.asarray(0, jnp.int64), jnp.zeros_like(X))
    (X, _, _, accepted, F_sum), _ = jax.lax.scan(substep, start, keys)
    return X, F_sum, accepted


def split_local(system: ImmersedSystem):
    """(``system`` with only its terms that have a :class:`sibm.terms.LocalForm`, ``system`` with
    only the others), each in the system's order."""
    local = tuple(term for term in system.terms if term.name in LOCAL_FORMS)
    rest = tuple(term for term in system.terms if term.name not in LOCAL_FORMS)
    return replace(system, terms=local), replace(system, terms=rest)


def point_classes(system: ImmersedSystem):
    """The classes of ``multirate.slip_test = "point"`` and who owns what in them: (masks, owners).

    masks (classes, points): classes of membrane vertices no two of which lie in one element of a
    local term (:data:`sibm.terms.LOCAL_FORMS`: a face, or a vertex with its neighbours for the
    bending energy) or on one edge (so that no mover's normal depends on another mover), by
    :func:`sibm.mesh.dsatur` and then :func:`sibm.mesh.fewer_colours`, and a last class of all the
    solutes. owners: per local term of ``system``, (classes, elements) the index of the one mover
    of each class in each element, or the number of points where the element holds none."""
    n_v, n_p = system.n_membrane, system.n_solutes
    n = n_v + n_p
    incidences = [np.asarray(LOCAL_FORMS[term.name].incidence(term.params)) for term in split_local(system)[0].terms]
    pairs = [np.asarray(system.mesh.edges)]
    for incidence in incidences:
        for a, b in combinations(range(incidence.shape[1]), 2):
            both = (incidence[:, a] >= 0) & (incidence[:, b] >= 0)
            pairs.append(np.stack([incidence[both, a], incidence[both, b]], axis=1))
    pairs = np.concatenate(pairs)
    colour = fewer_colours(n_v, pairs, dsatur(n_v, pairs))
    n_classes = colour.max() + 1
    masks = np.zeros((n_classes + (n_p > 0), n))
    masks[colour, np.arange(n_v)] = 1.0
    masks[n_classes:, n_v:] = 1.0
    owners = []
    for incidence in incidences:
        colours = np.where(incidence >= 0, np.concatenate([colour, [-1]])[incidence], -1)  # (elements, k)
        owner = np.full((masks.shape[0], incidence.shape[0]), n)
        for c in range(n_classes):
            here = colours == c
            if np.any(here.sum(axis=1) > 1):
                raise AssertionError("point_classes: an element holds two movers of one class")
            rows, cols = np.nonzero(here)
            owner[c, rows] = incidence[rows, cols]
        owners.append(owner)
    return masks, tuple(owners)


def point_substeps(system: ImmersedSystem, kT: float, dt: float, X, keys, masks, owners, t):
    """As :func:`substeps`, with the point-by-point test of :func:`point_classes`' classes
    (docs/multirate.md, "The point-by-point test"). In each substep the solutes move first as one
    class (:func:`class_move`, Ẽ of the terms without a local form: the local ones do not depend
    on them); then each membrane class, in two stages: each mover i is proposed along its own
    line with the drift of the local terms Ẽ_loc and accepted or not by its own test, of its own
    elements' energy change; the moves kept are then accepted together with probability
    min(1, exp(−ΔẼ_rest/k_BT)), Ẽ_rest the terms without a local form. Returns (X, the sum of
    the forces at the substeps' starts, the number of point moves accepted)."""
    local, rest = split_local(system)
    n = system.n_membrane + system.n_solutes

    def elements(Y):
        points = system.split(Y)
        return tuple(LOCAL_FORMS[term.name].values(points, term.params, t) for term in local.terms)

    local_energy = lambda Y: sum((jnp.sum(e) for e in elements(Y)), jnp.asarray(0.0))  # noqa: E731
    local_gradient = jax.grad(local_energy)
    elements_and_gradient = jax.value_and_grad(lambda Y: (local_energy(Y), elements(Y)), has_aux=True)
    rest_energy = lambda Y: rest.energy(Y, t)  # noqa: E731
    rest_and_gradient = jax.value_and_grad(rest_energy)

    def membrane_move(carry, inputs):
        X, gradient, parts, energy_rest, accepted = carry
        mask, owner, key = inputs
        key_draw, key_points, key_rest = jax.random.split(key, 3)
        Y, (_, parts_Y), gradient_Y, log_q, _ = proposal(
            system, kT, dt, X, gradient, mask, jax.random.normal(key_draw, X.shape), elements_and_gradient)
        change = sum(jax.ops.segment_sum(e_Y - e, o, n + 1)[:n] for e_Y, e, o in zip(parts_Y, parts, owner))
        ok = accepts(-change / kT + jnp.sum(log_q, axis=-1), key_points) & (mask > 0)
        X_kept = jnp.where(ok[:, None], Y, X)
        ok_owner = jnp.concatenate([ok, jnp.zeros(1, bool)])
        parts_kept = tuple(jnp.where(ok_owner[o], e_Y, e) for e_Y, e, o in zip(parts_Y, parts, owner))
        energy_kept = rest_energy(X_kept)
        ok_rest = accepts(-(energy_kept - energy_rest) / kT, key_rest)
        pick = lambda a, b: jax.tree_util.tree_map(lambda u, v: jnp.where(ok_rest, u, v), a, b)  # noqa: E731
        X = pick(X_kept, X)
        return (X, local_gradient(X), pick(parts_kept, parts), pick(energy_kept, energy_rest),
                accepted + ok_rest * jnp.sum(ok)), None

    def substep(carry, key):
        X, gradient, parts, accepted, F_sum = carry
        energy_rest, gradient_rest = rest_and_gradient(X)
        F_sum = F_sum - gradient - gradient_rest
        keys = jax.random.split(key, masks.shape[0])
        if system.n_solutes:
            X, energy_rest, _, ok = class_move(system, kT, dt, X, energy_rest, gradient_rest, masks[-1], keys[-1],
                                               rest_and_gradient)
            accepted = accepted + ok * system.n_solutes
        n_membrane_classes = masks.shape[0] - (system.n_solutes > 0)
        (X, gradient, parts, _, accepted), _ = jax.lax.scan(
            membrane_move, (X, gradient, parts, energy_rest, accepted),
            (masks[:n_membrane_classes], tuple(o[:n_membrane_classes] for o in owners), keys[:n_membrane_classes]))
        return (X, gradient, parts, accepted, F_sum), None

    (_, parts), gradient = elements_and_gradient(X)
    start = (X, gradient, parts, jnp.asarray(0, jnp.int64), jnp.zeros_like(X))
    (X, _, _, accepted, F_sum), _ = jax.lax.scan(substep, start, keys)
    return X, F_sum, accepted


TARGET_ACCEPTANCE = 0.9
"""The mean acceptance the default substeps of ``multirate.slip_metropolis`` aim at
(:func:`sibm.integrator.metropolis_slip_substeps`) and for which ``sibm check`` names a number of
substeps: a rejected class stands still, so the slip then runs about a tenth slower than
unadjusted (docs/multirate.md)."""


def acceptance_of_spread(sigma):
    """2Φ(−σ/2): the mean acceptance min(1, e^L) of a Gaussian log-ratio L of mean −σ²/2 and
    standard deviation σ (the mean a reversible proposal's log-ratio has when it is Gaussian)."""
    return 2.0 * NormalDist().cdf(-sigma / 2.0)


def _spread_of_acceptance(acceptance: float, what: str) -> float:
    """The σ of :func:`acceptance_of_spread` that gives ``acceptance``."""
    if not 0.0 < acceptance < 1.0:
        raise ValueError(f"{what} {acceptance!r}: the δt³ law holds only for 0 < acceptance < 1")
    return -2.0 * NormalDist().inv_cdf(acceptance / 2.0)


def predicted_slip_acceptance(cubed_traces, dt: float) -> float:
    """The mean acceptance of the class moves at substep δt = ``dt`` from each class's tr(A_c³)
    (:func:`sibm.stability.class_cubed_traces`): for a quadratic energy a coordinate of slip rate
    λ has a = δt λ, its MALA log-ratio −(λa/4)(y² − x²) exactly (the Euler proposal is reversible
    for the Gaussian of variance k_BT/λ/(1 − a/2)), of variance a³/2 to leading order at
    equilibrium; so σ_c² = ½ δt³ tr(A_c³), and the mean of :func:`acceptance_of_spread` over the
    classes (docs/multirate.md)."""
    cubed_traces = np.asarray(cubed_traces, dtype=float)
    if not np.all(cubed_traces >= 0):
        raise ValueError(f"class traces tr(A_c³) = {cubed_traces}: the δt³ law needs them non-negative (an energy "
                         "whose Hessian is positive on each class, but for small parts)")
    return float(np.mean([acceptance_of_spread(np.sqrt(0.5 * dt**3 * c)) for c in cubed_traces]))


def predicted_acceptance(substeps: int, acceptance: float, other_substeps: int) -> float:
    """The mean acceptance at ``other_substeps`` substeps per step from ``acceptance`` measured at
    ``substeps``, if the log-ratio of a class move is Gaussian with variance σ² ∝ δt³
    (:func:`predicted_slip_acceptance`; Roberts and Rosenthal 1998): σ scales as
    (substeps/other_substeps)^{3/2}."""
    return acceptance_of_spread(_spread_of_acceptance(acceptance, "acceptance") * (substeps / other_substeps) ** 1.5)


def substeps_for_acceptance(substeps: int, acceptance: float, target: float) -> int:
    """The fewest substeps per step (at least 1) whose :func:`predicted_acceptance` from
    ``acceptance`` measured at ``substeps`` reaches ``target``."""
    ratio = _spread_of_acceptance(acceptance, "acceptance") / _spread_of_acceptance(target, "target acceptance")
    return max(1, int(np.ceil(substeps * ratio ** (2.0 / 3.0) * (1.0 - 1e-12))))
