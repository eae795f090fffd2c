"""The registry of energy terms: which config switches each term of Ẽ (3.37) on, and with what
parameters. The one place to touch when adding an energy.

Each :class:`TermSpec` pairs an energy ``energy(points, params, t)`` (points: a
:class:`sibm.energy.Points`) with ``params(context)``, which returns the term's parameters (a
pytree) for a config, or ``None`` when the config leaves the term off; an absent term is neither
computed nor written. ``invariances`` and ``scaling`` are the symmetries the tests check for every
registered term (tests/test_terms.py); ``example`` are the config keys that switch it on there.

Adding a term, e.g. c·ln A: a function of the positions in :mod:`sibm.membrane`, one entry below
and its config field in :mod:`sibm.config`; forces, ``energy_<name>`` in the time series,
summary.json and ``sibm check`` follow.
"""

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from sibm.config import RunConfig
from sibm.membrane import Reference, area_energies, bending_energies, shear_energies, tension_energies
from sibm.mesh import Mesh, closed_rings, total_area
from sibm.solutes import (
    CellGrid,
    NeighbourRule,
    neighbour_lists_hold,
    spring_energy,
    wall_energy_all_pairs,
    wall_energy_cells,
    wall_energy_listed,
    wall_strength_for_barrier,
    well_energy,
    well_strength_for_barrier,
)


class Context(NamedTuple):
    """What the parameter builders may use besides the config."""

    config: RunConfig
    membrane: np.ndarray  # (N_v, 3) initial vertex positions (empty without a membrane)
    mesh: Optional[Mesh]
    reference: Optional[Reference]  # the initial configuration as the stress-free one
    center: np.ndarray  # (3,) the box centre
    cells: Optional[CellGrid]  # the cell list of Θ, when the box has room for one and it is cheaper than all pairs
    listing: Optional[NeighbourRule] = None  # the size of Θ's neighbour lists, when they pay (sibm.solutes.neighbour_rule)


class TermSpec(NamedTuple):
    name: str  # written as energy_<name>; two specs may share a name only if never on together
    energy: Callable  # energy(points, params, t) -> scalar
    params: Callable  # params(context) -> pytree, or None: the term is off
    invariances: frozenset = frozenset()  # of "translation", "rotation"
    scaling: Optional[float] = None  # p with E(centroid + s(X − centroid)) = sᵖ E(X)
    example: Any = None  # config overrides (dict) that switch the term on


def _membrane_params(ctx: Context, modulus: str, power_law: Optional[bool] = None):
    """{"mesh", <modulus>, "reference"} when the membrane is on and ``membrane.<modulus>`` > 0
    (and, for the tension terms, (2.5) or (2.6) is the one ``membrane.area_exponent`` picks)."""
    m = ctx.config.membrane
    if not m.enabled or getattr(m, modulus) <= 0:
        return None
    if power_law is not None and power_law != (m.area_exponent is not None):
        return None
    return {"mesh": ctx.mesh, modulus: getattr(m, modulus), "reference": ctx.reference, "m": m.area_exponent}


def bending_terms(points, p, t):
    return bending_energies(points.membrane, p["mesh"], p["kappa_b"])


def tension_terms(points, p, t):
    return tension_energies(points.membrane, p["mesh"], p["sigma"])


def area_terms(points, p, t):
    return area_energies(points.membrane, p["mesh"], p["sigma"], p["reference"], p["m"])


def shear_terms(points, p, t):
    return shear_energies(points.membrane, p["mesh"], p["kappa_s"], p["reference"])


def bending(points, p, t):
    return jnp.sum(bending_terms(points, p, t))


def tension(points, p, t):
    return jnp.sum(tension_terms(points, p, t))


def area(points, p, t):
    return jnp.sum(area_terms(points, p, t))


def shear(points, p, t):
    return jnp.sum(shear_terms(points, p, t))


class LocalForm(NamedTuple):
    """A term written as a sum of element terms: ``values(points, params, t)``, one per element,
    and ``incidence(params)``, the points each element depends on ((elements, k) indices into X,
    padded with −1). The point-by-point Metropolis test (:mod:`sibm.metropolis`) needs it."""

    values: Callable
    incidence: Callable


def _faces(p):
    return np.asarray(p["mesh"].faces)


LOCAL_FORMS = {
    "bending": LocalForm(bending_terms, lambda p: closed_rings(p["mesh"])),
    "tension": LocalForm(tension_terms, _faces),
    "area": LocalForm(area_terms, _faces),
    "shear": LocalForm(shear_terms, _faces),
}
"""The terms of :data:`TERMS` that are sums over the mesh's vertices or faces, by name, each the
sum of its :class:`LocalForm`'s values; the others (the scale term of the total area, Θ, the well,
the springs) are not written so."""


