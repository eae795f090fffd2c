"""§4.2 / Fig. 3 of Wu, Fai, Atzberger & Peskin (2015): solutes in a spherically symmetric well.

N_p = 100 point solutes confined by the well (4.8) of radius R = 125 nm (barrier 15 k_BT from R − c
to R) in the fluctuating fluid of Table 2 (N = 64, L = 500 nm, Δt = 1 ns, 10 000 steps). The wall
pressure (4.9)–(4.10) is recorded every step; its mean, with an autocorrelation-corrected standard
error, is compared with van 't Hoff N_p k_BT/V = 31.6225 for the hard-wall volume V = 4πR³/3 and with
the soft-well prediction :func:`sibm.theory.soft_well_wall_pressure`.

Choices the paper leaves open: Stokes radius r = 1 nm (γ = 6πμr); φ_c(r) = φ(r/c)/c in (4.8), with λ
set by the barrier; solutes start from the equilibrium (Boltzmann) distribution inside the well and
the fluid from its equilibrium law, so no equilibration transient (the paper starts from rest and
sees one until 1750 ns); the first 500 ns are still excluded from the averages.

Run: ``python examples/sec42_spherical_well.py --out runs/sec42`` (``--steps``, ``--N``, ``--seed``).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.builder import build
from sibm.config import ConfigError, parse_config
from sibm.fluid import equilibrium_velocity
from sibm.kernel import phi
from sibm.observables import temperature, wall_pressure
from sibm.run import BlockRunner, DivergenceError, ProgressPrinter
from sibm.statistics import mean_stderr
from sibm.theory import soft_well_wall_pressure, van_t_hoff_pressure
from sibm.units import BOLTZMANN, TEMPERATURE, VISCOSITY


def boltzmann_positions(rng, n, center, R, strength, c, kT):
    """n independent draws from ∝ exp(−U(r)/k_BT) inside the barrier top r < R (rejection)."""
    out = []
    while len(out) < n:
        p = rng.uniform(-R, R, size=(4 * n, 3))
        r = np.linalg.norm(p, axis=1)
        U = strength * np.asarray(phi((r - R) / c)) / c
        keep = (r < R) & (rng.uniform(size=r.size) < np.exp(-U / kT))
        out.extend(p[keep])
    return center + np.array(out[:n])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--N", type=int, default=64)
    parser.add_argument("--L", type=float, default=500.0)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--radius", type=float, default=125.0, help="well radius R in nm")
    parser.add_argument("--barrier", type=float, default=15.0, help="barrier in k_BT")
    parser.add_argument("--stokes-radius", type=float, default=1.0, help="solute Stokes radius in nm")
    parser.add_argument("--equilibration", type=float, default=500.0, help="ns excluded from averages")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("sec42"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    # Parameters (Table 2 fluid, the config's defaults) and the problem: the solutes, the well (4.8)
    # (λ set by the barrier) and the run guard, as `sibm run` builds them from this config
    T, dt = TEMPERATURE, 1.0
    kT = BOLTZMANN * T
    try:
        config = parse_config({
            "seed": args.seed, "grid": {"N": args.N, "L": args.L}, "time": {"dt": dt, "steps": args.steps},
            "fluid": {"T": T}, "confinement": {"kind": "sphere", "radius": args.radius},
            "solutes": {"count": args.particles, "stokes_radius": args.stokes_radius, "barrier_kT": args.barrier},
        })
    except ConfigError as error:
        parser.error(str(error))
    sim = build(config)
    stepper, grid, c = sim.stepper, sim.fluid.grid, sim.fluid.kernel_width
    well = sim.system.term("interaction").params
    center, strength = np.asarray(well["center"]), float(well["strength"])
    gamma = 6 * np.pi * VISCOSITY * args.stokes_radius
    # solutes from the Boltzmann distribution of the well, fluid from its equilibrium law
    rng = np.random.default_rng(args.seed)
    X0 = boltzmann_positions(rng, args.particles, center, args.radius, strength, c, kT)
    state = stepper.init(X0, equilibrium_velocity(stepper.coefficients, sim.key_initial, grid, sim.fluid.rho, kT))

    def observe(stepper, s):
        p = stepper.system.term("interaction").params
        return {"wall_pressure": wall_pressure(stepper.system.split(s.X).solutes, p["center"], p["radius"],
                                               p["strength"], p["c"]),
                "temperature": temperature(s.u_hat, grid, sim.fluid.rho)}

    # Main loop
    start = time.perf_counter()
    runner = BlockRunner(stepper, sim.key, observe, 1, sim.status, sim.messages)
    progress = ProgressPrinter(args.steps, 0, enabled=not args.quiet, label="sec42: step")
    try:
        state, series, _ = runner.records(state, args.steps, per_block=500, progress=progress)
    except DivergenceError as error:
        raise SystemExit(f"stopped: {error}")
    wall = time.perf_counter() - start

    # Analysis
    skip = int(round(args.equilibration / dt))
    est = mean_stderr(series["wall_pressure"][skip:])
    hard = float(van_t_hoff_pressure(args.particles, kT, 4 * np.pi / 3 * args.radius**3))
    soft = float(soft_well_wall_pressure(args.particles, kT, args.radius, strength, c))
    print(f"<p_wall> = {est.mean:.4f} ± {est.stderr:.4f} amu nm^-1 ns^-2 (tau_int = {est.tau_int:.1f} steps)")
    print(f"van 't Hoff, hard wall V = 4πR³/3: {hard:.4f} ({(est.mean - hard) / est.stderr:+.1f} SE); "
          f"soft well (theory.soft_well_wall_pressure): {soft:.4f} ({(est.mean - soft) / est.stderr:+.1f} SE)")
    print(f"wall time {wall:.0f} s")
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"wall_pressure": {"mean": est.mean, "stderr": est.stderr, "tau_int": est.tau_int},
               "van_t_hoff_hard_wall": hard, "soft_well_prediction": soft,
               "temperature": dict(zip(("mean", "stderr"), mean_stderr(series["temperature"][skip:])[:2])),
               "parameters": vars(args) | {"out": str(args.out), "lambda": strength, "gamma": gamma},
               "wall_seconds": wall}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.savez(args.out / "series.npz", **series)
    plot(series["wall_pressure"], dt, est.mean, hard, soft, skip, args.out / "fig3.png")
    print(f"wrote {args.out / 'fig3.png'} and {args.out / 'summary.json'}")


def plot(p, dt, mean, hard, soft, skip, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(p.size) * dt
    window = 200
    running = np.convolve(p, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, p, lw=0.3, color="0.7", label="p_wall(t) (4.9)")
    ax.plot(t[window - 1:], running, lw=1, color="C0", label=f"{window} ns running mean")
    ax.axhline(hard, color="k", ls="--", label=f"van 't Hoff, V = 4πR³/3: {hard:.2f}")
    ax.axhline(soft, color="C3", ls=":", label=f"soft-well prediction: {soft:.2f}")
    ax.axhline(mean, color="C0", ls="-.", label=f"time average after {skip} ns: {mean:.2f}")
    ax.set_xlabel("time (ns)")
    ax.set_ylabel("wall pressure (amu nm⁻¹ ns⁻²)")
    ax.set_ylim(0, 3 * hard)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
