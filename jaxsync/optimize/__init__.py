"""Differentiable gain optimisation (docs/gradients.md): the free gains and their
parametrisation (params), the sample-average objective (objective) and its gradients in
forward or reverse mode (gradients); the driver of `jaxsync optimize` (docs/optimize.md): the
optimize file (spec) and the optax loop with its certified, random-search and validation
phases (run)."""
from .gradients import FORWARD_MAX_PARAMS, value_and_grad
from .objective import Batch, Weights, make_batch, make_loss
from .params import FreeParam, Parametrisation, gains_from_x, start_values
from .run import StalledError, run_optimize
from .spec import OptimizeConfig, load_optimize_config

__all__ = ["FreeParam", "Parametrisation", "start_values", "gains_from_x", "Weights", "Batch",
           "make_batch", "make_loss", "value_and_grad", "FORWARD_MAX_PARAMS",
           "OptimizeConfig", "load_optimize_config", "run_optimize", "StalledError"]
