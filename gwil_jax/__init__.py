"""gwil_jax: cross-domain imitation learning via Gromov-Wasserstein, end to end in JAX/MJX."""

__version__ = "0.1.0"
