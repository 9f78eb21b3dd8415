"""Run directories: atomic files, chunk files and their verified loads, the lock,
manifests, config.toml, and the labelled datasets (metrics.nc, traces.nc)."""
