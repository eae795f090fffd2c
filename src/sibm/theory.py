"""Theoretical predictions for a spherical vesicle under surface tension, §4.3."""

import functools

import numpy as np


def sphere_radius(volume):
    """R = (V / (4π/3))^{1/3}, eq. (4.15): the effective radius of a volume (NumPy or JAX)."""
    return (volume / (4.0 * np.pi / 3.0)) ** (1.0 / 3.0)


def van_t_hoff_pressure(n_particles, kT, volume):
    """p = k_BT N_p / V, eqs. (4.11)–(4.12): the ideal osmotic pressure of N_p solutes in V."""
    return kT * np.asarray(n_particles) / np.asarray(volume)


def tension_energy_of_volume(volume, sigma):
    """E(V) = 4πσ (V / (4π/3))^{2/3}, eq. (4.16): tension energy of a sphere of volume V."""
    return 4.0 * np.pi * sigma * sphere_radius(volume) ** 2


def tension_energy_derivative(volume, sigma):
    """E′(V) = 2σ/R, eq. (4.17): the elastic pressure of a spherical membrane under tension σ."""
    return 2.0 * sigma / sphere_radius(volume)


def equilibrium_radius(n_particles, kT, sigma):
    """R = √(3 k_BT N_p / (8πσ)), eq. (4.19): van 't Hoff pressure balanced against 2σ/R."""
    return np.sqrt(3.0 * kT * np.asarray(n_particles) / (8.0 * np.pi * sigma))


def membrane_mean_area(n_vertices, kT, sigma):
    """⟨A⟩ = (3/2)(N_v − 1) k_BT / σ: the exact equilibrium mean area of a closed triangulated
    membrane of N_v vertices whose energy is σA (2.5) plus scale-invariant terms (bending (2.4),
    shear (2.9); see (2.11)), free to change volume (a permeable membrane).

    Write the vertex positions as centroid + s·Y with A(Y) = 1: the Jacobian is s^{3N_v − 4} and
    only σA = σs² depends on s, so for every shape Y the area s² is Gamma distributed with shape
    3(N_v − 1)/2 and scale k_BT/σ. The vertices act as N_v − 1 ideal particles (docs/theory.md).
    """
    return 1.5 * (np.asarray(n_vertices) - 1) * kT / sigma


def discrete_equilibrium_radius(n_particles, n_vertices, kT, sigma):
    """R = √(3 k_BT (N_p + N_v − 1) / (8πσ)): (4.19) with the membrane's own N_v − 1 degrees of
    freedom of scale (:func:`membrane_mean_area`), for a sphere; approximate in that the solutes'
    accessible volume is taken ∝ R³ and the area 4πR² (thermal roughness adds area)."""
    return equilibrium_radius(np.asarray(n_particles) + np.asarray(n_vertices) - 1, kT, sigma)


def equilibrium_pressure(n_particles, kT, sigma):
    """p = k_BT N_p / V at the equilibrium (4.19), eq. (4.20): (3/4π)(8πσ/3)^{3/2}(k_BT N_p)^{−1/2}.

    Table 1's p_theory column is not this: it is k_BT N_p / V evaluated at the simulated radius
    R_simulation (:func:`van_t_hoff_pressure`), which differs from (4.20) by up to 8% (docs/theory.md).
    """
    return 3.0 / (4.0 * np.pi) * (8.0 * np.pi * sigma / 3.0) ** 1.5 / np.sqrt(kT * np.asarray(n_particles))


def soft_well_wall_pressure(n_particles, kT, R, strength, c, samples: int = 200_001):
    """⟨p_wall⟩ of (4.9) for N_p ideal solutes in equilibrium in the soft well (4.8).

    With U(r) = λ φ((r − R)/c)/c inside the barrier top (r ≤ R) and ⟨−F·n̂⟩ = ⟨U′(r)⟩,
    integration by parts gives
        ⟨p_wall⟩ = N_p k_BT [∫₀ᴿ e^{−U/k_BT} 2r dr − R² e^{−U(R)/k_BT}] / (4πR² ∫₀ᴿ e^{−U/k_BT} r² dr),
    which is N_p k_BT / (4πR³/3) for a hard wall at R. For a soft wall both the accessible volume
    and the radius at which the force acts shrink, so this is the van 't Hoff value to compare with.
    """
    from sibm.kernel import phi

    r = np.linspace(0.0, R, samples)
    boltzmann = np.exp(-strength * np.asarray(phi((r - R) / c)) / c / kT)
    numerator = np.trapezoid(boltzmann * 2 * r, r) - R**2 * boltzmann[-1]
    denominator = 4 * np.pi * R**2 * np.trapezoid(boltzmann * r**2, r)
    return kT * np.asarray(n_particles) * numerator / denominator


def volume_relaxation_time(radius, sigma, permeability):
    """τ_V = R²/(4σP): the time scale on which a spherical vesicle of permeability P (slip velocity
    per unit pressure) relaxes its volume to the balance N_p k_BT/V = 2σ/R of (4.18), from the
    linearization of dV/dt = 4πR²P (N_p k_BT/V − 2σ/R) at the balance (docs/theory.md)."""
    return np.asarray(radius) ** 2 / (4.0 * np.asarray(sigma) * np.asarray(permeability))


