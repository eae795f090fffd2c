"""The drift of the fluid solve for a configuration-dependent mobility, in two dimensions (docs/multirate.md).

Overdamped dX = M(X)F dt + k_BT ∇·M dt + √(2k_BT M) dW (k_BT = 1) with E = ½k_x x² + ½k_y y² and a
mobility M(x) = [[1, c(x)], [c(x), 1]], c = q tanh x, that couples a stiff x to a soft y, as the
kernel's dependence on X couples the membrane's modes; ∇·M = (0, c'(x)). Stepped as the multirate
step's fluid solve steps the membrane, (I + ½ΔtM(X)H) ΔX = b, b = ΔtM(X)F(X) + √(2Δt) M(X)^½ ξ,
with the drift

- ``explicit``: Δt k_BT ∇·M(X) in b, as the SIBM spreads the drift (3.32), right for the explicit
  step (the Itô drift of its mobility ΔtM);
- ``solve``: k_BT ∇·M_eff(X) added to ΔX, M_eff = (I + ½ΔtM H)⁻¹ΔtM the solve's own effective
  mobility, by a random finite difference (as ``multirate.divergence_correction`` does on the
  branch ``fluid-divergence``, which the 2562-vertex vesicle did not bear out; docs/multirate.md).

For a constant mobility (q = 0) the solve is exact at every Δt. Gibbs: ⟨y⟩ = 0, k_y⟨y²⟩ = 1.
Prints both against ½a_x = ½Δt k_x (stiff, as ½a reaches 5 in `sibm check` of the 2562-vertex
vesicle's fluid solve) with standard errors over independent walkers.

Run: ``python examples/fluid_solve_drift.py [--walkers 4000] [--steps 4000]``
"""

import argparse

import numpy as np

K_SOFT = 0.2
COUPLING = 0.5  # q
RFD_EPS = 1e-4


def coupling(x, q):
    return q * np.tanh(x)


def effective_response(x, vx, vy, kx, dt, q):
    """M_eff(x) v = (I + ½Δt M(x) H)⁻¹ Δt M(x) v, H = diag(k_x, k_y), in closed form."""
    c = coupling(x, q)
    ax, ay = dt * (vx + c * vy), dt * (c * vx + vy)
    return _solve(x, ax, ay, kx, dt, q)


def _solve(x, bx, by, kx, dt, q):
    c = coupling(x, q)
    a11, a12, a21, a22 = 1 + 0.5 * dt * kx, 0.5 * dt * c * K_SOFT, 0.5 * dt * c * kx, 1 + 0.5 * dt * K_SOFT
    det = a11 * a22 - a12 * a21
    return (a22 * bx - a12 * by) / det, (a11 * by - a21 * bx) / det


def moments(kx: float, dt: float, drift: str, walkers: int, steps: int, q: float = COUPLING, seed: int = 0):
    """((⟨y⟩, SE), (k_y⟨y²⟩, SE), (k_x⟨x²⟩, SE)): time averages of each walker over ``steps``
    steps after a burn-in of 10 relaxation times of y, then the mean and standard error over the
    independent walkers, from Gibbs draws."""
    if drift not in ("explicit", "solve"):
        raise ValueError(f"drift = {drift!r}: must be 'explicit' or 'solve'")
    rng = np.random.default_rng(seed)
    x, y = rng.normal(0, kx**-0.5, walkers), rng.normal(0, K_SOFT**-0.5, walkers)
    burn = int(np.ceil(10 / (K_SOFT * dt)))
    sums = np.zeros((3, walkers))
    for step in range(burn + steps):
        c = coupling(x, q)
        fx, fy = -kx * x, -K_SOFT * y
        z1, z2 = rng.standard_normal(walkers), rng.standard_normal(walkers)
        bx = dt * (fx + c * fy) + np.sqrt(2 * dt) * z1
        by = dt * (c * fx + fy) + np.sqrt(2 * dt) * (c * z1 + np.sqrt(1 - c * c) * z2)  # M^½ by Cholesky
        if drift == "explicit":
            by = by + dt * q / np.cosh(x) ** 2  # Δt ∂_x M_yx
        dx, dy = _solve(x, bx, by, kx, dt, q)
        if drift == "solve":
            ex, ey = rng.standard_normal(walkers), rng.standard_normal(walkers)
            plus = effective_response(x + 0.5 * RFD_EPS * ex, ex, ey, kx, dt, q)
            minus = effective_response(x - 0.5 * RFD_EPS * ex, ex, ey, kx, dt, q)
            dx, dy = dx + (plus[0] - minus[0]) / RFD_EPS, dy + (plus[1] - minus[1]) / RFD_EPS
        x, y = x + dx, y + dy
        if step >= burn:
            sums += (y, K_SOFT * y * y, kx * x * x)
    means = sums / steps
    return tuple((float(m.mean()), float(m.std(ddof=1) / np.sqrt(walkers))) for m in means)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walkers", type=int, default=4000)
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()
    print(f"k_y = {K_SOFT}, q = {COUPLING}, {args.walkers} walkers × {args.steps} steps; Gibbs: <y> = 0, "
          f"k_y<y²> = 1 (std of y: {K_SOFT ** -0.5:.2f})")
    for kx, dt in ((0.2, 1.0), (2.0, 1.0), (20.0, 1.0), (20.0, 0.25), (20.0, 0.1), (2.0, 0.1)):
        for drift in ("explicit", "solve"):
            (m, se), (v, sv), (w, sw) = moments(kx, dt, drift, args.walkers, args.steps)
            print(f"½a_x = {0.5 * dt * kx:5.2f} (k_x = {kx:g}, Δt = {dt:g})  {drift:8s}  <y> = {m:+.4f} ± {se:.4f}  "
                  f"k_y<y²> = {v:.4f} ± {sv:.4f}  k_x<x²> = {w:.4f} ± {sw:.4f}")


if __name__ == "__main__":
    main()
