"""The paper's Tables 1-4, read again from the printed text for the tests.

Kept apart from ``jaxdelay.paper.printed`` on purpose: a test that compares the library with
these numbers checks the library's transcription too.
"""

TABLE1_MASSES = [0.2, 0.2, 0.5, 0.1, 0.01]  # kg, links 1-5
#: the joint types of Fig. 1 (P-P-R-P-R); a prismatic joint's H_ii is the mass it carries
JOINT_TYPES = "PPRPR"
TABLE2 = {  # per actuator 1-5, SI units as printed
    "R_R": [8.40, 8.40, 84.30, 2.10, 16.0],
    "J_M": [6.50e-06, 6.50e-06, 5.40e-07, 6.50e-06, 9.00e-09],
    "N_v": [473.0, 473.0, 247.0, 994.0, 2100.0],
    "C_M": [2.02e04, 2.02e04, 74200.0, 9800.0, 2000.0],
    "C_E": [2.12e-03, 2.12e-03, 4.04e-04, 4.04e-04, 3.00e-03],
    "N_m": [115.0, 115.0, 111.0, 111.0, 870.0],
}
TABLE3 = {
    "a22": [-7.825e05, -7.825e05, -6.593e04, -2.901e05, -4.167e07],
    "b2": [7.822e05, 7.822e05, 6.588e04, 7.371e05, 6.614e06],
    "d2": [1.610e-02, 1.610e-02, 1.009e-01, 1.612e-02, 2.646e01],
}
TABLE4 = {
    "Kp": [1.306e-02, 1.306e-02, 3.690e-01, 6.999e-03, 1.839e00],
    "Kv": [1.164e03, 1.164e03, 7.461e03, 2.143e02, 2.488e03],
}


def motor(i: int) -> tuple[float, ...]:
    """(R_R, J_M, N_v, C_M, C_E, N_m) of actuator i (0-based)."""
    return tuple(TABLE2[k][i] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m"))


def prismatic_H_ii(i: int) -> float:
    """H_ii of prismatic joint i (0-based): the mass of every link it moves, sum_{k >= i} m_k."""
    assert JOINT_TYPES[i] == "P"
    return sum(TABLE1_MASSES[i:])


def pi_block_top(a0: float, a1: float) -> float:
    """Top eigenvalue of Pi (theorem variant, A1^T A1) for the decoupled blocks
    A0 = [[0, 1], [0, a0]], A1 = [[0, 1], [0, a1]]: Pi = [[1, 1], [1, r]], r = 2 a0 + 2 + a1^2."""
    import math

    r = 2 * a0 + 1 + a1 * a1 + 1
    return 0.5 * (1 + r) + math.hypot(0.5 * (r - 1), 1.0)
