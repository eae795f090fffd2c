"""Means and standard errors of correlated time series (NumPy; used at the edges, not in the step)."""

from typing import NamedTuple

import numpy as np


class SeriesEstimate(NamedTuple):
    mean: float
    stderr: float
    tau_int: float  # integrated autocorrelation time, in samples
    n: int


def autocorrelation(x) -> np.ndarray:
    """Normalized autocorrelation ρ(t), t = 0…n−1, of a 1-D series (FFT, zero padded)."""
    x = np.asarray(x, dtype=float)
    n = x.size
    d = x - x.mean()
    f = np.fft.rfft(d, 2 * n)
    acov = np.fft.irfft(f * np.conj(f))[:n] / n
    if acov[0] == 0:
        return np.ones(n) if n else acov
    return acov / acov[0]


def integrated_autocorrelation_time(x, window_factor: float = 5.0) -> float:
    """τ_int = 1 + 2 Σ_{t=1}^{M} ρ(t) with Sokal's automatic window: the smallest M ≥ c τ_int(M)."""
    rho = autocorrelation(x)
    if rho.size < 2:
        return 1.0
    tau = 2.0 * np.cumsum(rho) - 1.0  # τ_int(M) for M = 0, 1, …
    m = np.arange(rho.size)
    ok = m >= window_factor * tau
    window = int(np.argmax(ok)) if ok.any() else rho.size - 1
    return float(max(tau[window], 1.0 / rho.size))


def mean_stderr(x) -> SeriesEstimate:
    """Mean of a series and its standard error √(Var · τ_int / n) from the series' own autocorrelation."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"need a 1-D series of at least 2 values, got shape {x.shape}")
    tau = integrated_autocorrelation_time(x)
    return SeriesEstimate(float(x.mean()), float(np.sqrt(x.var() * tau / x.size)), tau, x.size)



class TwoSampleTest(NamedTuple):
    statistic: float  # Kolmogorov–Smirnov D = sup |F_a − F_b|
    p_value: float  # from the effective sample sizes n/τ_int
    effective_sizes: tuple


def two_sample_ks(a, b) -> TwoSampleTest:
    """Kolmogorov–Smirnov test that two correlated series sample one law: D is the usual
    statistic, and Kolmogorov's asymptotic law of √n_e D is applied with n_e = n_a n_b/(n_a + n_b)
    of the effective sizes n/τ_int (a correlated series carries about that many independent draws)."""
    from scipy.stats import kstwobign

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    sizes = tuple(x.size / integrated_autocorrelation_time(x) for x in (a, b))
    sa, sb = np.sort(a), np.sort(b)
    grid = np.concatenate([sa, sb])
    D = float(np.max(np.abs(np.searchsorted(sa, grid, side="right") / sa.size
                            - np.searchsorted(sb, grid, side="right") / sb.size)))
    n_e = sizes[0] * sizes[1] / (sizes[0] + sizes[1])
    return TwoSampleTest(D, float(kstwobign.sf(np.sqrt(n_e) * D)), sizes)


class Comparison(NamedTuple):
    a: SeriesEstimate
    b: SeriesEstimate
    z: float  # (mean_a − mean_b) / √(SE_a² + SE_b²)
    ks: TwoSampleTest


def compare(a, b) -> Comparison:
    """Do two correlated series sample one law? Their means with autocorrelation-corrected SEs, the
    difference in combined SEs, and the effective-size Kolmogorov–Smirnov test (docs/mc.md)."""
    ea, eb = mean_stderr(a), mean_stderr(b)
    spread = np.hypot(ea.stderr, eb.stderr)
    z = (ea.mean - eb.mean) / spread if spread > 0 else (0.0 if ea.mean == eb.mean else np.copysign(np.inf, ea.mean - eb.mean))
    return Comparison(ea, eb, float(z), two_sample_ks(a, b))
