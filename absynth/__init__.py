"""absynth: a differentiable batch simulator for the ABLE constraint-field controller."""

from pathlib import Path

__version__ = "0.1.0"

# The checkout the package runs from (an editable install): experiments/, benchmarks/.
CHECKOUT = Path(__file__).resolve().parents[1]
