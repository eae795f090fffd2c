"""JAX's persistent compilation cache for sibm's programs.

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
