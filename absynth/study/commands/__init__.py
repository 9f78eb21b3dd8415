"""One module per thing a user runs: read the config, start a run directory, run
batches through ``sim.batch``, write (see ``absynth.study``)."""
