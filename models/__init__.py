"""MJCF models of the plant (ABLE and the human arm template), shipped as package data."""
