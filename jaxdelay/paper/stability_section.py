"""Report section: Theorem 1 and exact stability of the paper's printed A_L0, A_L1 (Section 5)."""

from __future__ import annotations

import numpy as np

from jaxdelay.document import Row, Section, Table
from jaxdelay.paper.printed_matrices import paper_matrices, paper_theorem1_check
from jaxdelay.stability import critical_delay_info, rightmost_roots_info


def printed_matrices_section(tau: float = 0.2, k: int = 8) -> Section:
    """Theorem 1 (both readings of Pi) and the rightmost characteristic roots of eq. (21) with the
    matrices as printed; the closed loop rebuilt from the model is analysed by later sections."""
    check = paper_theorem1_check()
    printed, theorem, proof = (
        check["printed"],
        check["computed"]["theorem"],
        check["computed"]["proof"],
    )
    A0, A1 = paper_matrices()
    roots = rightmost_roots_info(A0, A1, tau, k=k)
    crit = critical_delay_info(A0, A1)
    r = np.asarray(roots.roots)
    ok = np.asarray(roots.converged)
    rows = [
        Row(
            "lambda_max(Pi), Pi with A1^T A1 (theorem)",
            printed["lambda_max"],
            theorem["lambda_max"],
            note="Pi's largest eigenvalue is (A_L1)_{10,10}^2 ~ 1.02e11",
        ),
        Row(
            "lambda_max(Pi), Pi with A1 A1^T (proof, eq. 27)",
            printed["lambda_max"],
            proof["lambda_max"],
        ),
        Row(
            "T_est: horizon of condition (23) [s]",
            printed["T_est"],
            theorem["horizon"],
            note="beta/alpha = 3/2.5 = 1 + tau, so (23) fails at t = 0",
        ),
        Row("spectral abscissa at tau = 0.2 s", None, float(np.max(r[ok].real)), "1/s"),
        Row("critical delay", None, float(crit.tau), "s", note=str(crit.status)),
    ]
    sig_t = sorted(theorem["sigma_pi"])
    sig_p = sorted(proof["sigma_pi"])
    sig_printed = printed["sigma_pi_sorted"]
    tables = [
        Table(
            "sigma(Pi), sorted: printed and computed from the printed A_L0, A_L1",
            ["#", "printed", "theorem (A1^T A1)", "proof (A1 A1^T)"],
            [
                [i + 1, float(a), float(b), float(c)]
                for i, (a, b, c) in enumerate(zip(sig_printed, sig_t, sig_p))
            ],
        ),
        Table(
            f"Rightmost characteristic roots of eq. (21) at tau = {tau} s (Newton-polished)",
            ["#", "Re s [1/s]", "Im s [rad/s]", "converged"],
            [[i + 1, float(s.real), float(s.imag), bool(c)] for i, (s, c) in enumerate(zip(r, ok))],
        ),
    ]
    findings = list(check["notes"]) + [
        f"Pi is positive definite: printed yes; computed {theorem['positive_definite']} (theorem) "
        f"and {proof['positive_definite']} (proof).",
        _verdict(float(np.max(r[ok].real)), tau),
    ]
    return Section(
        key="printed_stability",
        title="Stability of the printed A_L0, A_L1 (Theorem 1, Section 5)",
        text=(
            "The paper's A_L0 and A_L1 transcribed as printed (`jaxdelay.paper.paper_matrices`"
            "), alpha = 2.5, beta = 3, tau = 0.2 s. Exact stability from the characteristic "
            "equation det(sI - A0 - A1 e^{-s tau}) = 0 (pseudospectral discretisation, Newton "
            "polish)."
        ),
        rows=rows,
        tables=tables,
        findings=findings,
    )


def _verdict(abscissa: float, tau: float) -> str:
    word = "unstable" if abscissa > 0 else "asymptotically stable"
    return (
        f"With the printed matrices eq. (21) is {word} at tau = {tau} s: spectral abscissa "
        f"{abscissa:.4g} 1/s. A root this close to 0 hangs on the last printed digits, "
        "so the printed matrices cannot establish the stability the paper claims; the closed loop "
        "rebuilt from the model is the one to analyse."
    )
