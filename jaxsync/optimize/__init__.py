"""Differentiable gain optimisation (docs/gradients.md): the free gains and their
parametrisation (params), the sample-average objective (objective) and its gradients in
forward or reverse mode (gradients)."""
from .gradients import FORWARD_MAX_PARAMS, value_and_grad
from .objective import Batch, Weights, make_batch, make_loss
from .params import FreeParam, Parametrisation, gains_from_x, start_values

__all__ = ["FreeParam", "Parametrisation", "start_values", "gains_from_x", "Weights", "Batch",
           "make_batch", "make_loss", "value_and_grad", "FORWARD_MAX_PARAMS"]