def stokes_diffusivity(kT, mu, radius):
    """D = k_BT/(6πμa): a solute's diffusivity through its own slip (3.14) with the Stokes drag of
    radius a; the fluctuating fluid adds k_BT times the grid's self-mobility (8 % at a = 1 nm,
    h = 7.8 nm: tests/test_diffusion.py)."""
    return kT / (6 * np.pi * mu * radius)


def osmotic_relaxation_time(radius, sigma, permeability, diffusivity, wall_offset: float = 0.0):
    """The slowest decay time of a spherical vesicle's volume when the solutes must diffuse to follow
    the wall (docs/validation/table1.md). The solutes fill the ball of radius ρ = R − d (a wall of
    effective thickness d = ``wall_offset``, as in :func:`offset_wall_radius`); their density obeys
    ∂n/∂t = D∇²n with the flux D ∂n/∂r = −n Ṙ at the moving edge, and the membrane slips at
    Ṙ = (P/R²)(k_BT n(ρ) ρ² − 2σR) (the solutes' force on 4πρ² against the tension's on 4πR²).
    Linearized about the balance k_BT n ρ² = 2σR, the radial mode n − n_eq ∝ j₀(xr/ρ) e^{−t/τ} exists
    when D x²/ρ² = (2σP/R²)((R/ρ)(x j₀(x)/j₁(x) − 2) + 1), and τ = ρ²/(D x²) at the lowest root.
    Limits: D → ∞ gives R²/(2σP(1 + R/ρ)), τ_V = R²/(4σP) at d = 0; P → ∞ at d = 0 the diffusive
    R²/(x*² D) with tan x* = x*/(1 − x*²), x* ≈ 2.744."""
    from scipy.optimize import brentq
    from scipy.special import spherical_jn

    R, sigma, P, D, d = (float(v) for v in (radius, sigma, permeability, diffusivity, wall_offset))
    if min(R, sigma, P, D) <= 0 or not 0 <= d < R:
        raise ValueError(f"radius {R:g}, sigma {sigma:g}, permeability {P:g}, diffusivity {D:g}: all must be > 0, "
                         f"and the wall offset {d:g} in [0, R)")
    rho = R - d

    def balance(x):
        f = x * spherical_jn(0, x) / spherical_jn(1, x)
        return D * x**2 / rho**2 - 2 * sigma * P / R**2 * ((R / rho) * (f - 2) + 1)

    # the right side falls from its D → ∞ value at x → 0 to zero where x j₀/j₁ = 2 − ρ/R, below x = π
    top = brentq(lambda x: x * spherical_jn(0, x) / spherical_jn(1, x) - 2 + rho / R, 1e-6, np.pi - 1e-12,
                 xtol=1e-15, rtol=1e-15)
    fast = R**2 / (2 * sigma * P * (1 + R / rho))  # the D → ∞ limit
    low = 1e-6 * top
    if balance(low) >= 0:  # the root lies below 1e-6 top: τ is the limit to (1e-6 top)² ≈ 1e-12 relative
        return fast
    x = brentq(balance, low, top, xtol=1e-15 * top, rtol=1e-15)
    return rho**2 / (D * x**2)


def vesicle_relaxation_times(config, n_vertices: int, radius: float):
    """(τ_V, τ with the solutes' diffusion) of a run config's vesicle at radius R: P the slip per
    pressure there (``MembraneConfig.effective_permeability``), D = :func:`stokes_diffusivity`, the
    wall offset 2c (:func:`osmotic_relaxation_time`; None when R ≤ 2c, where the soft wall leaves the
    solutes no ball)."""
    m = config.membrane
    P = m.effective_permeability(n_vertices, radius)
    tau_V = float(volume_relaxation_time(radius, m.sigma, P))
    if 2 * config.c >= radius:
        return tau_V, None
    D = stokes_diffusivity(config.kT, config.fluid.mu, config.solutes.stokes_radius)
    return tau_V, osmotic_relaxation_time(radius, m.sigma, P, D, 2 * config.c)


def excess_area_estimate(n_vertices, radius, kT, kappa_b, sigma):
    """ΔA/A ≈ (1/8π) Σ_{l=2}^{l_max} 2l k_BT / (κ_b l² + σR²) with l_max = ⌊√N_v⌋: the thermal
    excess area of a quasi-spherical membrane of N_v vertices (its modes l ≤ l_max), a crumpling
    warning, not an exact result (docs/theory.md)."""
    l = np.arange(2, int(np.sqrt(n_vertices)) + 1)
    return float(np.sum(2 * l * kT / (kappa_b * l**2 + sigma * radius**2)) / (8 * np.pi))


def ball_overlap_volume(r, R):
    """Volume of the intersection of two balls of radius R whose centres are r apart (a lens):
    (π/12)(4R + r)(2R − r)² for r < 2R, else 0. Its integral over all r ∈ ℝ³ is V² = (4πR³/3)²."""
    r = np.asarray(r, dtype=float)
    return np.where(r < 2 * R, np.pi / 12 * (4 * R + r) * np.clip(2 * R - r, 0, None) ** 2, 0.0)


