"""reachsafe runs JAX in 64-bit mode: a safe/unsafe threshold decision must not depend on float32 rounding, and
a float64 Python simulator must see the same numbers as the vectorised path. Imported first by the package."""

import jax

jax.config.update("jax_enable_x64", True)
