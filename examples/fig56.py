"""Figs. 5–6 and Table 1 from SIBM runs: each vesicle's radius and volume against time (one column
per run) with (4.19), the soft wall's offset line, its Monte Carlo reference and the fitted volume
relaxation; and a Markdown table of the equilibrium against the reference.

Run: ``python examples/fig56.py runs/reduced_np24:runs/reduced_np24_mc ... --out figs56.png``
(seconds). Each argument is RUN or RUN:REFERENCE (a Monte Carlo run of the same config). τ_V = R²/(4σP) is the membrane-limited
relaxation time; "τ with diffusion" the slowest mode when the solutes (D = k_BT/(6πμa)) must diffuse
to follow the wall, with the wall offset 2c (`sibm.theory.osmotic_relaxation_time`). The equilibrium averages start where
the radius first crosses the mean of its second half, plus five autocorrelation times, or at the
run's ``output.equilibration`` if that is later (`sibm.io.equilibration_time`); the
reference's after its own ``output.equilibration``. τ is the exponential fit to V(t). Means ±
autocorrelation-corrected SE; z = (R − R_ref)/combined SE. "R's SE at τ fit" is the SE of R if its
autocorrelation is e^{−t/τ} with the fitted τ (`sibm.statistics.relaxation_stderr`): the
autocorrelation estimate comes out low on series of a few τ.
"""

import argparse
from pathlib import Path

import numpy as np

from sibm import io, theory
from sibm.config import load_config
from sibm.plots import draw_vesicle
from sibm.statistics import compare, mean_stderr, relaxation_stderr


def equilibrium(folder: Path, after: float) -> dict:
    """Equilibrated series of a run folder after ``after`` ns."""
    return io.equilibrated_series(io.read_series(folder), after)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", metavar="RUN[:REFERENCE]")
    parser.add_argument("--out", default="figs56.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [tuple(map(Path, text.split(":", 1))) if ":" in text else (Path(text), None) for text in args.runs]
    fig, axes = plt.subplots(2, len(pairs), figsize=(4.6 * len(pairs), 7), squeeze=False)
    print("| N_p | R₀ → R (nm) | R Monte Carlo (nm) | z | R's SE at τ fit | z at it | (4.19) | τ fit (ns) | τ_V (ns) | "
          "τ with diffusion (ns) | averaged after (ns) | ΛF jump (4.23) | k_BT n(centroid) | N_p k_BT/V |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for column, (run, reference) in enumerate(pairs):
        config = load_config(run / io.CONFIG)
        series, snapshots, _ = io.read_trajectory(run)
        n, kT, sigma = config.solutes.count, config.kT, config.membrane.sigma
        n_v = snapshots["membrane"].shape[1]
        fit = draw_vesicle(axes[0, column], axes[1, column], config, series, n_v, reference)
        axes[0, column].set_title(f"{run.name}: N_p = {n}", fontsize=9)
        if fit is None:
            raise SystemExit(f"{run}: no volume relaxation could be fitted")
        try:
            after = io.equilibration_time(config, series)
        except ValueError as error:
            raise SystemExit(f"{run}: {error}") from None
        ours = io.equilibrated_series(series, after)
        R = mean_stderr(ours["radius"])
        tau_V, tau_D = theory.vesicle_relaxation_times(config, n_v, R.mean)
        se_fit = relaxation_stderr(ours["radius"], fit.tau, float(series["time"][1] - series["time"][0]))
        ref, z, z_fit = "–", "–", "–"
        if reference is not None:
            ref_series = equilibrium(reference, load_config(reference / io.CONFIG).output.equilibration)
            c = compare(ours["radius"], ref_series["radius"])
            ref, z = f"{c.b.mean:.2f} ± {c.b.stderr:.2f}", f"{c.z:+.1f}"
            z_fit = f"{(R.mean - c.b.mean) / np.hypot(se_fit, c.b.stderr):+.1f}"
        jump, density = mean_stderr(ours["pressure_jump"]), mean_stderr(kT * ours["solute_density"])
        print(f"| {n} | {series['radius'][0]:.1f} → {R.mean:.2f} ± {R.stderr:.2f} | {ref} | {z} | {se_fit:.2f} | {z_fit} | "
              f"{float(theory.equilibrium_radius(n, kT, sigma)):.2f} | {fit.tau:.3g} ± {fit.tau_stderr:.2g} | "
              f"{tau_V:.3g} | {'–' if tau_D is None else f'{tau_D:.3g}'} | {after:.4g} | {jump.mean:.4g} ± {jump.stderr:.2g} | {density.mean:.4g} ± {density.stderr:.2g} | "
              f"{n * kT / (4 * np.pi / 3 * R.mean**3):.4g} |")
        for ax in axes[:, column]:
            ax.axvline(after, color="0.5", lw=0.6, ls="--")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
