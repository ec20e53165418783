"""crowdjax: crowd-motion prediction and robot navigation among people, batched in JAX."""

from crowdjax.predict import Predictor, available, get_predictor, register

__all__ = ["Predictor", "available", "get_predictor", "register"]
