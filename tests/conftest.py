"""Suite-wide fixtures."""

import atexit
import os
import shutil
import tempfile

import jax
import pytest

from sibm.cache import CACHE_ENV, enable_compilation_cache

# One compilation cache for the session, in a fresh folder (also for the `sibm` subprocesses of
# the CLI tests, through the environment): the many tests that build the same programs load them,
# a test never reads or fills the user's cache, and CI starts empty.
os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="sibm-test-jax-cache-")
atexit.register(shutil.rmtree, os.environ[CACHE_ENV], ignore_errors=True)
enable_compilation_cache()


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module. Every CPU executable keeps memory
    mappings of its own; kept for the whole suite they approach the kernel's vm.max_map_count
    (65 530 here), at which XLA's compiler segfaulted at ~87 % of the suite."""
    yield
    jax.clear_caches()
