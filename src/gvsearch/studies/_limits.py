"""Sweep limits, in a module of their own so the command line's option defaults can
show them without importing the sweep machinery."""

#: Default largest sweep :func:`~gvsearch.studies.load_sweep` builds; ``max_runs`` raises it.
MAX_RUNS = 100_000
