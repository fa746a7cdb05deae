"""Report section: Table 3 (actuator matrices, eq. 7) recomputed from Table 2."""

from __future__ import annotations

from jaxdelay.document import DIFFERS, Row, Section, Table
from jaxdelay.model.actuator import DCMotors, eq7_a22, eq7_b2, eq7_d2
from jaxdelay.paper.printed import TABLE3
from jaxdelay.paper.typo_search import explain

_PARAMS = ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")

#: eq. (7) entries as functions of one joint's parameters (F = 0, Table 2 gives none).
EQ7 = {
    "a22": lambda p: eq7_a22(**p),
    "b2": lambda p: eq7_b2(**p),
    "d2": lambda p: eq7_d2(**p),
}


def _joint_params(motors: DCMotors, i: int) -> dict:
    return {k: float(getattr(motors, k)[i]) for k in _PARAMS}


def _describe(candidate: dict) -> str:
    parts = []
    for name, c in candidate["changes"].items():
        s = f"{name} = {c['required']:.4g} instead of {c['printed']:.4g} (x{c['factor']:.4g})"
        if c["equals"]:
            s += f", i.e. {c['equals']} written for {name}"
        parts.append(s)
    return "; ".join(parts) + f" reproduces all three (max error {candidate['max_rel_error']:.2%})"


def actuator_section(motors: DCMotors) -> Section:
    """Compare eq. (7) evaluated on Table 2 with Table 3, and search for the typos that explain
    each mismatch (see :mod:`jaxdelay.paper.typo_search`)."""
    n = motors.n
    computed = {"a22": motors.a22(), "b2": motors.b2(), "d2": motors.d2()}
    # Pass 1: eq. (7) as derived. A required change that equals another symbol of the same joint
    # points to a formula typo in the printed table rather than a parameter typo.
    first = [explain(EQ7, _joint_params(motors, i), _printed(i)) for i in range(n)]
    substitution = _common_substitution(first)
    quantities = dict(EQ7)
    findings = [
        "Eq. (7) prints A_i[1,0] = 1; eq. (5) has no theta term, so the derivation gives 0. "
        "The library uses 0 (a 1 would add a unit spring per unit inertia to every motor).",
        "Eq. (7)'s a22 = -(F/(N_v N_m) + C_M C_E / R_R) / J_M follows from eq. (5) when the "
        "back-EMF is C_E times the motor shaft speed N_v theta' (U = R_R I_R + C_E N_v theta'); "
        "the same N_v C_E appears in eq. (19). That electrical equation is the library's.",
    ]
    if substitution is not None:
        wrong, right = substitution
        quantities["d2"] = lambda p, w=wrong, r=right: 1.0 / (p["N_v"] * p["J_M"] * p[r])
        findings.append(
            f"Table 3's d2 is positive and follows 1/(N_v J_M {right}), not eq. (7)'s "
            f"-1/(N_v J_M {wrong}): on every joint that the tables otherwise reproduce, the typo "
            f"search needs {wrong} to equal that joint's {right}. The library keeps eq. (7) "
            f"(d2 = -1/(N_v J_M N_m) is also the reflected inertia N_v N_m J_M of eq. 19)."
        )
    second = [explain(quantities, _joint_params(motors, i), _printed(i)) for i in range(n)]
    notes = {}
    for i, cands in enumerate(second):
        if cands:
            text = " or ".join(_describe(c) for c in cands)
            notes[i] = f"joint {i + 1}: {text}"
            findings.append(f"Table 3, actuator {i + 1}: {text}.")
    if all(not c for c in first):
        findings.append("Every Table 3 entry follows from Table 2 and eq. (7).")

    rows = []
    for i in range(n):
        for key in ("a22", "b2", "d2"):
            note = ""
            printed = TABLE3[key][i]
            value = float(computed[key][i])
            row = Row(f"actuator {i + 1} {key}", printed, value, _UNITS[key])
            if row.status == DIFFERS:
                if key == "d2" and substitution is not None:
                    alt = float(quantities["d2"](_joint_params(motors, i)))
                    note = f"Table 3 uses 1/(N_v J_M {substitution[1]}) = {alt:.4g}"
                    if i in notes:
                        note += "; " + notes[i]
                else:
                    note = notes.get(i, "no change of at most two Table 2 entries explains it")
            row.note = note
            rows.append(row)
    table = Table(
        "Table 2 as transcribed (SI units) with the derived reflected inertia N_v N_m J_M",
        ["actuator", *_PARAMS, "N_v N_m J_M"],
        [
            [
                i + 1,
                *(float(getattr(motors, k)[i]) for k in _PARAMS),
                float(motors.reflected_inertia()[i]),
            ]
            for i in range(n)
        ],
    )
    return Section(
        key="actuators",
        title="Actuators: eq. (7) and Table 3",
        text=(
            "Eq. (7) evaluated on Table 2 (F = 0, L_R = 0) beside Table 3. `computed` is eq. (7) "
            "as the library implements it; when a row differs, `why` names the smallest change of "
            "Table 2 (at most two entries per actuator) that reproduces that actuator's three "
            "printed entries, found by an exhaustive search over elasticities (autodiff) followed "
            "by exact re-evaluation. The library adopts none of these changes."
        ),
        rows=rows,
        tables=[table],
        findings=findings,
    )


_UNITS = {"a22": "1/s", "b2": "rad/(V s^2)", "d2": "rad/(N m s^2)"}


def _printed(i: int) -> dict:
    return {k: TABLE3[k][i] for k in ("a22", "b2", "d2")}


def _common_substitution(candidates_per_joint):
    """A (symbol, other symbol) pair that single-change explanations share on >= 2 joints."""
    seen: dict[tuple[str, str], int] = {}
    for cands in candidates_per_joint:
        for c in cands:
            if len(c["changes"]) == 1:
                ((name, ch),) = c["changes"].items()
                if ch["equals"]:
                    seen[(name, ch["equals"])] = seen.get((name, ch["equals"]), 0) + 1
    best = max(seen.items(), key=lambda kv: kv[1], default=None)
    return best[0] if best and best[1] >= 2 else None
