"""absynth: a differentiable batch simulator for the ABLE constraint-field controller."""

__version__ = "0.1.0"
