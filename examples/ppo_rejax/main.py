"""Train PPO (rejax) on crowdjax's environment for a few CPU minutes and run the learned policy
in the closed-loop study beside the MPCs.

    pip install -e ".[rl]"
    python examples/ppo_rejax/main.py --workdir runs/ppo [--minutes 4] [--timesteps 3000000]
    python examples/ppo_rejax/main.py --smoke --workdir out/ppo     # tiny, for CI

Writes ``policy.msgpack`` and ``config.json`` (the policy and what rebuilds it) and
``results.json`` (success, collision, timeout, time to goal per controller and condition) in
``--workdir``. See ``train.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from train import Config, train_and_evaluate


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--minutes", type=float, help="training wall-clock budget")
    parser.add_argument("--timesteps", type=int, help="training environment-step budget")
    parser.add_argument("--condition", help="training condition (default cooperative)")
    parser.add_argument("--trials", type=int, help="closed-loop trials per condition")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--smoke", action="store_true", help="a tiny run (CI)")
    args = parser.parse_args(argv)
    config = Config.smoke() if args.smoke else Config()
    chosen = {
        "minutes": args.minutes,
        "timesteps": args.timesteps,
        "condition": args.condition,
        "study_trials": args.trials,
        "seed": args.seed,
    }
    config = dataclasses.replace(config, **{k: v for k, v in chosen.items() if v is not None})
    print(f"ppo on crowdjax.env: {config}", flush=True)
    train_and_evaluate(config, args.workdir, log=lambda line: print(line, flush=True))


if __name__ == "__main__":
    main()
