"""The reproduction report's content: rebuild the paper's model from its tables, number by number.

:data:`SECTIONS` are built in order by :func:`jaxdelay.app.reproduce.build_report`, which
renders and writes them.
"""

from __future__ import annotations

from jaxdelay.paper.actuator_section import actuator_section
from jaxdelay.paper.gains_section import gains_section
from jaxdelay.paper.model_section import model_section
from jaxdelay.paper.model_stability_section import model_stability_section
from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.simulation_section import simulation_section
from jaxdelay.paper.stability_section import printed_matrices_section

#: name -> builder(plant) of one report section, in report order.
SECTIONS = {
    "model": lambda plant: model_section(plant, PAPER_Q0),
    "actuators": lambda plant: actuator_section(plant.motors),
    "gains": lambda plant: gains_section(plant, PAPER_Q0),
    "printed_stability": lambda plant: printed_matrices_section(),
    "simulation": lambda plant: simulation_section(plant, PAPER_Q0),
    "model_stability": lambda plant: model_stability_section(plant, PAPER_Q0),
}

PREAMBLE = (
    "Reproduction of Buzurovic et al., *Stability of the Robotic System with Time Delay in Open "
    "Kinematic Chain Configuration*, from its printed tables. Every number below is computed by "
    "jaxdelay from Tables 1-2 and the paper's equations; printed values are transcribed from the "
    "paper. A row *differs* when |computed/printed - 1| > 0.5 % (printed values carry 3-4 "
    "digits); the *why* column says what would explain it. No computed value is adjusted to "
    "match a printed one."
)
