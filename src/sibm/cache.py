"""How sibm's programs are compiled: JAX's persistent compilation cache, and the XLA options of
the programs that step (:func:`jit`).

A run's step, its observers and the eigenvalue solves of its build take tens of seconds to compile
on a 2-core CPU, and every new process compiled them again. With the cache on disk, a resume, a
rerun, the next point of a sweep or the next test that builds the same program loads it instead (a
42-vertex multirate vesicle: `sibm resume` 16.8 s → 7.2 s, a rerun 28.8 s → 9.8 s;
docs/performance.md). The cache is keyed by the program, the compiler options and the JAX version,
so a hit is the program that would be compiled.

``SIBM_COMPILATION_CACHE`` chooses the folder (default ``$XDG_CACHE_HOME/sibm/jax``, else
``~/.cache/sibm/jax``) or turns the cache off (``off``); a JAX cache configured otherwise
(``JAX_COMPILATION_CACHE_DIR``) is left as it is.
"""

import functools
import os
import sys
from pathlib import Path
from typing import Optional

import jax

CACHE_ENV = "SIBM_COMPILATION_CACHE"
MAX_BYTES = 1024**3
"""Size of the cache folder above which the least recently used programs are deleted."""
MIN_COMPILE_SECONDS = 0.1
"""Programs that compile faster than this are not stored; JAX's default 1 s leaves out the many
small programs of a build (a warm 42-vertex `sibm run`: 13.4 s at 1 s, 9.8 s at 0.1 s)."""
_MIN_COMPILE_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
_OFF = ("off", "0", "false", "no", "")


def cache_folder() -> Optional[Path]:
    """The folder ``SIBM_COMPILATION_CACHE`` names, the default folder when it is unset, or None
    when it is ``off``."""
    setting = os.environ.get(CACHE_ENV)
    if setting is not None:
        return None if setting.strip().lower() in _OFF else Path(setting).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sibm" / "jax"


def enable_compilation_cache(folder: Optional[Path] = None, min_compile_seconds: float = MIN_COMPILE_SECONDS
                             ) -> Optional[Path]:
    """Turn on JAX's persistent compilation cache in ``folder`` (default :func:`cache_folder`)
    unless one is configured already; returns the folder in use, or None when the cache is off.
    Programs compiled faster than ``min_compile_seconds`` are not stored, unless JAX's
    ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` says otherwise. A folder that cannot be created is
    reported in one line and the run compiles without it."""
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    folder = cache_folder() if folder is None else Path(folder)
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f"sibm: compilation cache {str(folder)!r} cannot be created ({error.strerror or error}); "
              f"compiling without it (set {CACHE_ENV} to another folder, or to off)", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if _MIN_COMPILE_ENV not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return folder


OPTIONS_ENV = "SIBM_COMPILER_OPTIONS"
CPU_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}
"""XLA options of sibm's stepping programs on the CPU: no YNNPACK fusions. XLA offloads some
reductions to YNNPACK and then cannot fuse them with their neighbours; the membrane forces are
mostly small reductions over rows of 3. Measured on this project's 2-core machine (jaxlib
0.10.2, docs/performance.md): the 2562-vertex multirate step about 25 % faster with
Metropolis-adjusted normal slip and 5–13 % with isotropic slip. Only the order of floating-point
sums can change."""


@functools.cache
def compiler_options() -> dict:
    """:data:`CPU_COMPILER_OPTIONS` where the default backend is the CPU and this XLA accepts them
    (a probe compiles a one-line program with them), else none; none when ``SIBM_COMPILER_OPTIONS``
    is ``off``. Called at the first compilation, so that importing sibm starts no backend."""
    setting = os.environ.get(OPTIONS_ENV)
    if (setting is not None and setting.strip().lower() in _OFF) or jax.default_backend() != "cpu":
        return {}
    try:  # lowered and compiled, not called: the probe stages nothing into a trace it may be asked from
        jax.jit(lambda x: x + 1.0, compiler_options=CPU_COMPILER_OPTIONS).lower(0.0).compile()
    except (TypeError, ValueError, RuntimeError):  # a JAX without compiler_options; an XLA without the option
        return {}
    return dict(CPU_COMPILER_OPTIONS)


class jit:
    """``jax.jit(fun, **kwargs)`` with :func:`compiler_options`, made at the first call (or the
    first use of an attribute of the jitted function, such as ``lower`` or ``_cache_size``). For
    the programs that step: a run's blocks, the benchmarks' timed steps. Called inside another
    trace (compiler options belong to a top-level program only), ``fun`` is traced inline. A
    ``compiler_options`` argument adds to (and overrides) :func:`compiler_options`. It wraps
    functions, not methods (it has no ``__get__``)."""

    def __init__(self, fun, **kwargs):
        functools.update_wrapper(self, fun)
        self._fun, self._kwargs, self._jitted = fun, kwargs, None

    def _program(self):
        if self._jitted is None:
            kwargs = dict(self._kwargs)
            options = {**compiler_options(), **(kwargs.pop("compiler_options", None) or {})}
            # passed only when there are some: an older JAX has no such argument
            self._jitted = jax.jit(self._fun, **({"compiler_options": options} if options else {}), **kwargs)
        return self._jitted

    def __call__(self, *args, **kwargs):
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves((args, kwargs))):
            return self._fun(*args, **kwargs)
        return self._program()(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_fun", "_kwargs", "_jitted"):
            raise AttributeError(name)
        return getattr(self._program(), name)
