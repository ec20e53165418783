"""Online ADE on a replay by history length: is S-GAN-20 worse than CV on people who have just
appeared, and does the robot in its input change its predictions? (section 7)

    python experiments/history_length.py [--scene eth] [--trials 48] [--data DIR]
        [--out experiments/real_people/history_length.json]

The study's closed loop (``crowdjax`` profile, committed weights, S-GAN's leave-one-out model)
on ``--trials`` trials of ``replay-<scene>``; every prediction of a present person whose 12
future steps are inside the trial is scored (min over samples ADE), split by whether the person
had a full history (9 observed positions, 3.2 s) or a shorter one. S-GAN-20 runs twice: as in
the study, and with the robot hidden from its input (masked in every history).
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.metrics import online_prediction_errors
from crowdjax.profiles import get_profile
from crowdjax.request import (
    build_predictor,
    leave_one_out_checkpoints,
    load_replay,
    predictor_params,
    replay_trial_config,
    study_params,
)
from crowdjax.rollout import run_trials
from crowdjax.sim import scenarios


def _hidden_robot(predictor):
    def predict(params, key, history, valid):
        return predictor.predict(params, key, history, valid.at[:, 0].set(False))

    return predictor._replace(predict=predict)


def scored(records, scenes, stride: int, history_length: int) -> dict:
    """Mean min-over-samples ADE of the full-history and the short-history predictions."""
    full, short = [], []
    for trial in range(len(records.success)):
        record = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], records)
        scene = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], scenes)
        world = record.control.world
        truth = np.concatenate(
            [
                np.concatenate([scene.robot_position[None], scene.human_position])[None],
                np.concatenate([world.robot_position[:, None], world.human_positions], 1),
            ]
        )
        present = np.concatenate([record.ticks.observed[:1, 1:] > 0, world.human_present])
        present = np.concatenate([np.ones((len(present), 1), bool), present], 1)
        humans = np.ones(truth.shape[1], bool)
        humans[0] = False
        errors, available = jax.device_get(
            online_prediction_errors(
                truth, present, record.ticks, stride, world.active.sum(), humans
            )
        )
        whole = available.all(axis=1)  # (P, A): every future step scored
        ade = errors.mean(axis=2).min(axis=1)  # (P, A)
        observed = record.ticks.observed
        full += list(ade[whole & (observed >= history_length)])
        short += list(ade[whole & (observed < history_length)])
    return dict(
        full_history_ade=round(float(np.mean(full)), 3),
        full_history_predictions=len(full),
        short_history_ade=round(float(np.mean(short)), 3),
        short_history_predictions=len(short),
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="eth")
    parser.add_argument("--trials", type=int, default=48)
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument(
        "--out", type=Path, default=Path("experiments/real_people/history_length.json")
    )
    args = parser.parse_args(argv)
    profile = get_profile("crowdjax")
    condition = f"replay-{args.scene}"
    keys = scenarios.trial_keys(jax.random.key(0), args.trials)
    rows = []
    for name in ("cv", "sgan-20"):
        own = dict(leave_one_out_checkpoints(profile, [condition], [name], None))
        predictor = build_predictor(name, profile, own.get(condition))
        params = predictor_params(predictor, profile, own.get(condition), 0)
        config = profile.trial_config(name)
        data, _ = load_replay([condition], config.world, args.data)
        config = replay_trial_config(config, data)
        study = study_params(profile, data)
        scene = functools.partial(
            scenarios.make_scene,
            condition=scenarios.CONDITIONS.index(condition),
            params=study.scenario,
            config=config.world,
        )
        scenes = jax.vmap(scene)(keys)
        weights = jax.tree.map(lambda x: jnp.full((args.trials,), x), profile.wiring(name).weights)
        variants = {"as in the study": predictor}
        if name != "cv":
            variants["robot hidden from the predictor"] = _hidden_robot(predictor)
        run = jax.jit(run_trials, static_argnames=("predictor", "config"))
        for variant, model in variants.items():
            records = run(
                keys, scenes, study.sim, weights, study.cost, params, predictor=model, config=config
            )
            result = scored(
                jax.device_get(records),
                jax.device_get(scenes),
                config.history_stride,
                config.history_length,
            )
            rows.append(dict(predictor=name, variant=variant, **result))
            print(json.dumps(rows[-1]), flush=True)
    record = dict(
        command=" ".join(["python", "experiments/history_length.py", *(argv or [])]),
        condition=condition,
        trials=args.trials,
        rows=rows,
    )
    args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
