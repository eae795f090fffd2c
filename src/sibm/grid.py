"""The periodic Eulerian grid and its discrete Fourier operators, eqs. (3.41)–(3.48).

Fields are stored component-first: a velocity field has shape ``(3, N, N, N)`` in physical
space and ``(3, N, N, N//2 + 1)`` in Fourier space. Only the half spectrum k₃ ≤ N/2 of a real
field is stored (``numpy.fft.rfftn`` layout); the other half follows from û_{N−k} = conj(û_k).
Transforms use the paper's normalization (3.41)–(3.42): û_k = N⁻³ Σ_m u_m e^{−2πi m·k/N}.
"""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

SPATIAL_AXES = (-3, -2, -1)


@dataclass(frozen=True)
class Grid:
    """A periodic cube of side ``L`` (nm) with ``N`` points per direction at x_m = m h."""

    N: int
    L: float

    def __post_init__(self):
        if not isinstance(self.N, (int, np.integer)) or self.N < 4 or self.N % 2:
            raise ValueError(f"grid.N = {self.N!r}: must be an even integer >= 4")
        if not np.isfinite(self.L) or self.L <= 0:
            raise ValueError(f"grid.L = {self.L!r}: must be a positive length in nm")

    @property
    def h(self) -> float:
        """Mesh width h = L/N."""
        return self.L / self.N

    @property
    def physical_shape(self) -> tuple[int, int, int]:
        return (self.N, self.N, self.N)

    @property
    def spectral_shape(self) -> tuple[int, int, int]:
        return (self.N, self.N, self.N // 2 + 1)

    @property
    def volume(self) -> float:
        return self.L**3


def wavenumber_indices(grid: Grid):
    """Integer indices (k₁, k₂, k₃) of the stored half spectrum, 0 ≤ k_α < N, shaped to broadcast."""
    N = grid.N
    k_full = np.arange(N)
    k_half = np.arange(N // 2 + 1)
    return (k_full[:, None, None], k_full[None, :, None], k_half[None, None, :])


def _signed(k, N):
    """k as a signed wavenumber in [−N/2, N/2): makes every symbol exactly odd or even under k → N − k."""
    return np.where(k < N // 2, k, k - N)


def gradient_symbol(grid: Grid):
    """The real vector s_k = sin(2πk/N) with D̂_k = (i/h) s_k, eq. (3.45), as three
    broadcastable NumPy arrays (exactly 0 at k_α = 0 and N/2, exactly odd in k)."""
    N = grid.N
    out = []
    for k in wavenumber_indices(grid):
        s = np.sin(2.0 * np.pi * _signed(k, N) / N)
        out.append(np.where((k == 0) | (k == N // 2), 0.0, s))
    return tuple(out)


def laplacian_rate(grid: Grid, kinematic_viscosity: float) -> np.ndarray:
    """1/τ_k = (4μ/(ρh²)) Σ_α sin²(πk_α/N), eq. (3.46), on the half spectrum (0 at k = 0)."""
    N = grid.N
    s2 = sum(np.sin(np.pi * _signed(k, N) / N) ** 2 for k in wavenumber_indices(grid))
    return 4.0 * kinematic_viscosity / grid.h**2 * s2


def in_K(grid: Grid) -> np.ndarray:
    """Mask of the set 𝒦 of eq. (3.48): every k_α is 0 or N/2, where D̂_k = 0.

    These are also exactly the self-conjugate modes k ≡ −k (mod N), so a real field is real there.
    """
    k1, k2, k3 = wavenumber_indices(grid)
    half = grid.N // 2
    mask = ((k1 == 0) | (k1 == half)) & ((k2 == 0) | (k2 == half)) & ((k3 == 0) | (k3 == half))
    return np.broadcast_to(mask, grid.spectral_shape).copy()


def half_spectrum_weights(grid: Grid) -> np.ndarray:
    """Multiplicity of each stored mode in the full spectrum: 1 on the planes k₃ = 0 and
    k₃ = N/2 (whose conjugates are stored too), 2 elsewhere. Σ_full |û|² = Σ_half w |û|²."""
    w = np.full(grid.spectral_shape, 2.0)
    w[..., 0] = 1.0
    w[..., -1] = 1.0
    return w


def unique_mode_mask(grid: Grid) -> np.ndarray:
    """Mask selecting each pair {k, N−k} of the full spectrum exactly once (k = 0 excluded)."""
    k1, k2, k3 = np.broadcast_arrays(*wavenumber_indices(grid))
    N = grid.N
    mask = np.ones(grid.spectral_shape, dtype=bool)
    for plane in (0, N // 2):
        on_plane = k3 == plane
        # within a self-conjugate plane keep the lexicographically smaller of k and −k
        c1, c2 = (-k1) % N, (-k2) % N
        keep = (k1 < c1) | ((k1 == c1) & (k2 <= c2))
        mask &= ~on_plane | keep
    mask[0, 0, 0] = False
    return mask


def to_spectral(field, grid: Grid):
    """û_k of eq. (3.41) for a real field with spatial axes last."""
    return jnp.fft.rfftn(field, axes=SPATIAL_AXES) / grid.N**3


def to_physical(field_hat, grid: Grid):
    """u_m of eq. (3.42) from a half spectrum."""
    return jnp.fft.irfftn(field_hat, s=grid.physical_shape, axes=SPATIAL_AXES) * grid.N**3


def project_divergence_free(v_hat, s, inv_s2):
    """P⊥_k v̂_k = v̂_k − s_k (s_k·v̂_k)/|s_k|², eq. (3.47), with P⊥ = I on 𝒦 (``inv_s2`` = 0 there).

    D̂_k ∥ s_k, so P⊥ removes exactly the component that D̂_k· would see.
    """
    s1, s2, s3 = s
    along = (s1 * v_hat[0] + s2 * v_hat[1] + s3 * v_hat[2]) * inv_s2
    return jnp.stack([v_hat[0] - s1 * along, v_hat[1] - s2 * along, v_hat[2] - s3 * along])


def inverse_s2(grid: Grid) -> np.ndarray:
    """1/|s_k|² off 𝒦 and 0 on 𝒦, the factor used by the projections (3.47) and pressure (3.49)."""
    s1, s2, s3 = gradient_symbol(grid)
    s_sq = np.broadcast_to(s1**2 + s2**2 + s3**2, grid.spectral_shape)
    out = np.zeros(grid.spectral_shape)
    off = ~in_K(grid)
    out[off] = 1.0 / s_sq[off]
    return out


_PHASE_TABLE_BITS = 8
_PHASE_TABLE = 2.0 * np.pi * np.arange(2**_PHASE_TABLE_BITS) / 2**_PHASE_TABLE_BITS


def _unit_phasor(bits32):
    """(cos θ, sin θ) at θ = 2π b/2³² for integers 0 ≤ b < 2³² (higher bits are an error the
    caller must mask): the top 8 bits pick θ₀ from a table of exact cos θ₀, sin θ₀, the low 24 bits
    give θ₁ < 2π/256, whose cos and sin are Taylor polynomials to θ₁⁶ and θ₁⁷ (truncation below
    4e-18), and e^{iθ} = e^{iθ₀}e^{iθ₁}. Equal to cos θ + i sin θ to round-off; XLA's float64 cos
    and sin were half the cost of :func:`complex_normal` on CPU (docs/performance.md)."""
    coarse = (bits32 >> (32 - _PHASE_TABLE_BITS)).astype(jnp.int32)
    fine = (bits32 & (2 ** (32 - _PHASE_TABLE_BITS) - 1)).astype(jnp.float64) * (2.0 * np.pi * 2.0**-32)
    f2 = fine * fine
    cos_fine = 1.0 + f2 * (-1 / 2 + f2 * (1 / 24 + f2 * (-1 / 720)))
    sin_fine = fine * (1.0 + f2 * (-1 / 6 + f2 * (1 / 120 + f2 * (-1 / 5040))))
    cos_coarse, sin_coarse = jnp.asarray(np.cos(_PHASE_TABLE))[coarse], jnp.asarray(np.sin(_PHASE_TABLE))[coarse]
    return cos_coarse * cos_fine - sin_coarse * sin_fine, sin_coarse * cos_fine + cos_coarse * sin_fine


def complex_normal(key, shape):
    """Complex Gaussians with independent real and imaginary parts of variance ½ (E|z|² = 1).

    Box–Muller from one 64-bit draw per value: the high 32 bits give |z|² = −ln u ~ Exp(1), the low
    32 bits the phase (:func:`_unit_phasor`). About 2× faster than ``jax.random.normal`` on CPU;
    the tail is cut at |z|² = 32 ln 2 ≈ 22, a probability of 2e-10.
    """
    bits = jax.random.bits(key, shape, dtype=jnp.uint64)
    u = ((bits >> 32).astype(jnp.float64) + 0.5) * 2.0**-32
    radius = jnp.sqrt(-jnp.log(u))
    cos, sin = _unit_phasor(bits & 0xFFFFFFFF)
    return jax.lax.complex(radius * cos, radius * sin)


def hermitian_white_noise(key, grid: Grid, leading_shape=()):
    """Fourier coefficients of real white noise: the half spectrum of Ŵ = N^{3/2} × (3.41) of a
    field of independent standard normals.

    Off 𝒦, Ŵ_k is complex with independent real and imaginary parts of variance ½; on 𝒦 it is
    real with variance 1; and Ŵ_{N−k} = conj(Ŵ_k) holds inside the stored self-conjugate planes.
    The paper's Ĝ_k of (3.53) is √2 Ŵ_k off 𝒦 and Ŵ_k on 𝒦.
    """
    w = complex_normal(key, tuple(leading_shape) + grid.spectral_shape)
    # Symmetrize the planes k₃ = 0 and k₃ = N/2: W ← (W + conj(W_reflected))/√2 keeps the
    # variance ½ per part off 𝒦 and gives real values of variance 1 on 𝒦.
    planes = w[..., :: grid.N // 2]
    reflected = jnp.roll(jnp.flip(planes, axis=(-3, -2)), 1, axis=(-3, -2))
    symmetric = (planes + jnp.conj(reflected)) * np.sqrt(0.5)
    return w.at[..., :: grid.N // 2].set(symmetric)


def transverse_basis(grid: Grid):
    """Real orthonormal vectors (e₁, e₂) spanning the plane ⊥ s_k of every stored mode, and e₃
    completing them on 𝒦 (zero off 𝒦); each of shape (3, N, N, N//2 + 1).

    The vectors are built from P⊥_k applied to coordinate axes chosen by |s_k|, so they are even
    in k (e(N−k) = e(k)) and a Hermitian amplitude times them is again Hermitian. On 𝒦 they are the
    coordinate axes.
    """
    s = np.stack(np.broadcast_arrays(*gradient_symbol(grid)))  # (3, N, N, N/2+1)
    s_sq = np.sum(s**2, axis=0)
    on_K = in_K(grid)
    unit_s = np.where(on_K, 0.0, s / np.sqrt(np.where(on_K, 1.0, s_sq)))
    order = np.argsort(np.abs(s), axis=0, kind="stable")  # axes least aligned with s first
    axes = np.eye(3)

    def project(v):
        return v - unit_s * np.sum(unit_s * v, axis=0)

    a = axes[order[0]].transpose(3, 0, 1, 2)
    e1 = project(a)
    e1 /= np.linalg.norm(e1, axis=0)
    b = axes[order[1]].transpose(3, 0, 1, 2)
    e2 = project(b)
    e2 -= e1 * np.sum(e1 * e2, axis=0)
    e2 /= np.linalg.norm(e2, axis=0)
    e3 = np.where(on_K, axes[order[2]].transpose(3, 0, 1, 2), 0.0)
    return e1, e2, e3


def divergence_free_white_noise(key, grid: Grid, basis):
    """A draw with the law of P⊥_k Ŵ_k for the Hermitian white noise Ŵ of
    :func:`hermitian_white_noise` with three components, from two scalar draws: Σ_i e_i (e_i·Ŵ)
    with (e_i·Ŵ) independent scalar white noises. ``basis`` is :func:`transverse_basis`.

    On 𝒦 (P⊥ = I) the third component is added from eight extra real normals.
    """
    e1, e2, e3 = basis
    key_plane, key_K = jax.random.split(key)
    w = hermitian_white_noise(key_plane, grid, (2,))
    K_index = np.nonzero(in_K(grid))
    w3 = jnp.zeros(grid.spectral_shape).at[K_index].set(jax.random.normal(key_K, (len(K_index[0]),)))
    return e1 * w[0] + e2 * w[1] + e3 * w3
