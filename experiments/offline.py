"""The offline ETH/UCY benchmark of every predictor (the paper's Fig. 2 and its ADE/FDE table).

    python experiments/offline.py [--data DIR] [--out experiments/offline]

S-GAN predictors evaluate each scene with the committed model that did not see it
(`checkpoints/sgan_<scene>`).
"""

from __future__ import annotations

import argparse
import sys

from crowdjax.cli import main as crowdjax_main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument("--out", default="experiments/offline")
    parser.add_argument("--predictors", default="cv,cvn,sgan-1,sgan-20")
    args = parser.parse_args()
    argv = ["offline", "--predictors", args.predictors, "--out", args.out]
    sys.exit(crowdjax_main(argv + (["--data", args.data] if args.data else [])))
