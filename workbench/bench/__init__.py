"""``workbench bench``: side-by-side timings of the compiled simulation, its gradient and baselines.

``numpy_reference`` is the independent plain-numpy closed loop (also the tests'
reference), ``measure`` the measurements, ``worker`` the subprocess that
measures time and peak memory of one horizon.
"""
