"""Social GAN (Gupta et al., CVPR 2018) in Flax: model, losses, training, checkpoints, and the
``sgan-1`` / ``sgan-20`` predictors."""

from crowdjax.predict.sgan.checkpoint import (
    Checkpoint,
    CheckpointError,
    load_checkpoint,
    save_model,
)
from crowdjax.predict.sgan.model import (
    Discriminator,
    Generator,
    SGANConfig,
    generate,
    init_discriminator,
    init_generator,
)
from crowdjax.predict.sgan.predictor import sgan_predictor

__all__ = [
    "Checkpoint",
    "CheckpointError",
    "Discriminator",
    "Generator",
    "SGANConfig",
    "generate",
    "init_discriminator",
    "init_generator",
    "load_checkpoint",
    "save_model",
    "sgan_predictor",
]
