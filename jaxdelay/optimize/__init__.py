"""Gradient-based minimisation of positive parameters (adam over logs, optax)."""

from jaxdelay.optimize.adam import (
    OptimizeResult,
    ScanResult,
    checkpoint_info,
    minimize,
    minimize_scan,
)

__all__ = ["OptimizeResult", "ScanResult", "checkpoint_info", "minimize", "minimize_scan"]