def _dimer_quadrature(R, K, kT, nodes: int = 400):
    """Gauss–Legendre nodes and weights on [0, r_max] for the integrals over the bond length r,
    r_max = min(2R, 40 s) with s = (k_BT/K)^½ the bond's thermal length."""
    r_max = 2 * R if K <= 0 else min(2 * R, 40 * np.sqrt(kT / K))
    x, w = _gauss_legendre(nodes)
    return 0.5 * r_max * (x + 1), 0.5 * r_max * w


@functools.lru_cache(maxsize=4)
def _gauss_legendre(nodes: int):
    """Gauss–Legendre nodes and weights on [−1, 1] (computed once: an eigenproblem of size ``nodes``)."""
    return np.polynomial.legendre.leggauss(nodes)


def dimer_partition_function(R, K, kT):
    """z(R) = ∫∫_{ball²} exp(−K|x₁ − x₂|²/2k_BT) dx₁ dx₂ for one dimer of zero-rest-length spring K
    (3.12) with both particles confined to a ball of radius R by a hard wall: in the bond vector r,
    z = ∫₀^{2R} 4πr² e^{−Kr²/2k_BT} V_∩(r) dr, V_∩ = :func:`ball_overlap_volume`. K → 0: z → V²;
    K → ∞: z → V (2πk_BT/K)^{3/2} (docs/theory.md)."""
    r, w = _dimer_quadrature(R, K, kT)
    return float(np.sum(w * 4 * np.pi * r**2 * np.exp(-K * r**2 / (2 * kT)) * ball_overlap_volume(r, R)))


def dimer_pressure(n_dimers, R, K, kT):
    """p = k_BT N_d ∂ln z/∂V of N_d independent dimers in the ball (:func:`dimer_partition_function`),
    with ∂V_∩/∂R = 2πR(2R − r) under the integral and dV/dR = 4πR². K → 0: 2N_d k_BT/V (the N_p
    monomers' van 't Hoff pressure); K → ∞: N_d k_BT/V."""
    r, w = _dimer_quadrature(R, K, kT)
    weight = w * 4 * np.pi * r**2 * np.exp(-K * r**2 / (2 * kT))
    z = np.sum(weight * ball_overlap_volume(r, R))
    dz_dR = np.sum(weight * 2 * np.pi * R * np.clip(2 * R - r, 0, None))
    return float(kT * n_dimers * dz_dR / (z * 4 * np.pi * R**2))


def offset_wall_radius(radius, offset):
    """R with R(R − d) = R₀²: the equilibrium (4.19) R₀ when the solutes can reach only the ball
    of radius R − d (a wall of effective thickness d = ``offset``; d = 0 gives R₀)."""
    return 0.5 * (offset + np.sqrt(offset**2 + 4 * np.asarray(radius, dtype=float) ** 2))


def dimer_equilibrium_radius(n_dimers, K, kT, sigma, tolerance: float = 1e-12, wall_offset: float = 0.0):
    """R where the free energy 4πσR² − N_d k_BT ln z(R − d) is stationary: 2σR/a² =
    :func:`dimer_pressure` at a = R − d (the tension's pressure (4.17) against the dimers' osmotic
    pressure in the ball of radius a the solutes reach; d = ``wall_offset``, 0 for the hard wall):
    between :func:`offset_wall_radius` of (4.19) with N_d (K → ∞) and with 2N_d (K → 0)
    particles, by bisection in ln R."""
    lo = 0.99 * offset_wall_radius(equilibrium_radius(n_dimers, kT, sigma), wall_offset)
    hi = 1.01 * offset_wall_radius(equilibrium_radius(2 * n_dimers, kT, sigma), wall_offset)
    balance = lambda R: dimer_pressure(n_dimers, R - wall_offset, K, kT) - 2 * sigma * R / (R - wall_offset) ** 2  # noqa: E731
    while np.log(hi / lo) > tolerance:
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if balance(mid) > 0 else (lo, mid)
    return float(np.sqrt(lo * hi))


def fig8_length(n_particles, kT, sigma):
    """ℓ of Fig. 8's caption: (4/3)π(ℓ/2)³ = (V_{N_p/2} + V_{N_p})/2, the diameter of the sphere
    whose volume is the mean of the two plateau volumes (4.19)–(4.20)."""
    mean_cube = 0.5 * (equilibrium_radius(n_particles, kT, sigma) ** 3
                       + equilibrium_radius(n_particles // 2, kT, sigma) ** 3)
    return float(2.0 * np.cbrt(mean_cube))


def dimer_stiffness_axis(K, kT, length):
    """Fig. 8's abscissa log₁₀(½Kℓ²/(3/2 k_BT)): the spring energy at extension ℓ
    (:func:`fig8_length`) over the mean thermal energy of a bond."""
    return float(np.log10(0.5 * K * length**2 / (1.5 * kT)))
