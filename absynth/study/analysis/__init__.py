"""Functions of finished data, no files and no compiled programs: claims, statistics,
identification, reachability, variability, after-effects (see ``absynth.study``)."""
