"""The fluid solve's law for an anharmonic energy, in one dimension (docs/multirate.md).

Overdamped dx = −m E'(x) dt + √(2 k_BT m) dW with E = x²/2 + αx⁴/4 (k_BT = m = 1), stepped as the
multirate step's fluid solve steps the modes only the fluid moves:

- ``linear``: the midpoint solve, (1 + ½Δt E''(x)) Δx = Δt F(x) + √(2Δt) ξ, the θ = ½ step that is
  exact for a quadratic energy at every Δt;
- ``k corrections``: k simplified Newton corrections of it towards the trapezoidal rule
  Δx = Δt (F(x) + F(x + Δx))/2 + √(2Δt) ξ, with the Jacobian 1 + ½Δt E''(x) at the start
  (``multirate.fluid_corrections``);
- ``linear + drift``: the midpoint solve plus k_BT d/dx [Δt/(1 + ½Δt E''(x))], the drift of its
  effective mobility's dependence on x through the Hessian (docs/multirate.md, "The drift of the
  fluid solve").

Prints ⟨E⟩/⟨E⟩_Gibbs − 1 ± its standard error (independent walkers) against the quadrature, for
a = Δt E''(0) from 0.3 to 10, the range of ½a ∈ [0, 5] `sibm check` reports for the 2562-vertex
stiff vesicle's fluid solve.

Run: ``python examples/fluid_solve_anharmonic.py [--alpha 0.05] [--walkers 4000] [--steps 1500]``
"""

import argparse

import numpy as np
from scipy.integrate import quad


def gibbs_mean_energy(alpha: float) -> float:
    energy = lambda x: x * x / 2 + alpha * x**4 / 4  # noqa: E731
    weight = lambda x: np.exp(-energy(x))  # noqa: E731
    return quad(lambda x: energy(x) * weight(x), -30, 30)[0] / quad(weight, -30, 30)[0]


def mean_energy(alpha: float, dt: float, corrections: int, walkers: int, steps: int, seed: int = 0,
                hessian_drift: bool = False):
    """(mean, standard error) of E over ``steps`` steps of ``walkers`` independent walkers from x = 0,
    the first 200 steps dropped; ``hessian_drift`` adds the linear solve's drift (module docstring)."""
    rng = np.random.default_rng(seed)
    force = lambda x: -(x + alpha * x**3)  # noqa: E731
    x, total, counted = np.zeros(walkers), np.zeros(walkers), 0
    for step in range(steps):
        noise = np.sqrt(2 * dt) * rng.standard_normal(walkers)
        jacobian = 1 + 0.5 * dt * (1 + 3 * alpha * x**2)
        dx = (dt * force(x) + noise) / jacobian
        for _ in range(corrections):
            dx -= (dx - 0.5 * dt * (force(x) + force(x + dx)) - noise) / jacobian
        if hessian_drift:
            dx -= dt * 0.5 * dt * 6 * alpha * x / jacobian**2  # d/dx [Δt / jacobian]
        x = x + dx
        if step >= 200:
            total += x * x / 2 + alpha * x**4 / 4
            counted += 1
    per_walker = total / counted
    return per_walker.mean(), per_walker.std(ddof=1) / np.sqrt(walkers)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--alpha", type=float, default=0.05, help="quartic coefficient α (default 0.05)")
    parser.add_argument("--walkers", type=int, default=4000)
    parser.add_argument("--steps", type=int, default=1500)
    args = parser.parse_args()
    exact = gibbs_mean_energy(args.alpha)
    variants = {"linear": (0, False), "1 correction": (1, False), "2 corrections": (2, False),
                "3 corrections": (3, False), "linear + drift": (0, True)}
    print(f"alpha = {args.alpha:g}: <E>_Gibbs = {exact:.5f}; <E>/<E>_Gibbs - 1 (± standard error)")
    print("| a = dt E''(0) | " + " | ".join(variants) + " |")
    print("|---" * (len(variants) + 1) + "|")
    for dt in (0.3, 1.0, 4.0, 10.0):
        cells = []
        for k, drift in variants.values():
            mean, stderr = mean_energy(args.alpha, dt, k, args.walkers, args.steps, hessian_drift=drift)
            cells.append(f"{mean / exact - 1:+.4f} ± {stderr / exact:.4f}")
        print(f"| {dt:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
