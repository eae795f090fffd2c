#!/usr/bin/env bash
# The GPU benchmark (benchmarks/bench_gpu.py): on a machine with an NVIDIA GPU where sibm and
# jax[cuda12] are installed (`pip install -e . "jax[cuda12]"`); installs nothing itself.
# Usage: bash benchmarks/gpu.sh [OUT.json] [extra bench_gpu.py options]
set -euo pipefail
out="${1:-gpu_benchmark.json}"
shift || true
here="$(cd "$(dirname "$0")" && pwd)"
python="${PYTHON:-python}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || { echo "gpu.sh: nvidia-smi failed: no NVIDIA GPU here" >&2; exit 1; }
"$python" -c "import jax, sys; d = jax.devices()[0]; print('jax', jax.__version__, d.platform, getattr(d, 'device_kind', d)); sys.exit(d.platform != 'gpu')" \
  || { echo "gpu.sh: jax does not see the GPU (install jax[cuda12])" >&2; exit 1; }
exec "$python" "$here/bench_gpu.py" --out "$out" "$@"
