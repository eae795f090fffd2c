"""The theory curve of Fig. 8: the equilibrium volume of N_p/2 dimers (3.12) in a vesicle under
Table 2's tension against log₁₀(½Kℓ²/(3/2 k_BT)), with the two plateaus (4.19) for N_p/2 and N_p
particles (docs/theory.md, "Dimers"). ℓ as in Fig. 8's caption: (4/3)π(ℓ/2)³ = (V_{N_p/2} + V_{N_p})/2.

Run: ``python examples/fig8_theory.py --particles 100 --out docs/fig8_theory.png`` (about a minute).
"""

import argparse

import numpy as np

from sibm import theory, units


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--out", default="fig8_theory.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kT, sigma, n = units.BOLTZMANN * units.TEMPERATURE, units.SURFACE_TENSION, args.particles
    R_free, R_bound = theory.equilibrium_radius(n, kT, sigma), theory.equilibrium_radius(n // 2, kT, sigma)
    length = theory.fig8_length(n, kT, sigma)
    K = np.logspace(-1, 7, 161)
    x = [theory.dimer_stiffness_axis(k, kT, length) for k in K]
    V = [4 * np.pi / 3 * theory.dimer_equilibrium_radius(n // 2, k, kT, sigma) ** 3 for k in K]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, V, color="C0", label=f"{n // 2} dimers, hard wall (theory)")
    for R, label in ((R_free, f"(4.19), {n} monomers"), (R_bound, f"(4.19), {n // 2} particles")):
        ax.axhline(4 * np.pi / 3 * R**3, color="k", ls="--", lw=0.8)
        ax.text(x[0], 4 * np.pi / 3 * R**3, label, va="bottom", fontsize=8)
    ax.set(xlabel=f"log₁₀(½Kℓ²/(3/2 k_BT)), ℓ = {length:.1f} nm", ylabel="equilibrium volume (nm³)")
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}; midpoint of the transition at axis value "
          f"{x[int(np.argmin(np.abs(np.array(V) - 0.5 * (V[0] + V[-1]))))]:.2f}")


if __name__ == "__main__":
    main()
