"""The immersed system: its potential energy Ẽ as a named list of terms, eqs. (2.16), (3.37),
the forces F = −∇Ẽ (3.38), and the slip mobility Υ⁻¹ of (3.61)–(3.62).

Positions are stacked as X = (X_memb⁽¹⁾ … X_memb⁽ᴺᵛ⁾, X_prt⁽¹⁾ … X_prt⁽ᴺᵖ⁾), eq. (3.10). Each
:class:`Term` is ``(name, energy, params)`` with ``energy(points, params, t) -> scalar``; the total
is their sum and the force its exact gradient, so a new energy is one function. Which terms a
config switches on is decided in one place, :mod:`sibm.terms`.

:class:`ImmersedSystem` is a pytree: the counts, names, energy functions and the slip model are
static (changing them recompiles), the parameters, the mesh topology and the mobilities are traced.
"""

from dataclasses import dataclass, field, replace
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from sibm.mesh import Mesh, vertex_normals
from sibm.solutes import nearest_vertices

SLIP_MODELS = ("isotropic", "normal")


class Points(NamedTuple):
    """The positions split into the membrane vertices (N_v, 3) and the solutes (N_p, 3)."""

    membrane: jnp.ndarray
    solutes: jnp.ndarray


def _static(**kw):
    return field(metadata=dict(static=True), **kw)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Term:
    """One term of Ẽ: ``energy(points, params, t)`` at time t; written to the time series as
    ``energy_<name>``."""

    name: str = _static()
    energy: Callable = _static()
    params: Any = None

    def __call__(self, points: Points, t=0.0):
        return self.energy(points, self.params, t)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ImmersedSystem:
    """N_v membrane vertices (topology ``mesh``) and N_p solutes, the terms of their energy, and
    their slip mobility: Υ⁻¹ = ``mobility`` per point (1/γ_k, (2.18), (2.28)), isotropic as in the
    paper or, with ``slip = "normal"``, γ_k⁻¹ n_k n_kᵀ on the membrane vertices (§2), n_k the
    area-weighted vertex normal."""

    n_membrane: int = _static()
    n_solutes: int = _static()
    slip: str = _static(default="isotropic")
    terms: tuple = ()
    mobility: Optional[jnp.ndarray] = None  # (N_v + N_p,)
    mesh: Optional[Mesh] = None

    def __post_init__(self):
        if self.slip not in SLIP_MODELS:
            raise ValueError(f"slip = {self.slip!r}: must be one of {SLIP_MODELS}")
        if self.slip == "normal" and (self.n_membrane == 0 or self.mesh is None):
            raise ValueError("slip = 'normal' needs a membrane (n_membrane > 0 and its mesh)")
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"energy term names must be unique, got {names}")

    def split(self, X) -> Points:
        return Points(X[: self.n_membrane], X[self.n_membrane:])

    def term(self, name: str) -> Term:
        """The term called ``name`` (KeyError if absent)."""
        for term in self.terms:
            if term.name == name:
                return term
        raise KeyError(f"no energy term {name!r}; the terms are {[t.name for t in self.terms]}")

    def energy_parts(self, X, t=0.0) -> dict:
        """``{"energy_<name>": value}`` for every term at time ``t``."""
        points = self.split(X)
        return {f"energy_{term.name}": term(points, t) for term in self.terms}

    def energy(self, X, t=0.0):
        """Ẽ(X) of (3.37)."""
        return sum(self.energy_parts(X, t).values(), jnp.asarray(0.0))

    def with_neighbour_lists(self, X) -> "ImmersedSystem":
        """The same system with the neighbour lists of every term whose parameters carry a
        ``listing`` rule (Θ, :func:`sibm.solutes.nearest_vertices`) built at X: the same energy,
        cheaper near X (each term falls back to its unlisted sum where its lists no longer hold)."""
        points = self.split(X)

        def listed(term):
            rule = term.params.get("listing") if isinstance(term.params, dict) else None
            if rule is None:
                return term
            lists = nearest_vertices(points.membrane, points.solutes, rule, term.params["L"])
            return replace(term, params={**term.params, "neighbours": lists})

        return replace(self, terms=tuple(listed(term) for term in self.terms))

    def without_neighbour_lists(self) -> "ImmersedSystem":
        """The same system with no term listing its pairs (:meth:`with_neighbour_lists` is then itself)."""
        def unlisted(term):
            if isinstance(term.params, dict) and term.params.get("listing") is not None:
                return replace(term, params={**term.params, "listing": None})
            return term

        return replace(self, terms=tuple(unlisted(term) for term in self.terms))

    def forces(self, X, t=0.0):
        """F = −∇_X Ẽ(X), eq. (3.38)."""
        return -jax.grad(self.energy)(X, t)

    def slip_operators(self, X):
        """``(apply, noise)`` at X: ``apply(v, c) = c Υ⁻¹v`` and ``noise(ξ, c) = (c Υ⁻¹)^½ ξ``, so
        that the slip displacement of (3.61)–(3.62) is apply(F, Δt) + noise(𝒩, 2k_BTΔt). For
        normal slip (c Υ⁻¹)^½ = (c/γ)^½ n nᵀ (n nᵀ is a projection) and the Itô drift k_BT ∇_X·Υ⁻¹
        vanishes (docs/coupling.md)."""
        mobility = self.mobility[:, None]
        if self.slip == "isotropic":
            project = lambda v: v  # noqa: E731
        else:
            n_v = self.n_membrane
            normals = vertex_normals(X[:n_v], self.mesh)

            def project(v):
                return v.at[:n_v].set(normals * jnp.sum(normals * v[:n_v], axis=-1, keepdims=True))

        return (lambda v, c: c * mobility * project(v)), (lambda v, c: jnp.sqrt(c * mobility) * project(v))
