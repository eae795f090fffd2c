"""The dimer theory of Fig. 8 (docs/theory.md): one zero-rest-length dimer (3.12) in a hard ball,
z(R) = ∫ 4πr² e^{−Kr²/2k_BT} V_∩(r) dr, p = k_BT N_d ∂ln z/∂V, and 2σ/R = p."""

import numpy as np
import pytest

from sibm import theory
from sibm.units import BOLTZMANN, SURFACE_TENSION, TEMPERATURE

KT = BOLTZMANN * TEMPERATURE


def test_overlap_volume_integrates_to_v_squared():
    R = 3.0
    r = np.linspace(0, 2 * R, 200_001)
    V = 4 * np.pi * R**3 / 3
    assert np.trapezoid(4 * np.pi * r**2 * theory.ball_overlap_volume(r, R), r) == pytest.approx(V**2, rel=1e-9)
    assert theory.ball_overlap_volume(0.0, R) == pytest.approx(V, rel=1e-15) and theory.ball_overlap_volume(2 * R, R) == 0.0


@pytest.mark.parametrize("n_p", [50, 100, 300])
def test_limits_are_4_19_with_n_p_and_with_n_p_over_2(n_p):
    soft, stiff = 1e-12, 1e16  # bond length (3k_BT/K)^½ ≫ R and ≪ 1e-4 nm
    R_soft = theory.dimer_equilibrium_radius(n_p // 2, soft, KT, SURFACE_TENSION)
    R_stiff = theory.dimer_equilibrium_radius(n_p // 2, stiff, KT, SURFACE_TENSION)
    assert R_soft == pytest.approx(float(theory.equilibrium_radius(n_p, KT, SURFACE_TENSION)), rel=1e-6)
    assert R_stiff == pytest.approx(float(theory.equilibrium_radius(n_p // 2, KT, SURFACE_TENSION)), rel=1e-6)
    # and the partition function's limits: V² and V (2πk_BT/K)^{3/2}
    R = 80.0
    V = 4 * np.pi * R**3 / 3
    assert theory.dimer_partition_function(R, soft, KT) == pytest.approx(V**2, rel=1e-6)
    assert theory.dimer_partition_function(R, stiff, KT) == pytest.approx(V * (2 * np.pi * KT / stiff) ** 1.5, rel=1e-6)


@pytest.mark.parametrize("K", [1e-12, 1e3, 1e16])
def test_wall_offset_radius_minimizes_the_free_energy(K):
    """With the solutes held to the ball of radius R − d, the radius is the minimum of
    4πσR² − N_d k_BT ln z(R − d) (a grid search, independent of the bisection's balance), and the
    two limits are R(R − d) = R₀² with (4.19)'s R₀ for N_p and N_p/2."""
    n_d, d = 12, 15.0
    R = theory.dimer_equilibrium_radius(n_d, K, KT, SURFACE_TENSION, wall_offset=d)
    grid = np.linspace(0.97 * R, 1.03 * R, 601)
    free = [4 * np.pi * SURFACE_TENSION * r**2 - n_d * KT * np.log(theory.dimer_partition_function(r - d, K, KT)) for r in grid]
    assert grid[int(np.argmin(free))] == pytest.approx(R, abs=2 * (grid[1] - grid[0]))
    limit = {1e-12: 2 * n_d, 1e16: n_d}.get(K)
    if limit:
        R0 = float(theory.equilibrium_radius(limit, KT, SURFACE_TENSION))
        assert R * (R - d) == pytest.approx(R0**2, rel=1e-6)


@pytest.mark.parametrize("K", [1e2, 1e3, 1e4, 1e5])
def test_pressure_is_the_volume_derivative_of_ln_z(K):
    R, n_d, h = 90.0, 50, 1e-4
    volume = lambda R: 4 * np.pi * R**3 / 3  # noqa: E731
    fd = KT * n_d * (np.log(theory.dimer_partition_function(R + h, K, KT)) - np.log(theory.dimer_partition_function(R - h, K, KT)))
    fd /= volume(R + h) - volume(R - h)
    assert theory.dimer_pressure(n_d, R, K, KT) == pytest.approx(fd, rel=1e-7)


def test_radius_is_monotone_between_the_plateaus():
    Ks = np.logspace(0, 7, 15)
    R = np.array([theory.dimer_equilibrium_radius(50, K, KT, SURFACE_TENSION) for K in Ks])
    assert np.all(np.diff(R) < 0) and R[0] < 100.0 and R[-1] > 70.7107
    for K, r in zip(Ks, R):  # each is a balance
        assert theory.dimer_pressure(50, r, K, KT) == pytest.approx(2 * SURFACE_TENSION / r, rel=1e-9)


def test_fig8_length_is_the_captions_mean_volume_diameter():
    """Fig. 8's caption: (4/3)π(ℓ/2)³ = (V_{N_p/2} + V_{N_p})/2; for N_p = 100 the plateaus are
    R = 100 and 50√2 nm, so ℓ = 2((10⁶ + 50³·2^{3/2})/2)^⅓."""
    expected = 2 * ((100.0**3 + (50 * np.sqrt(2)) ** 3) / 2) ** (1 / 3)
    length = theory.fig8_length(100, KT, SURFACE_TENSION)
    assert length == pytest.approx(expected, rel=1e-4)  # Table 2's σ gives R(100) = 100.000 nm to 1e-5
    volumes = [4 * np.pi / 3 * theory.equilibrium_radius(n, KT, SURFACE_TENSION) ** 3 for n in (50, 100)]
    assert 4 * np.pi / 3 * (length / 2) ** 3 == pytest.approx(np.mean(volumes), rel=1e-12)


def test_monte_carlo_ratio_of_partition_functions():
    """Exact sampling of one dimer in a ball of radius R′ (x₁ uniform, x₂ = x₁ + Gaussian bond,
    kept if inside): the fraction with both particles inside R < R′ is z(R)/z(R′), so
    −k_BT ln(that)/(V′ − V) is the ⟨ln z⟩-derived pressure per dimer across [R, R′]."""
    K, R1, R2, n = 1e4, 90.0, 95.0, 400_000
    rng = np.random.default_rng(3)
    u = rng.normal(size=(n, 3))
    x1 = u / np.linalg.norm(u, axis=1, keepdims=True) * R2 * rng.uniform(size=(n, 1)) ** (1 / 3)
    x2 = x1 + rng.normal(scale=np.sqrt(KT / K), size=(n, 3))
    kept = np.linalg.norm(x2, axis=1) < R2
    inside = (np.linalg.norm(x1[kept], axis=1) < R1) & (np.linalg.norm(x2[kept], axis=1) < R1)
    P = inside.mean()
    se_lnP = np.sqrt((1 - P) / (P * inside.size))  # binomial
    exact = np.log(theory.dimer_partition_function(R1, K, KT) / theory.dimer_partition_function(R2, K, KT))
    assert abs(np.log(P) - exact) < 3 * se_lnP, (np.log(P), exact, se_lnP)
    # the pressure across the interval agrees with the theory's at its middle, to 3 SE plus the
    # interval's own midpoint error (the exact interval average against the midpoint value, 5e-5)
    dV = 4 * np.pi / 3 * (R2**3 - R1**3)
    p_mc, p_mid, p_interval = -KT * np.log(P) / dV, theory.dimer_pressure(1, 0.5 * (R1 + R2), K, KT), -KT * exact / dV
    assert abs(p_mc - p_mid) < 3 * KT * se_lnP / dV + abs(p_interval - p_mid)
