"""Gain design over the delayed closed loop: objectives, problems, learning, sweeps."""

from jaxdelay.design.pd import (
    FTS_BANDWIDTH,
    LOSS_TERMS,
    PARAMETRIZATIONS,
    PDDesign,
    formula_gains,
    from_design_variables,
    gain_arrays,
    learn_pd_gains,
    pd_design,
    to_design_variables,
    with_max_delay,
)
