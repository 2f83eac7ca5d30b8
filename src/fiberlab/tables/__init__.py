"""Building the models' tables with the simulator: the layer above the models that may simulate.

A model reads its table (``fiberlab.models.fiberlab2026``); this package measures one. The tables a
process needs are built on first use through :mod:`fiberlab.models.table_store` (its one cache, in
memory and, opt-in, on disk), which the package root connects to the builders here.
"""
