"""jaxpre: expert-demonstration pretraining for actor-critic RL in JAX."""

__version__ = "0.1.0"
