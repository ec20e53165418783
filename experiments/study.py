"""The paper's simulated study at scale: 1000 trials per condition and predictor.

    python experiments/study.py [--trials 1000] [--out experiments/study] [--smoke]

Runs `crowdjax run` on the three conditions with cv, cvn, sgan-1 and sgan-20 (the committed
ETH checkpoint, as in the paper), each predictor with the MPC weights chosen by the committed
sweep (`crowdjax/weights.json`), and writes the tables, tests, figures and report.md into
``--out``. experiments/README.md shows what it produced.
"""

from __future__ import annotations

import argparse
import sys

from crowdjax.cli import main as crowdjax_main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--out", default="experiments/study")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    argv = ["run", "--trials", str(args.trials), "--out", args.out, "--seed", str(args.seed)]
    sys.exit(crowdjax_main(argv + (["--smoke"] if args.smoke else [])))
