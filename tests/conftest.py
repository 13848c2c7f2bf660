"""Test configuration: float64 on, as at the start of every jwet run.

jwet itself never flips ``jax_enable_x64`` at import (it checks it at run start, see
jwet.config); the tests enable it once here, before any array is created.
"""

import jax

jax.config.update("jax_enable_x64", True)
