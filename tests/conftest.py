"""Suite-wide fixtures."""

import jax
import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module. Every CPU executable keeps memory
    mappings of its own; kept for the whole suite they approach the kernel's vm.max_map_count
    (65 530 here), at which XLA's compiler segfaulted at ~87 % of the suite."""
    yield
    jax.clear_caches()
