"""The GPU benchmark: the full vesicle step (2562 vertices, 100 solutes, membrane confinement) and
its parts at N = 64, 128, 256, and the throughput of batched replicas, written to one JSON file.

Run on a machine with an NVIDIA GPU and ``jax[cuda12]`` installed beside sibm:
``bash benchmarks/gpu.sh`` (or ``python benchmarks/bench_gpu.py --out gpu.json``; ``--sizes``,
``--replicas``, ``--repeat``). It also runs on CPU (slowly) to check the script itself. Targets
for an H100-class card (issue 14): ≥ 5000 steps/s at N = 64, ≥ 500 at N = 128.
"""

import argparse
import json
import platform
import time

import jax

import sibm  # noqa: F401  (float64)
from sibm.bench import replica_throughput, system_times, vesicle, vesicle_config


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--replicas", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--replica-N", type=int, default=64, help="grid of the replica throughput")
    parser.add_argument("--subdivisions", type=int, default=4, help="icosphere level (4: 2562 vertices)")
    parser.add_argument("--steps", type=int, default=50, help="steps per timed block")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", default="gpu_benchmark.json")
    args = parser.parse_args()
    device = jax.devices()[0]
    result = {"date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "jax": jax.__version__, "platform": device.platform,
              "device": getattr(device, "device_kind", str(device)), "host": platform.node(),
              "vertices": 10 * 4**args.subdivisions + 2, "solutes": 100, "steps_per_block": args.steps,
              "step_ms": {}, "steps_per_second": {}, "replicas": {}}
    print(f"jax {jax.__version__} on {device.platform} ({result['device']})", flush=True)
    for N in args.sizes:
        parts = system_times(vesicle(N, args.subdivisions, 100), args.repeat, args.steps)
        result["step_ms"][N] = parts
        result["steps_per_second"][N] = 1e3 / parts["step (total)"]
        print(f"N = {N}: {parts['step (total)']:.3f} ms per step, {1e3 / parts['step (total)']:.0f} steps/s; "
              + ", ".join(f"{k} {v:.3f}" for k, v in parts.items() if k != "step (total)"), flush=True)
    config = vesicle_config(args.replica_N, args.subdivisions, 100)
    for k in args.replicas:
        rate = replica_throughput(config, k, args.steps, args.repeat)
        result["replicas"][k] = rate
        print(f"N = {args.replica_N}, K = {k}: {rate:.0f} steps × replicas / s", flush=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
