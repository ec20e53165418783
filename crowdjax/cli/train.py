"""The ``crowdjax train`` subcommand (wired into :mod:`crowdjax.cli`): its options, the
:class:`~crowdjax.predict.sgan.train.TrainConfig` they make, and the command itself.

    crowdjax train --scene eth --data DIR --out checkpoints/sgan_eth [--max-minutes 12]

Rerunning the same command resumes from ``--out``'s last training state. Ctrl-C (SIGINT) or
SIGTERM finishes the current step, saves and exits with 130 (143 for SIGTERM); a second signal
stops at once (exit 130; the last save, at most ``--save-every-seconds`` old, is resumed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from pathlib import Path

from crowdjax.data import SCENES

SMOKE = {"batch_size": 8, "best_k": 2, "max_train_windows": 32, "max_val_windows": 16}


def add_train_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``train`` arguments to ``subparsers`` (``crowdjax.cli`` sets what runs it)."""
    parser = subparsers.add_parser(
        "train",
        help="train (or resume) one leave-one-out S-GAN model",
        description="Train Social GAN on the leave-one-out split of --scene.",
    )
    add_train_arguments(parser)
    return parser


def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``train`` options, each checked by its ``type`` (one-line errors, exit 2)."""
    from crowdjax.cli import arguments as cli
    from crowdjax.predict.sgan.train import TrainConfig

    defaults = TrainConfig()
    parser.add_argument("--scene", required=True, choices=SCENES)
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument(
        "--out", required=True, type=cli.out_dir, help="checkpoint directory (resumed if present)"
    )
    parser.add_argument(
        "--epochs",
        type=cli.positive_int,
        default=None,
        help=f"epochs (default: {defaults.num_epochs}; 1 with --smoke)",
    )
    parser.add_argument(
        "--max-minutes",
        type=cli.positive_float,
        default=None,
        help="wall-clock budget of this run; resume later with the same command",
    )
    parser.add_argument(
        "--save-every-seconds",
        type=cli.bounded_float(0, 60),
        default=60 * defaults.save_every_minutes,
        help="seconds between saves of the training state (0 < S <= 60; default 60)",
    )
    parser.add_argument("--seed", type=cli.seed, default=defaults.seed)
    parser.add_argument("--batch-size", type=cli.positive_int, default=defaults.batch_size)
    parser.add_argument("--best-k", type=cli.positive_int, default=defaults.best_k)
    parser.add_argument("--g-lr", type=cli.positive_float, default=defaults.g_learning_rate)
    parser.add_argument("--d-lr", type=cli.positive_float, default=defaults.d_learning_rate)
    parser.add_argument(
        "--eval-every",
        type=cli.non_negative_int,
        default=defaults.eval_every,
        help="iterations between validations (0: once per epoch)",
    )
    parser.add_argument("--discriminator", default="local", choices=("local", "global"))
    parser.add_argument("--noise-mix", default="global", choices=("global", "agent"))
    parser.add_argument("--noise-type", default="gaussian", choices=("gaussian", "uniform"))
    parser.add_argument("--pool-every-step", action="store_true")
    parser.add_argument(
        "--logit-relu",
        action="store_true",
        help="reproduce the original ReLU after the discriminator logit",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny run for CI: batch 8, best-of-2, 32 train and 16 val windows, 1 epoch "
        "unless --epochs is given",
    )
    parser.add_argument("--no-progress", action="store_true")
    return parser


def config_from_args(args):
    """The :class:`TrainConfig` of parsed ``train`` options."""
    from crowdjax.predict.sgan.model import SGANConfig
    from crowdjax.predict.sgan.train import TrainConfig

    model = SGANConfig(
        discriminator_type=args.discriminator,
        noise_mix=args.noise_mix,
        noise_type=args.noise_type,
        pool_every_step=args.pool_every_step,
        logit_relu=args.logit_relu,
    )
    epochs = args.epochs if args.epochs is not None else (1 if args.smoke else None)
    config = TrainConfig(
        scene=args.scene,
        data_dir=args.data,
        model=model,
        batch_size=args.batch_size,
        best_k=args.best_k,
        g_learning_rate=args.g_lr,
        d_learning_rate=args.d_lr,
        seed=args.seed,
        eval_every=args.eval_every,
        max_minutes=args.max_minutes,
        save_every_minutes=args.save_every_seconds / 60,
    )
    if epochs is not None:
        config = dataclasses.replace(config, num_epochs=epochs)
    if args.smoke:
        config = dataclasses.replace(config, **SMOKE)
    return config


def summary(result: dict) -> dict:
    """The fields of ``train_and_evaluate``'s result that the command prints."""
    keys = (
        "status",
        "iterations",
        "epochs",
        "validation",
        "wall_minutes",
        "batches_done",
        "total_batches",
    )
    return {key: result.get(key) for key in keys}


def run_train(args) -> int:
    """The ``train`` command; returns its exit status (128 + the signal when interrupted)."""
    from crowdjax import plots
    from crowdjax.predict.sgan import train as sgan_train

    out = Path(args.out)
    try:
        result = sgan_train.train_and_evaluate(
            config_from_args(args), out, progress=not args.no_progress
        )
    except KeyboardInterrupt:
        print(
            f"crowdjax train: stopped at once; rerun the same command to resume from the last "
            f"save in {out}",
            file=sys.stderr,
        )
        return 128 + signal.SIGINT
    if result["status"] == "interrupted":
        print(
            f"crowdjax train: interrupted by {result['signal']} after batch "
            f"{result['batches_done']} of {result['total_batches']}; state saved in {out}; "
            "rerun the same command to resume",
            file=sys.stderr,
        )
        return 128 + signal.Signals[result["signal"]]
    log = out / sgan_train.LOG_FILE
    if log.exists():
        plots.training_curves(
            sgan_train.read_log(log), out / sgan_train.CURVES_FILE, title=f"S-GAN {args.scene}"
        )
    print(json.dumps(summary(result), indent=2))
    return 0
