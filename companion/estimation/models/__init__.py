"""Measurement models, one module each: ``h(x)``, its Jacobian ``H(x)``, the residual and validity checks."""

from companion.estimation.models.base import MeasurementModel, Rejection

__all__ = ["MeasurementModel", "Rejection"]
