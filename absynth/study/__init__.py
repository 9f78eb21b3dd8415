"""What a researcher asks for: configs and their schema, targets, the grid, sweeps,
gain tuning and its optimiser, coupling identification, the seed's protocol and claims.

Runs every batch through ``absynth.sim.batch``; writes run directories through
``absynth.store``.
"""
