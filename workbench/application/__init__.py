"""The application layer: use cases that run several analyses and hand a finished result to the reports.

``reproduce`` (:mod:`workbench.application.reproduce`) runs section 4 of the paper end to end; its
JSON records are :mod:`workbench.application.records`.  It sits above ``reports``, ``tuning`` and
``bench`` and below the CLI and the API (tests/test_layers.py).
"""
