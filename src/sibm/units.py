"""Physical constants and the paper's Table 2 defaults.

Units throughout the package are the paper's: length nm, time ns, mass amu, temperature K.
"""

BOLTZMANN = 8314.46
"""k_B in nm² amu ns⁻² K⁻¹ (Table 2)."""

TEMPERATURE = 311.16
"""T in K (Table 2)."""

DENSITY = 597.98
"""ρ, density of water, amu nm⁻³ (Table 2)."""

VISCOSITY = 4.63e5
"""μ, dynamic viscosity of water, amu ns⁻¹ nm⁻¹ (Table 2)."""

SURFACE_TENSION = 3088.2
"""σ, amu ns⁻² (Table 2)."""

BENDING_MODULUS = 51525.0
"""κ_b, nm² amu ns⁻² (Table 2)."""

SHEAR_MODULUS = 2.5871e8
"""κ_s, amu ns⁻² (Table 2)."""

BOX_LENGTH = 500.0
"""L, nm (Table 2)."""

GRID_POINTS = 64
"""N, grid points per direction (Table 2)."""

TIME_STEP = 1.0
"""Δt, ns (Table 2)."""
