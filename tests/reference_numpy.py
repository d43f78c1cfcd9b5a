"""The independent plain-numpy reference of the NTSM-DSC closed loop, for the tests.

The implementation lives in ``workbench/bench/numpy_reference.py`` (so that
``workbench bench`` can time it); it imports nothing from the rest of
``workbench``.  This module re-exports its public names, one by one.
"""

from workbench.bench.numpy_reference import (
    ALT_CTRL,
    ANG,
    ATT_CTRL,
    N_PLANT,
    N_STATE,
    PLANT,
    POS,
    RATE,
    VEL,
    ChannelGains,
    ChannelOutput,
    Disturbance,
    FloatArray,
    G,
    Reference,
    adaptive_rhs,
    altitude_channel,
    attitude_channel,
    closed_loop_rhs,
    controls,
    eso_rhs,
    f2_closed_form,
    filter_rhs,
    ntsm_dsc_channel,
    ntsm_dsc_law,
    pad_state,
    plant_rhs,
    rk4_loop,
    sig,
    simulate_reference,
)

__all__ = [
    "FloatArray", "Reference", "Disturbance",
    "N_PLANT", "N_STATE", "PLANT", "POS", "VEL", "ANG", "RATE", "ALT_CTRL", "ATT_CTRL",
    "sig", "G", "f2_closed_form", "ChannelGains", "eso_rhs", "filter_rhs", "adaptive_rhs", "ntsm_dsc_law",
    "ChannelOutput", "ntsm_dsc_channel", "plant_rhs", "altitude_channel", "attitude_channel",
    "pad_state", "controls", "closed_loop_rhs", "simulate_reference", "rk4_loop",
]
