"""The ``sibm`` command line (also ``python -m sibm``).

Exit codes: 0 success; 1 the run stopped because it diverged (the guard kept the last good state);
2 bad input (config, file or folder), nothing written; 3 ``sibm check``: the time step is unstable;
130 interrupted by SIGINT (a checkpoint was written; ``sibm resume`` continues).
"""

import argparse
import json
import sys
from pathlib import Path

from sibm.config import ConfigError, load_config, to_toml
from sibm.simulation import EXIT_BAD_INPUT, EXIT_OK, EXIT_UNSTABLE


def _run(args):
    from sibm import simulation

    config = load_config(args.config, args.set)
    out = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    if (out / "config.toml").exists():
        raise ConfigError(f"--out {str(out)!r}: already holds a run; use `sibm resume {out}` or another --out")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r}: exists and is not a folder")
    simulation.build(config)  # every input check (files, positions, mesh) before anything is written
    return simulation.start(config, out, quiet=args.quiet)


def _resume(args):
    from sibm import io, simulation

    folder = Path(args.dir)
    if not (folder / io.CONFIG).exists() or not (folder / io.CHECKPOINT).exists():
        raise ConfigError(f"{str(folder)!r}: not a run folder with a checkpoint (config.toml and checkpoint.npz)")
    config = load_config(folder / io.CONFIG)
    if args.steps is not None:
        if args.steps < 1:
            raise ConfigError(f"--steps {args.steps}: must be ≥ 1")
        step = int(io.load_checkpoint(folder)["step"])
        config.time.steps = step + args.steps
        io.atomic_write_bytes(folder / io.CONFIG, lambda f: f.write(to_toml(config).encode()))
    return simulation.resume(config, folder, quiet=args.quiet)


def _check(args):
    import time

    import jax

    from sibm import simulation
    from sibm.integrator import advance
    from sibm.stability import estimate_stability, probe_stability

    if args.probe_steps < 0:
        raise ConfigError(f"--probe-steps {args.probe_steps}: must be 0 (no probe) or a positive number of steps")
    config = load_config(args.config, args.set)
    sim = simulation.build(config)
    print(f"config {args.config}: valid")
    print(f"grid N = {config.grid.N}, L = {config.grid.L:g} nm, h = {config.h:.4g} nm, c = {config.c:.4g} nm; "
          f"{sim.system.n_membrane} membrane vertices, {sim.system.n_solutes} solutes; dt = {config.time.dt:g} ns, "
          f"{config.time.steps} steps")
    state = sim.initial_state()
    run = jax.jit(lambda s: advance(sim.setup, sim.model, s, sim.key, 5))
    jax.block_until_ready(run(state))
    t0 = time.perf_counter()
    jax.block_until_ready(run(state))
    per_step = (time.perf_counter() - t0) / 5
    print(f"cost: {1e3 * per_step:.1f} ms per step here, about {per_step * config.time.steps / 60:.1f} min for the run")
    if sim.setup.force is None:
        print("stability: no forces, the fluid integrator is unconditionally stable")
        return EXIT_OK
    est = estimate_stability(sim.setup, sim.model, sim.X0, config.fluid.rho, config.fluid.mu)
    stable = est.stable
    print(f"stability: {_describe(est)} at the initial configuration")
    if config.fluid.thermal and args.probe_steps > 0:
        probe = probe_stability(sim.setup, sim.model, state, sim.key, args.probe_steps, config.fluid.rho,
                                config.fluid.mu, status=sim.status)
        if probe.estimate is None:
            print(f"stability: UNSTABLE: a thermal probe of {probe.steps} steps diverged: {probe.divergence}")
            stable = False
        else:
            e = probe.estimate
            print(f"stability after a thermal probe of {probe.steps} steps: {_rate_limit(e)}: "
                  f"{'stable' if probe.stable else 'UNSTABLE'} at dt = {e.dt:g} ns (spectral radius {e.spectral_radius:.4f})")
            stable = stable and probe.stable
    return EXIT_OK if stable else EXIT_UNSTABLE


