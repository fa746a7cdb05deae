"""Stability of the linear delay system (21): ``x'(t) = A0 x(t) + A1 x(t - tau)``.

* :func:`theorem1` -- the paper's Theorem 1 (eq. 23), both readings of Pi.
* :func:`rightmost_roots`, :func:`spectral_abscissa` -- exact spectrum (pseudospectral generator
  discretisation + Newton polish), differentiable by the implicit-function theorem; by default
  a certified small-degree solve (:class:`PolishedGenerator`), else the dense one
  (:class:`DenseGenerator`). :func:`continued_roots` -- the same along a delay sweep, by root
  continuation.
* :func:`critical_delay` -- smallest delay at which stability is lost.
* :func:`worst_case_growth`, :func:`fts` -- exact finite-time stability (worst-case growth of
  the solution operator) for initial functions bounded pointwise (:class:`SupNorm`, the paper's
  Definition 3; the fundamental matrix segment by segment, :class:`RadauSteps`) or in the
  Hilbert norm of M2 (:class:`M2`; :class:`RadauSteps` too, or :class:`MethodOfSteps`,
  :class:`Chebyshev`).

Modules are named for what they hold (``theorem1_condition``: Theorem 1; ``exact_fts``: the
exact finite-time growth; ``delay_margin``: the critical delay) so that the functions
``theorem1``, ``fts`` and ``critical_delay`` exported here do not shadow them. The paper's
printed A_L0, A_L1 are :func:`jaxdelay.paper.paper_matrices`.
"""

from jaxdelay.stability.delay_margin import (
    CriticalDelayResult,
    critical_delay,
    critical_delay_info,
    crossing_delays,
    deflate_structural_zeros,
)
from jaxdelay.stability.exact_fts import (
    M2,
    Chebyshev,
    FTSResult,
    MethodOfSteps,
    RadauSteps,
    SupNorm,
    fts,
    fts_hinge,
    growth_on_grid,
    horizon_from_growth,
    layer_lower_bound,
    state_weight,
    worst_case_growth,
)
from jaxdelay.stability.polished_abscissa import PolishedGenerator
from jaxdelay.stability.root_continuation import SweepRoots, continued_roots
from jaxdelay.stability.spectrum import (
    DenseGenerator,
    RootsResult,
    characteristic_matrix,
    generator_eigenvalues,
    generator_matrix,
    one_lapack_thread,
    polish_root,
    rightmost_roots,
    rightmost_roots_info,
    spectral_abscissa,
)
from jaxdelay.stability.theorem1_condition import Theorem1Result, pi_matrix, theorem1

__all__ = [
    "M2",
    "Chebyshev",
    "CriticalDelayResult",
    "DenseGenerator",
    "FTSResult",
    "MethodOfSteps",
    "PolishedGenerator",
    "RadauSteps",
    "RootsResult",
    "SupNorm",
    "SweepRoots",
    "Theorem1Result",
    "characteristic_matrix",
    "continued_roots",
    "critical_delay",
    "critical_delay_info",
    "crossing_delays",
    "deflate_structural_zeros",
    "fts",
    "fts_hinge",
    "generator_eigenvalues",
    "generator_matrix",
    "growth_on_grid",
    "horizon_from_growth",
    "layer_lower_bound",
    "one_lapack_thread",
    "pi_matrix",
    "polish_root",
    "rightmost_roots",
    "rightmost_roots_info",
    "spectral_abscissa",
    "state_weight",
    "theorem1",
    "worst_case_growth",
]
