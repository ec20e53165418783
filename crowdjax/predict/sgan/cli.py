"""The ``crowdjax train`` subcommand (wired into ``crowdjax.cli``).

    crowdjax train --scene eth --data DIR --out checkpoints/sgan_eth [--max-minutes 12]

Rerunning the same command resumes from ``--out``'s last training state.
"""

from __future__ import annotations

import argparse

from crowdjax.predict.sgan.train import parse_train_args


def add_train_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``train`` arguments to ``subparsers`` (``crowdjax.cli`` sets what runs it)."""
    parser = subparsers.add_parser(
        "train",
        help="train (or resume) one leave-one-out S-GAN model",
        description="Train Social GAN on the leave-one-out split of --scene.",
    )
    parse_train_args(parser)
    return parser
