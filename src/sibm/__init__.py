"""sibm: the stochastic immersed boundary method for osmotic swelling (Wu, Fai, Atzberger, Peskin 2015).

Importing sibm switches JAX to float64 (``jax_enable_x64``): the method's statistics need it.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