def scale_entropy(points, p, t):
    """Ẽ_scale = (3/2)(N_v − 1) k_BT ln(A/A_ref) (``coefficient`` = (3/2)(N_v − 1) k_BT): it multiplies
    the weight of the membrane's scale s by s^{−3(N_v−1)} and so cancels the vertices' entropy of
    scale (docs/theory.md); a function of the total area only, it leaves the shapes' law unchanged."""
    return p["coefficient"] * jnp.log(total_area(points.membrane, p["mesh"]) / p["area_ref"])


def membrane_wall(points, p, t):
    """Θ of (3.9) over all pairs or the cell list; with neighbour lists in ``p`` (a system's
    :meth:`~sibm.energy.ImmersedSystem.with_neighbour_lists`) over the listed pairs while the lists
    hold, else as without them: the same energy either way."""
    def unlisted():
        if p["cells"] is None:
            return wall_energy_all_pairs(points.membrane, points.solutes, p["strength"], p["c"], p["L"])
        return wall_energy_cells(points.membrane, points.solutes, p["strength"], p["c"], p["cells"])

    lists = p.get("neighbours")
    if lists is None:
        return unlisted()
    holds = neighbour_lists_hold(lists, points.membrane, points.solutes, p["c"], p["L"])
    return jax.lax.cond(holds, lambda: wall_energy_listed(points.membrane, points.solutes, p["strength"], p["c"],
                                                           p["L"], lists), unlisted)


def well(points, p, t):
    return well_energy(points.solutes, p["center"], p["radius"], p["strength"], p["c"])


def springs(points, p, t):
    """Ψ (3.12), switched off from ``solutes.cut_time`` on (§4.4)."""
    return jnp.where(t < p["cut_time"], spring_energy(points.solutes, p["pairs"], p["K"], p["L"]), 0.0)


def _scale_params(ctx: Context):
    if not (ctx.config.membrane.enabled and ctx.config.membrane.scale_entropy_correction):
        return None
    return {"mesh": ctx.mesh, "coefficient": 1.5 * (len(ctx.membrane) - 1) * ctx.config.kT,
            "area_ref": float(total_area(jnp.asarray(ctx.membrane), ctx.mesh))}


def _wall_params(ctx: Context):
    cfg = ctx.config
    if cfg.confinement.kind != "membrane":
        return None
    strength = wall_strength_for_barrier(ctx.membrane, ctx.center, cfg.solutes.barrier_kT * cfg.kT, cfg.c, cfg.grid.L)
    return {"strength": strength, "c": cfg.c, "L": cfg.grid.L, "cells": ctx.cells, "listing": ctx.listing}


def _well_params(ctx: Context):
    cfg = ctx.config
    if cfg.confinement.kind != "sphere":
        return None
    return {"center": ctx.center, "radius": cfg.confinement.radius, "c": cfg.c,
            "strength": float(well_strength_for_barrier(cfg.solutes.barrier_kT * cfg.kT, cfg.c))}


def _spring_params(ctx: Context):
    s = ctx.config.solutes
    if not s.dimers:
        return None
    return {"pairs": np.arange(s.count).reshape(-1, 2), "K": s.spring_k, "L": ctx.config.grid.L,
            "cut_time": s.cut_time if s.cut_time is not None else np.inf}


_MEMBRANE = {"membrane": {"enabled": True, "subdivisions": 1, "radius": 20.0}}
_VESICLE = {**_MEMBRANE, "solutes": {"count": 4}, "confinement": {"kind": "membrane"}}
_RIGID = frozenset({"translation", "rotation"})

TERMS = (
    TermSpec("bending", bending, lambda ctx: _membrane_params(ctx, "kappa_b"), _RIGID, 0.0, _MEMBRANE),
    TermSpec("tension", tension, lambda ctx: _membrane_params(ctx, "sigma", power_law=False), _RIGID, 2.0, _MEMBRANE),
    TermSpec("area", area, lambda ctx: _membrane_params(ctx, "sigma", power_law=True), _RIGID, None,
             {"membrane": {**_MEMBRANE["membrane"], "area_exponent": 2.0}}),
    TermSpec("shear", shear, lambda ctx: _membrane_params(ctx, "kappa_s"), _RIGID, 0.0, _MEMBRANE),
    TermSpec("scale", scale_entropy, _scale_params, _RIGID, None, _MEMBRANE),
    TermSpec("interaction", membrane_wall, _wall_params, frozenset({"translation"}), None, _VESICLE),
    TermSpec("interaction", well, _well_params, frozenset(), None,
             {"solutes": {"count": 4}, "confinement": {"kind": "sphere", "radius": 20.0}}),
    TermSpec("springs", springs, _spring_params, _RIGID, 2.0,
             {"solutes": {"count": 4, "dimers": True, "spring_k": 1e5}}),
)
"""Every energy term the package knows, in the order they are summed and written."""
