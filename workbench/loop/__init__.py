"""The closed loop: a controller and a scenario sealed into one ODE (above :mod:`workbench.control`).

:mod:`workbench.loop.closed_loop` is the loop (``ClosedLoop``, ``Scenario``);
:mod:`workbench.loop.hybrid` the loop under flight conditions (``FlightModel``).
"""
