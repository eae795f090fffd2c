"""The total potential energy Ẽ = Ẽ_bend + Ẽ_tension + Ẽ_shear + Φ̃, eqs. (2.16), (3.37), and the
forces F = −∇Ẽ (3.38), for a system of one membrane and N_p solutes.

Positions are stacked as X = (X_memb⁽¹⁾ … X_memb⁽ᴺᵛ⁾, X_prt⁽¹⁾ … X_prt⁽ᴺᵖ⁾), eq. (3.10). The static
layout (:class:`System`) is hashable and is the ``force`` of :class:`sibm.integrator.Setup`; the
arrays it needs (:class:`SystemParams`) are traced.
"""

from dataclasses import dataclass
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from sibm.membrane import Reference, bending_energy, shear_energy, tension_energy
from sibm.mesh import Mesh
from sibm.solutes import CellGrid, spring_energy, wall_energy_all_pairs, wall_energy_cells, well_energy

CONFINEMENTS = ("none", "sphere", "membrane")


class SystemParams(NamedTuple):
    """Parameters of every energy term (a pytree). Unused terms are ignored by :class:`System`."""

    mesh: Optional[Mesh] = None
    reference: Optional[Reference] = None
    kappa_b: float = 0.0
    sigma: float = 0.0
    kappa_s: float = 0.0
    wall_strength: float = 0.0  # λΔq of (3.9), (3.11)
    spring_pairs: jnp.ndarray = jnp.zeros((0, 2), dtype=jnp.int32)  # 𝒟 of (3.12), solute indices
    spring_k: float = 0.0  # K of (3.12)
    cut_time: float = jnp.inf  # springs exert no force from this time on (§4.4)
    well_center: jnp.ndarray = jnp.zeros(3)
    well_radius: float = 0.0
    well_strength: float = 0.0  # λ of (4.8)


@dataclass(frozen=True)
class System:
    """Which terms make up Ẽ and how they are evaluated.

    ``confinement``: "none" (free solutes), "sphere" (the well (4.8)) or "membrane" (Θ with the
    membrane vertices, through ``cells`` when given, else all pairs).
    """

    n_membrane: int
    n_solutes: int
    kernel_width: float  # c of Θ (3.11) and of the well (4.8)
    L: float
    confinement: str = "none"
    cells: Optional[CellGrid] = None

    def __post_init__(self):
        if self.confinement not in CONFINEMENTS:
            raise ValueError(f"confinement = {self.confinement!r}: must be one of {CONFINEMENTS}")
        if self.confinement == "membrane" and self.n_membrane == 0:
            raise ValueError("confinement 'membrane' needs a membrane")

    def split(self, X):
        return X[: self.n_membrane], X[self.n_membrane:]

    def energy_parts(self, X, params: SystemParams, t=0.0):
        """Each term of Ẽ at time ``t`` (a dict of scalars); absent terms are left out."""
        membrane, solutes = self.split(X)
        parts = {}
        if self.n_membrane:
            parts["energy_bending"] = bending_energy(membrane, params.mesh, params.kappa_b)
            parts["energy_tension"] = tension_energy(membrane, params.mesh, params.sigma)
            parts["energy_shear"] = shear_energy(membrane, params.mesh, params.kappa_s, params.reference)
        if self.n_solutes and (self.confinement != "none" or params.spring_pairs.shape[0]):
            interaction = jnp.where(t < params.cut_time, spring_energy(solutes, params.spring_pairs, params.spring_k, self.L), 0.0)
            if self.confinement == "membrane":
                if self.cells is None:
                    wall = wall_energy_all_pairs(membrane, solutes, params.wall_strength, self.kernel_width, self.L)
                else:
                    wall = wall_energy_cells(membrane, solutes, params.wall_strength, self.kernel_width, self.cells)
                interaction = interaction + wall
            elif self.confinement == "sphere":
                interaction = interaction + well_energy(solutes, params.well_center, params.well_radius,
                                                        params.well_strength, self.kernel_width)
            parts["energy_interaction"] = interaction
        return parts

    def energy(self, X, params: SystemParams, t=0.0):
        """Ẽ(X) of (3.37)."""
        return sum(self.energy_parts(X, params, t).values(), jnp.asarray(0.0))

    def __call__(self, X, params: SystemParams, t=0.0):
        """F = −∇_X Ẽ(X), eq. (3.38)."""
        return -jax.grad(self.energy)(X, params, t)
