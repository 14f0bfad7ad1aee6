"""gwil_jax: cross-domain imitation learning via Gromov-Wasserstein, end to end in JAX/MJX."""

import envs  # noqa: F401  (first: it chooses MuJoCo's OpenGL backend before mujoco loads)

__version__ = "0.1.0"
