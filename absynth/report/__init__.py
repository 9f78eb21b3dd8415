"""Figures and the static page of a run directory; reads its files, recomputes nothing."""
