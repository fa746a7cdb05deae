"""Every number the paper prints, transcribed exactly as printed, in one place.

Inputs: Tables 1 and 2 (the robot, read as :mod:`jaxdelay.paper.robot` states) and the initial
configuration of Fig. 5. Results: Tables 3 and 4, and the closed-loop matrices A_L0, A_L1 of
Section 5 with the example data alpha, beta, tau and the Theorem 1 claims (reading notes in
:mod:`jaxdelay.paper.printed_matrices`).
"""

import numpy as np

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


#: Table 1 as printed.
TABLE1 = {
    "m": (0.2, 0.2, 0.5, 0.1, 0.01),
    "rho_ii": ((-0.2, 0, 0), (0, 0.18, 0), (0, 0, -0.17), (0, 0, -0.165), (0, 0, -0.2)),
    "rho_i": ((0.1, 0, 0), (0, -0.09, 0), (0, 0, 0.1), (0, 0, 0.1), (0, 0, 0.1)),
    "e": ((1, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1), (0, 0, 1)),
}

#: Table 2 as printed (SI; the counter-EMF row is labelled C_e, the torque constant C_m).
TABLE2 = {
    "R_R": (8.40, 8.40, 84.30, 2.10, 16.0),
    "J_M": (6.50e-06, 6.50e-06, 5.40e-07, 6.50e-06, 9.00e-09),
    "N_v": (473.0, 473.0, 247.0, 994.0, 2100.0),
    "C_M": (2.02e04, 2.02e04, 74200.0, 9800.0, 2000.0),
    "C_E": (2.12e-03, 2.12e-03, 4.04e-04, 4.04e-04, 3.00e-03),
    "N_m": (115.0, 115.0, 111.0, 111.0, 870.0),
}

PAPER_JOINT_TYPES = ("P", "P", "R", "P", "R")

#: Initial configuration of Fig. 5, q0 = (0, -17 mm, 0, 1 mm, 0), in m / rad.
PAPER_Q0 = (0.0, -0.017, 0.0, 0.001, 0.0)

#: Section 5: the example data of Theorem 1 and its printed results.
PAPER_ALPHA = 2.5
PAPER_BETA = 3.0
PAPER_TAU = 0.2
#: sigma(Pi) as printed (the entry "124e5" is printed so; it reads 1.24e7).
PAPER_SIGMA_PI = (8.3, 2.8e5, 7.2e5, 1.2, 6.4e5, 1245.0, 1245.0, 124e5, 4234.0, 4.1e6)
PAPER_LAMBDA_MAX = 4.1e7
PAPER_T_EST = 3.9e-8

# fmt: off
A_L0 = np.array(
    [
        [0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, -3.9e6, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 1, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, -3.9e6, 8.42, -26.92, -1.5e-4, 0, 0, 0],
        [0, 0, 0, 0, 0, 1, 0, 0, 0, 0],
        [0, 0, 0, -3.27e3, 2.8e-2, -4.6e4, -0.24, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 1, 0, 0],
        [0, 0, 0, 0, -4.1e-2, 0, 4.4e-3, -2.9e5, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 1],
        [0, 0, 0, 0, 0, 0, 0, 0, 0, -4.2e6],
    ],
    dtype=np.float64,
)

A_L1 = np.array(
    [
        [0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, -2.33e5, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 1, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, -2.3e3, 8.42, -4.28, -1.5e-3, 0, 0, 0],
        [0, 0, 0, 0, 0, 1, 0, 0, 0, 0],
        [0, 0, 0, -3.3e4, 0.18e-1, -4.6e4, -0.32, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 1, 0, 0],
        [0, 0, 0, 0, -0.44e-1, 0, 2.4e-2, -2.3e4, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 1],
        [0, 0, 0, 0, 0, 0, 0, 0, 0, -3.2e5],
    ],
    dtype=np.float64,
)
# fmt: on
A_L0.setflags(write=False)
A_L1.setflags(write=False)
