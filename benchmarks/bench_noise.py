"""The noise of one step in pieces: random bits from each of JAX's PRNG implementations, and the
Box–Muller transform of :func:`sibm.grid.complex_normal` in float64 with the tabulated phase (as
used) and a plain float32 transform (a former lead, now slower), for the step's 4 N²(N/2 + 1) complex values; and NumPy's normals for the same
count before and right after the JAX work (why benchmarks/bench_floor.py times its floors first).

Run: ``python benchmarks/bench_noise.py`` (``--N 64 --repeat 15``). Median of ``--repeat`` calls
after a warm-up call, ms.
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import sibm  # noqa: F401  (float64)
from sibm.bench import timed
from sibm.cache import jit
from sibm.grid import complex_normal


def complex_normal_float32(key, shape):
    """:func:`sibm.grid.complex_normal` with the transform in float32 (for timing only)."""
    bits = jax.random.bits(key, shape, dtype=jnp.uint64)
    u = ((bits >> 32).astype(jnp.float32) + 0.5) * np.float32(2.0**-32)
    phase = (bits & 0xFFFFFFFF).astype(jnp.float32) * np.float32(2.0 * np.pi * 2.0**-32)
    radius = jnp.sqrt(-jnp.log(u))
    return jax.lax.complex(radius * jnp.cos(phase), radius * jnp.sin(phase)).astype(jnp.complex128)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--N", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    N = args.N
    shape = (2, 2, N, N, N // 2 + 1)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {np.prod(shape):.3g} complex values (N = {N}); ms")
    generator = np.random.Generator(np.random.SFC64(0))
    numpy_normals = lambda: timed(lambda: generator.standard_normal(2 * np.prod(shape)), repeat=args.repeat)  # noqa: E731
    print(f"NumPy SFC64, {2 * np.prod(shape):.3g} normals, before any JAX work: {numpy_normals():.2f}")
    for impl in ("threefry2x32", "rbg", "unsafe_rbg"):
        key = jax.random.key(0, impl=impl)
        bits = timed(jit(lambda k: jax.random.bits(k, shape, dtype=jnp.uint64)), key, repeat=args.repeat)
        f64 = timed(jit(lambda k: complex_normal(k, shape)), key, repeat=args.repeat)
        f32 = timed(jit(lambda k: complex_normal_float32(k, shape)), key, repeat=args.repeat)
        print(f"{impl:13s} bits {bits:6.2f}   complex_normal float64 {f64:6.2f}   float32 transform {f32:6.2f}")
    print(f"NumPy SFC64, the same normals, right after the JAX work: {numpy_normals():.2f} (XLA's worker threads "
          "may still be spinning)")


if __name__ == "__main__":
    main()
