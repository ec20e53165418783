"""Draw one simulated trial of each condition (cooperative, aggressive, distracted).

    python experiments/conditions.py --out DIR [--trial 0] [--seed 0] [--smoke]

Writes ``DIR/conditions.png``: the robot driving straight to its goal at 0.8 m/s among the
humans of each condition (SPEC section 4), all three rolled out in one jitted call.
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp

from crowdjax import plots, tables
from crowdjax.sim import scenarios, world


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="base PRNG seed")
    parser.add_argument("--trial", type=int, default=0, help="trial index (fold_in of the seed)")
    parser.add_argument("--smoke", action="store_true", help="short rollout (CI)")
    args = parser.parse_args(argv)

    # The world runs on after the robot's trial ends, so the picture also shows where the humans
    # go (a distracted walker's return); the trial itself ends at the first ``done``.
    config = world.WorldConfig(num_steps=40 if args.smoke else 160, freeze_when_done=False)
    key = jax.random.fold_in(jax.random.key(args.seed), args.trial)
    simulate = jax.jit(scenarios.simulate, static_argnames=("policy", "config"))
    sim_params = world.SimParams()
    scenes, final, outputs = simulate(
        key[None],
        jnp.arange(len(scenarios.CONDITIONS)),
        scenarios.ScenarioParams(),
        sim_params,
        world.StraightToGoalParams(speed=0.8),
        policy=world.straight_to_goal(),
        config=config,
    )
    trials = tables.condition_trials(scenes, final, outputs, sim_params, scenarios.CONDITIONS)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "conditions.png")
    plots.simulated_conditions(trials, path, dt=config.dt)
    print(path)


if __name__ == "__main__":
    main()
