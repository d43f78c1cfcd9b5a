"""What is specific to Niu et al. 2021: its printed numbers, the derivation checks, the reproduction and its report.

The generic core (model, control, loop, simulation, study, analysis, sensitivity, reports, tuning) does not import it.
"""
