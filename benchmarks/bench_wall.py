"""The solute–membrane interaction (3.9) by the cell list against all pairs: ms of its gradient
(the forces, as the step needs them) for vesicles of 162–10242 vertices and 100–1000
solutes, on the cell grid that :func:`sibm.solutes.make_cell_grid` would choose without its cost
rule, and the measured ratio of a cell slot's cost to a pair's, which bounds that rule's threshold.

Run: ``python benchmarks/bench_wall.py`` (``--repeat 7``; ``--split`` adds the cell list's energy alone
and its gradients with respect to the vertices and to the solutes). The vesicle has radius R in a box of
L = 5R with Table 2's c = 7.8125 nm; solutes lie in the wall's shell (|r − R| < 2c), where the
step spends its time when they press on the membrane (every slot is evaluated wherever they are).
"""

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.bench import timed
from sibm.cache import jit
from sibm.mesh import icosphere, total_area
from sibm.solutes import make_cell_grid, wall_energy_all_pairs, wall_energy_cells

C = 7.8125


def case(subdivisions: int, n_solutes: int, radius: float, seed: int = 0):
    V, mesh = icosphere(subdivisions)
    L = 5 * radius
    X = L / 2 + radius * V
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n_solutes, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = L / 2 + (radius + rng.uniform(-2 * C, 2 * C, size=(n_solutes, 1))) * u
    area_per_vertex = float(total_area(jnp.asarray(X), mesh)) / len(X)
    cells = make_cell_grid(X, C, L, area_per_vertex=area_per_vertex, cost_rule=False)
    return jnp.asarray(X), jnp.asarray(P), cells, L


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--split", action="store_true", help="the cell list's energy and its two gradients apart")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs")
    print(f"{'vertices':>8s} {'solutes':>7s} {'R':>6s} {'cap':>4s} {'all pairs':>10s} {'cells':>8s} "
          f"{'cells/all':>9s} {'slot/pair cost':>14s}")
    ratios = []
    for subdivisions, radius in ((2, 40.0), (3, 100.0), (4, 100.0), (5, 200.0)):
        for n_solutes in (100, 300, 1000):
            X, P, cells, L = case(subdivisions, n_solutes, radius)
            g_all = jit(jax.grad(lambda x, p: wall_energy_all_pairs(x, p, 1.0, C, L), argnums=(0, 1)))
            g_cells = jit(jax.grad(lambda x, p: wall_energy_cells(x, p, 1.0, C, cells), argnums=(0, 1)))
            t_all = timed(g_all, X, P, repeat=args.repeat)
            t_cells = timed(g_cells, X, P, repeat=args.repeat)
            slots = 27 * cells.capacity
            per_slot_over_pair = (t_cells / slots) / (t_all / len(X))
            ratios.append(per_slot_over_pair)
            print(f"{len(X):8d} {n_solutes:7d} {radius:6.0f} {cells.capacity:4d} {t_all:10.3f} {t_cells:8.3f} "
                  f"{t_cells / t_all:9.2f} {per_slot_over_pair:14.2f}")
            if args.split:
                energy = lambda x, p: wall_energy_cells(x, p, 1.0, C, cells)  # noqa: E731
                parts = {"energy": jit(energy), "−∇ vertices": jit(jax.grad(energy, argnums=0)),
                         "−∇ solutes": jit(jax.grad(energy, argnums=1))}
                print("    cells: " + ", ".join(f"{k} {timed(f, X, P, repeat=args.repeat):.3f}" for k, f in parts.items()))
    print(f"slot/pair cost: median {np.median(ratios):.2f}, range {min(ratios):.2f}–{max(ratios):.2f}")


if __name__ == "__main__":
    main()
