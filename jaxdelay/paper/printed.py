"""Numbers the paper prints as results (Tables 3 and 4), transcribed exactly as printed.

The paper's inputs (Tables 1 and 2) live with the model preset, :mod:`jaxdelay.model.presets`.
"""

#: Table 3: diagonal elements a22, b2, d2 of the actuator matrices (7), per actuator.
TABLE3 = {
    "a22": (-7.825e05, -7.825e05, -6.593e04, -2.901e05, -4.167e07),
    "b2": (7.822e05, 7.822e05, 6.588e04, 7.371e05, 6.614e06),
    "d2": (1.610e-02, 1.610e-02, 1.009e-01, 1.612e-02, 2.646e01),
}

#: Table 4: gains Kp, Kv per joint (units not stated in the paper).
TABLE4 = {
    "Kp": (1.306e-02, 1.306e-02, 3.690e-01, 6.999e-03, 1.839e00),
    "Kv": (1.164e03, 1.164e03, 7.461e03, 2.143e02, 2.488e03),
}
