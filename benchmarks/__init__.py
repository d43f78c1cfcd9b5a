"""The benchmarks (``workbench bench`` from a checkout, or ``python -m benchmarks``): timings of the compiled
simulation, its gradient and baselines side by side.

``runner`` runs them all and formats the table, ``measure`` holds the measurements, ``worker`` the subprocess
that measures time and peak memory of one horizon; the numpy baseline is the tests' ``tests/reference_numpy.py``.
Not installed with the package.
"""
