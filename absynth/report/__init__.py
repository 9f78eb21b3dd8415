"""Reports of finished run directories: figures (matplotlib, headless) and a static page.

Reads run directories only. ``style`` holds what every figure shares; one module per
kind of figure: ``sweep_figures`` (metrics.nc), ``paper_figures`` (the seed's, from
traces.nc and learning.nc), ``tune_figures``, ``sensitivity_figures``; ``filmstrip``
renders a reach; ``page`` writes index.html.
"""

import matplotlib

matplotlib.use("Agg")  # headless; before any pyplot import below this package
