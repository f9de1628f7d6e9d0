"""The stress suite: safety-critical scenarios with a guided diffusion adversary."""
