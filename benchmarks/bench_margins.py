"""Seconds for the eigenvalue margins that ``sibm check`` prints for the implicit and multirate
steps (:func:`sibm.stability.implicit_margins`, ARPACK on jitted operators) at a config's initial
configuration, and the four ends found.

Run: ``python benchmarks/bench_margins.py docs/validation/stiff_vesicle642.toml --set
membrane.slip=normal`` (``--set time.scheme=implicit`` for the implicit step's substeps). One
timed call after the operators' compilation; ARPACK's work does not repeat exactly across
machines, so compare before and after on the same machine.
"""

import argparse
import time

import jax
import jax.numpy as jnp

import sibm  # noqa: F401  (float64)
from sibm.builder import build
from sibm.config import load_config
from sibm.stability import implicit_margins


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    sim = build(load_config(args.config, args.set))
    X = jnp.asarray(sim.X0)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {args.config} {' '.join(args.set)}: "
          f"{sim.stepper.system.n_membrane} vertices, {sim.stepper.system.n_solutes} solutes, N = {sim.fluid.grid.N}")
    start = time.perf_counter()
    margins = implicit_margins(sim.stepper, X)
    print(f"implicit_margins: {time.perf_counter() - start:.1f} s")
    for name, value in margins._asdict().items():
        print(f"  {name:16s} {value:.4g}")


if __name__ == "__main__":
    main()
