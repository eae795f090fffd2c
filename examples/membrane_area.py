"""The exact equilibrium area of a thermal triangulated membrane, ⟨σA⟩ = (3/2)(N_v − 1) k_BT.

A 42-vertex icosphere (R₀ = 35 nm) in the fluctuating fluid (N = 16, L = 125 nm, Table 2 fluid),
isotropic slip γ = 1e6, with tension σ (2.5) chosen so that (3/2)(N_v − 1)k_BT/σ is the area of a
35 nm sphere, and optional bending and shear (both scale invariant, so the exact value does not
change: docs/theory.md). The area is recorded every 10 steps and the first fifth of the run is
dropped. With tension only the scheme reproduces the exact value at Δt = 1 ns; with stiff bending
and shear the explicit step overshoots, by an amount that shrinks with Δt.

Run: ``python examples/membrane_area.py`` (tension only, Δt = 1 ns, 20 000 steps), or e.g.
``python examples/membrane_area.py --kappa-b 5e6 --kappa-s 1e5 --dt 0.25 --steps 40000``, or with
the averaged slip noise, which removes the overshoot at Δt = 1 ns:
``python examples/membrane_area.py --kappa-b 5e6 --kappa-s 1e5 --slip-noise averaged``; ``--slip normal``
for normal slip, ``--scheme multirate [--fluid-solve true]`` for the multirate step (docs/multirate.md).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from sibm import terms
from sibm.energy import ImmersedSystem, Term
from sibm.grid import Grid
from sibm.integrator import Fluid, make_stepper, simulate
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere, total_area
from sibm.statistics import mean_stderr
from sibm.theory import membrane_mean_area
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def mean_area(kappa_b=0.0, kappa_s=0.0, dt=1.0, steps=20_000, seed=0, radius=35.0, gamma=1e6, scheme="explicit",
              slip="isotropic", **options):
    """(estimate of ⟨σA⟩/k_BT, the exact (3/2)(N_v − 1)); ``options`` go to the scheme."""
    grid = Grid(16, 125.0)
    V, mesh = icosphere(1)
    n = len(V)
    sigma = 1.5 * (n - 1) * KT / (4 * np.pi * radius**2)
    X = grid.L / 2 + radius * V
    reference = reference_geometry(jnp.asarray(X), mesh)
    energy = (Term("bending", terms.bending, {"mesh": mesh, "kappa_b": kappa_b}),
              Term("tension", terms.tension, {"mesh": mesh, "sigma": sigma}),
              Term("shear", terms.shear, {"mesh": mesh, "kappa_s": kappa_s, "reference": reference}))
    # a term with a zero modulus adds nothing to the energy or the forces: left out (as sibm.terms does)
    energy = tuple(term for term, modulus in zip(energy, (kappa_b, sigma, kappa_s)) if modulus != 0)
    system = ImmersedSystem(n, 0, terms=energy, mobility=jnp.full(n, 1 / gamma), mesh=mesh, slip=slip)
    if scheme in ("implicit", "multirate"):  # X for the automatic slip substeps, unless they are given
        options.setdefault("X", X)
    stepper = make_stepper(Fluid(grid, DENSITY, VISCOSITY, KT, grid.h), system, dt, scheme, **options)
    _, areas, _ = simulate(stepper, stepper.init(jnp.asarray(X)), jax.random.key(seed), steps // 10, 10,
                           lambda st, s: total_area(s.X, mesh))
    areas = np.asarray(areas)
    if not np.all(np.isfinite(areas)):
        raise FloatingPointError("the membrane area became non-finite")
    return mean_stderr(sigma * areas[len(areas) // 5:] / KT), float(sigma * membrane_mean_area(n, KT, sigma) / KT)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kappa-b", type=float, default=0.0, help="bending modulus, amu nm² ns⁻² (default 0)")
    parser.add_argument("--kappa-s", type=float, default=0.0, help="shear modulus, amu ns⁻² (default 0)")
    parser.add_argument("--dt", type=float, default=1.0, help="time step, ns (default 1)")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scheme", choices=("explicit", "multirate", "implicit"), default="explicit",
                        help="time.scheme (default explicit; docs/multirate.md, docs/implicit.md)")
    parser.add_argument("--slip-noise", choices=("independent", "averaged"), default="independent",
                        help="explicit: time.slip_noise (default independent, the paper's; docs/stability.md)")
    parser.add_argument("--slip-substeps", type=int, help="implicit, multirate: slip substeps (default automatic)")
    parser.add_argument("--slip", choices=("isotropic", "normal"), default="isotropic",
                        help="membrane.slip (default isotropic)")
    parser.add_argument("--fluid-solve", choices=("true", "false"),
                        help="multirate: multirate.fluid_solve (default: true for normal slip)")
    parser.add_argument("--divergence-correction", action="store_true",
                        help="implicit: add k_BT δt ∇·M_eff to each slip substep (docs/implicit.md)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if args.scheme != "explicit" and args.slip_noise != "independent":
        parser.error("--slip-noise averaged is for --scheme explicit")
    if args.divergence_correction and args.scheme != "implicit":
        parser.error("--divergence-correction is for --scheme implicit")
    options = {"slip_noise": args.slip_noise} if args.scheme == "explicit" else {}
    if args.scheme == "implicit":
        options = dict(divergence_correction=args.divergence_correction)
    if args.fluid_solve is not None:
        if args.scheme != "multirate":
            parser.error("--fluid-solve is for --scheme multirate")
        options["fluid_solve"] = args.fluid_solve == "true"
    if args.scheme != "explicit" and args.slip_substeps is not None:
        options["slip_substeps"] = args.slip_substeps
    est, exact = mean_area(args.kappa_b, args.kappa_s, args.dt, args.steps, args.seed, scheme=args.scheme,
                           slip=args.slip, **options)
    print(f"<sigma A>/kT = {est.mean:.2f} ± {est.stderr:.2f} (tau_int = {est.tau_int:.1f} records) against the exact "
          f"{exact:.1f} ({(est.mean - exact) / est.stderr:+.1f} standard errors); {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
