"""Sensitivities of the metrics and the tuning cost to every gain: the method, the verdicts, the trajectory
sensitivities and their results.

:func:`analyse` is ``workbench sensitivity`` as a function; it returns a :class:`SensitivityResult`.
The modules: ``analysis`` (the compiled gradients and the reported numbers), ``verdict`` (which number is
reported and why), ``method`` (its record), ``results`` (elasticities, rankings), ``trajectory`` (forward-mode
time series), ``gradients``, ``smoothed``, ``linearised`` and ``sweeps`` (the loops and sweeps behind the
estimates), ``use_case`` (:func:`analyse`).  The method and its measurements: docs/sensitivities.md.
"""

from __future__ import annotations

from workbench.sensitivity.use_case import SensitivityResult, analyse

__all__ = ["SensitivityResult", "analyse"]
