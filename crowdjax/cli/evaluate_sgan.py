"""The ``crowdjax evaluate-sgan`` command: test ADE/FDE of the committed ``sgan_<scene>``
models (:mod:`crowdjax.predict.sgan.evaluate`), or a summary of their trainings."""

from __future__ import annotations

import argparse
import sys

from crowdjax.cli.arguments import names, out_file, seed
from crowdjax.data import SCENES, SPLITS
from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan import evaluate as sgan_evaluate


def add_evaluate_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``crowdjax evaluate-sgan`` options, each checked by its ``type``."""
    parser.add_argument(
        "--checkpoints", default="checkpoints", help="folder holding sgan_<scene> checkpoints"
    )
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument("--split", default="test", choices=SPLITS)
    parser.add_argument(
        "--scenes",
        type=names(SCENES, "scene"),
        default=list(SCENES),
        help="comma-separated scenes (default: all five)",
    )
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--json", type=out_file, default=None, help="also write the numbers here")
    parser.add_argument("--training", action="store_true", help="only summarise the training")
    return parser


def run_evaluate(args) -> None:
    """The ``evaluate-sgan`` command."""
    if args.training:
        print(sgan_evaluate.training_summary(args.checkpoints, args.scenes))
        return
    results = sgan_evaluate.evaluate_all(
        args.checkpoints, args.data, args.split, scenes=args.scenes, seed=args.seed
    )
    if args.json:
        ckpt.write_json(args.json, results)
    print(sgan_evaluate.markdown(results))


def main(argv=None) -> int:
    """``python -m crowdjax.cli.evaluate_sgan ...`` = ``crowdjax evaluate-sgan ...``."""
    from crowdjax.cli import main as crowdjax_main

    return crowdjax_main(["evaluate-sgan", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
