"""The use cases: one function per command, each returning a typed result whose ``to_json()`` is its ``--json``.

:func:`~workbench.application.simulate.simulate` (:class:`~workbench.application.simulate.SimulationResult`),
:func:`~workbench.application.compare.compare` (:class:`~workbench.application.compare.ComparisonResult`),
:func:`~workbench.application.montecarlo.montecarlo` (:class:`~workbench.application.montecarlo.MonteCarloResult`),
:func:`~workbench.application.tune.tune` (:class:`~workbench.application.tune_result.TuneResult`; its report
folder: :func:`~workbench.application.tune_report.write_report`).  They sit above ``analysis``, ``tuning``,
``reports`` and ``paper`` and below the CLI and the API (tests/test_layers.py).
"""
