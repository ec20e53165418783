"""Motion predictors: the interface, the registry and the built-in models."""

from crowdjax.predict import (
    constant_velocity,  # noqa: F401  (registers cv, cvn)
    oracle,  # noqa: F401  (registers oracle, oracle-blend, oracle-noise)
)
from crowdjax.predict.base import (
    PREDICTORS,
    Predictor,
    available,
    get_predictor,
    load_params,
    register,
)
from crowdjax.predict.host import HostPredictorError, host_predictor, register_host
from crowdjax.predict.sgan import predictor as _sgan_predictor  # noqa: F401  (registers sgan-1, sgan-20)

__all__ = [
    "PREDICTORS",
    "HostPredictorError",
    "Predictor",
    "available",
    "get_predictor",
    "host_predictor",
    "load_params",
    "register",
    "register_host",
]