def _describe(est) -> str:
    verdict = "stable" if est.stable else "UNSTABLE"
    return f"spectral radius of the linearized step {est.spectral_radius:.4f} at dt = {est.dt:g} ns: {verdict}; {_rate_limit(est)}"


def _rate_limit(est) -> str:
    if est.fastest_rate > 0:
        return f"fastest relaxation rate {est.fastest_rate:.4g} /ns, largest stable dt ≈ {est.dt_max:.4g} ns"
    return "no restoring force on the structure, so it sets no limit on dt"


def _plot(args):
    from sibm.plots import plot_run

    folder = Path(args.dir)
    if not (folder / "trajectory.h5").exists():
        raise ConfigError(f"{str(folder)!r}: no trajectory.h5 to plot")
    for path in plot_run(folder):
        print(f"wrote {path}")
    return EXIT_OK


def _theory(args):
    import numpy as np

    from sibm import theory, units

    kT = units.BOLTZMANN * args.T
    R = theory.equilibrium_radius(args.particles, kT, args.sigma)
    V = 4 * np.pi / 3 * R**3
    result = {"particles": args.particles, "T": args.T, "sigma": args.sigma,
              "radius_nm": float(R), "volume_nm3": float(V),
              "pressure_amu_per_nm_ns2": float(theory.equilibrium_pressure(args.particles, kT, args.sigma))}
    if args.vertices is not None:
        result["vertices"] = args.vertices
        result["radius_with_membrane_dof_nm"] = float(theory.discrete_equilibrium_radius(args.particles, args.vertices, kT, args.sigma))
    print(json.dumps(result, indent=2))
    return EXIT_OK


def _bench(args):
    import os

    import jax

    from sibm.bench import bench_size, table

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs; {args.points} points; ms")
    print(table({N: bench_size(N, args.points, args.repeat) for N in args.sizes}, args.sizes))
    return EXIT_OK


def parser():
    p = argparse.ArgumentParser(prog="sibm", description="Stochastic immersed boundary method (Wu, Fai, Atzberger & Peskin 2015).",
                                epilog="exit codes: 0 ok, 1 diverged, 2 bad input, 3 unstable (check), 130 interrupted")
    sub = p.add_subparsers(dest="command", required=True)

    def common(q, config=True):
        if config:
            q.add_argument("config", help="TOML configuration file")
            q.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a key")
        q.add_argument("--quiet", action="store_true", help="no progress display")

    q = sub.add_parser("run", help="run a configuration into a run folder")
    common(q)
    q.add_argument("--out", help="run folder (default runs/<config name>)")
    q.set_defaults(func=_run)
    q = sub.add_parser("check", help="validate a configuration; print the stability and cost estimates")
    common(q)
    q.add_argument("--probe-steps", type=int, default=20, metavar="N",
                   help="thermal steps run before a second stability estimate (default 20; 0: none)")
    q.set_defaults(func=_check)
    q = sub.add_parser("resume", help="continue a run from its last checkpoint")
    q.add_argument("dir")
    q.add_argument("--steps", type=int, help="run this many more steps (default: up to time.steps)")
    common(q, config=False)
    q.set_defaults(func=_resume)
    q = sub.add_parser("plot", help="make the figure for a run folder")
    q.add_argument("dir")
    q.set_defaults(func=_plot)
    q = sub.add_parser("theory", help="theoretical equilibrium radius, volume and pressure (4.19)-(4.20)")
    q.add_argument("--particles", type=int, required=True, help="number of solutes N_p")
    q.add_argument("--sigma", type=float, default=3088.2, help="surface tension, amu ns^-2 (Table 2)")
    q.add_argument("--T", type=float, default=311.16, help="temperature, K")
    q.add_argument("--vertices", type=int, help="membrane vertices N_v: also the radius with their N_v − 1 "
                   "degrees of freedom of scale (docs/theory.md)")
    q.set_defaults(func=_theory)
    q = sub.add_parser("bench", help="ms per step at standard sizes")
    q.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    q.add_argument("--points", type=int, default=742)
    q.add_argument("--repeat", type=int, default=5)
    q.set_defaults(func=_bench)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as error:
        print(f"sibm: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
