"""Theorem 1 applied to the paper's printed closed-loop matrices A_L0, A_L1 (Section 5).

Transcribed entry by entry from the printed 10 x 10 arrays of system (21),
``x'(t) = A_L0 x(t) + A_L1 x(t - tau)``, with the paper's example data
``alpha = 2.5``, ``beta = 3``, ``tau = 0.2`` s.

Reading notes (entries whose reading is uncertain or odd):

* The printed A_L0 has a stray ``4 -`` in front of its fifth row (the row that carries the
  ``A_L0 =`` label in the typeset array). It is read as a typesetting artefact, not an entry;
  the row is read as ``0 0 0 0 0 1 0 0 0 0`` like the matching row of A_L1.
* A_L1 prints two entries in the unusual forms ``0.18e-1`` (row 6, column 5) and ``-0.44e-1``
  (row 8, column 5); they are read literally as 0.018 and -0.044. In A_L0 the same positions
  print ``2.8e-2`` and ``-4.1e-2``.
* A_L1 repeats the kinematic ones of A_L0 (rows 1, 3, 5, 7, 9: ``x_{2i-1}' = x_{2i}`` appears
  in both matrices), so the undelayed sum A_L0 + A_L1 has ``x_{2i-1}' = 2 x_{2i}``. This is
  printed so and kept, although it is not what a delay only in the measured state would give.
* Columns 1, 3 and 9 are zero in both matrices: the positions of joints 1, 2 and 5 do not feed
  back at all, so s = 0 is a characteristic root (of geometric multiplicity >= 3) for every
  delay. The printed system is therefore at best marginally stable.
* Rows 4, 6 and 8 couple states 4..8 only (columns 4-7 or 5,7,8), which does not look like a
  joint-by-joint PD loop; the entries are kept as printed.

All values are exactly as printed (the paper gives 2-3 significant digits).

Spectrum of the printed system (:mod:`jaxdelay.stability.spectrum`): entries up to 4.2e6 1/s
at tau = 0.2 s, so ``|a tau|`` up to 8.4e5; the fast modes (eigenvalues of A_L0 near -4e6) are
irrelevant to stability: their root chains lie far left or on chains with
``Re s ~ -14 ... -19``. The rightmost roots are ``s ~ 1.8e-6`` (real), three exact zeros (the
zero columns 1, 3, 9) and a near-neutral chain ``s ~ -2e-5 + i (2k+1) pi / tau`` created by row 6
(``a = b = -4.6e4``). These have ``|s tau| <~ 10`` and are resolved from ``N = 20`` on; the
default ``N = 24`` resolves the first ~6 pairs of the chain (``tests/test_spectrum.py``).
"""

from __future__ import annotations

import numpy as np

from jaxdelay.paper.printed import (
    A_L0,
    A_L1,
    PAPER_ALPHA,
    PAPER_BETA,
    PAPER_LAMBDA_MAX,
    PAPER_SIGMA_PI,
    PAPER_T_EST,
    PAPER_TAU,
)
from jaxdelay.stability.theorem1_condition import theorem1

__all__ = ["paper_matrices", "paper_theorem1_check"]


def paper_matrices() -> tuple[np.ndarray, np.ndarray]:
    """Return writable copies of the printed ``(A_L0, A_L1)``, each ``(10, 10)`` float64."""
    return np.array(A_L0), np.array(A_L1)


def paper_theorem1_check() -> dict:
    """Apply Theorem 1 to the printed matrices and put the results beside the printed claims.

    Uses ``alpha = 2.5``, ``beta = 3``, ``tau = 0.2`` s (Section 5). Returns plain Python data:
    for each variant (``"theorem"``: ``A1^T A1``; ``"proof"``: ``A1 A1^T``, eq. 27) the
    eigenvalues of Pi, positive definiteness, ``lambda_max``, ``ln(beta / (alpha (1 + tau)))`` and
    the horizon; the printed sigma(Pi), lambda_max and T_est; and notes on the paper's internal
    inconsistencies.
    """
    out: dict = {
        "inputs": {"alpha": PAPER_ALPHA, "beta": PAPER_BETA, "tau": PAPER_TAU},
        "printed": {
            "sigma_pi": list(PAPER_SIGMA_PI),
            "sigma_pi_sorted": sorted(PAPER_SIGMA_PI),
            "positive_definite": True,
            "lambda_max": PAPER_LAMBDA_MAX,
            "T_est": PAPER_T_EST,
        },
        "computed": {},
    }
    for variant in ("theorem", "proof"):
        r = theorem1(A_L0, A_L1, PAPER_TAU, PAPER_ALPHA, PAPER_BETA, variant=variant)
        out["computed"][variant] = {
            "sigma_pi": [float(x) for x in np.asarray(r.pi_eigenvalues)],
            "positive_definite": bool(r.positive_definite),
            "lambda_max": float(r.lambda_max),
            "log_ratio": float(r.log_ratio),
            "holds_at_zero": bool(r.holds_at_zero),
            "horizon": float(r.horizon),
        }
    lam_t = out["computed"]["theorem"]["lambda_max"]
    lam_p = out["computed"]["proof"]["lambda_max"]
    lo_t = out["computed"]["theorem"]["sigma_pi"][0]
    lo_p = out["computed"]["proof"]["sigma_pi"][0]
    out["notes"] = [
        "The printed sigma(Pi) has maximum 1.24e7 (printed '124e5'; 4.1e6 if that entry is a "
        "typo), yet the text states lambda_max = 4.1e7.",
        "beta/alpha = 1.2 = 1 + tau, so ln(beta/(alpha(1+tau))) = 0 and condition (23) fails "
        "already at t = 0: the horizon is 0, not 3.9e-8 s.",
        f"3.9e-8 * 4.1e7 = {3.9e-8 * 4.1e7:.2f} (close to ln 5 = 1.61); no reading of the printed "
        "alpha, beta, tau gives that log-ratio.",
        f"Pi is indefinite for the printed matrices (theorem variant: eigenvalues from "
        f"{lo_t:.4g} to {lam_t:.4g}; proof variant: {lo_p:.4g} to {lam_p:.4g}), so the "
        "theorem's hypothesis Pi > 0 fails; lambda_max ~ 1.02e11 is set by A1^T A1 "
        "((A_L1)_{10,10}^2 = 1.024e11, (A_L1)_{2,2}^2 = 5.4e10), not 4.1e7.",
        "The horizon is an interval on which ||x||^2 < beta is guaranteed, not a time after "
        "which stability is obtained (the text calls it the latter).",
    ]
    return out
