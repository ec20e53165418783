"""Controlled runs: one design difference between the profiles changed at a time.

    python experiments/controlled.py [--trials 200] [--out experiments/controlled] [--smoke]
        [--only released]

Each variant is a profile with exactly one change (``dataclasses.replace``; the change is
listed by ``crowdjax.profiles.differences`` against its base, which the script asserts), run
on the same seed as its base, so every trial is paired with the base's. ``controlled.md``
gives, per variant, condition and predictor, the base's and the variant's mean Safety,
collision rate and online ADE at the MPC horizon, and the paired Wilcoxon test of Safety.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pandas as pd

from crowdjax import tables
from crowdjax.profiles import Profile, differences, get_profile
from crowdjax.request import Request
from crowdjax.stats import wilcoxon_paired
from crowdjax.study import run_study


def with_options(profile: Profile, predictor: str, name: str, **options) -> Profile:
    """``profile`` with ``predictor`` built with other factory options."""
    wirings = []
    for key, wiring in profile.predictors:
        if key == predictor:
            merged = {**dict(wiring.options), **options}
            wiring = dataclasses.replace(wiring, options=tuple(merged.items()))
        wirings.append((key, wiring))
    return dataclasses.replace(profile, name=name, predictors=tuple(wirings))


def with_released_mpc(profile: Profile, name: str, **changes) -> Profile:
    """``profile`` with every listed predictor's released MPC config changed by ``changes``."""
    from crowdjax.mpc.controller import released_mpc

    wirings = []
    for key, wiring in profile.predictors:
        config = dataclasses.replace(wiring.controller.config, **changes)
        wirings.append((key, dataclasses.replace(wiring, controller=released_mpc(config))))
    return dataclasses.replace(profile, name=name, predictors=tuple(wirings))


def variants() -> list[tuple[str, Profile, Profile, tuple[str, ...], str | None]]:
    """``(description, base, variant, predictors, checkpoint)``."""
    released, ours = get_profile("released"), get_profile("crowdjax")
    return [
        (
            "released, the first fan of headings around the goal heading (not heading 0)",
            released,
            with_released_mpc(released, "released-goal-heading", heading_at_rest="goal"),
            ("cv", "sgan-20"),
            None,
        ),
        (
            "released, CV and CVN from the last 0.4 s displacement (not the current velocity)",
            released,
            with_options(
                with_options(released, "cv", "released-displacement", velocity="displacement"),
                "cvn",
                "released-displacement",
                velocity="displacement",
            ),
            ("cv", "cvn"),
            None,
        ),
        (
            "released, CVN rotating about each human (not about the world origin)",
            released,
            with_options(released, "cvn", "released-cvn-about-human", rotate_about="agent"),
            ("cvn",),
            None,
        ),
        (
            "released, ORCA humans preferring their 0.8 m/s (not 1 m/s capped at 0.8)",
            released,
            dataclasses.replace(
                released,
                name="released-seeker-vpref",
                sim=released.sim.replace(seeker_speed=None),
            ),
            ("cv", "sgan-20"),
            None,
        ),
        (
            "released, CVN with 25 deg per human (the CVM paper's CVN, as in crowdjax)",
            released,
            with_options(
                released, "cvn", "released-cvn25", angle_std_degrees=25.0, angle_per="agent"
            ),
            ("cv", "cvn"),
            None,
        ),
        (
            "released, a collision recorded and the trial going on (as in crowdjax)",
            released,
            dataclasses.replace(
                released,
                name="released-no-stop",
                world=dataclasses.replace(released.world, end_on_collision=False),
            ),
            ("cv", "sgan-20"),
            None,
        ),
        (
            "released, crowdjax's MPC (its controller and committed weights) in the released world",
            released,
            dataclasses.replace(
                released,
                name="released-our-mpc",
                predictors=tuple(
                    (key, dataclasses.replace(ours.wiring(key), options=wiring.options))
                    for key, wiring in released.predictors
                ),
            ),
            ("cv", "sgan-20"),
            None,
        ),
        (
            "released, our ETH S-GAN checkpoint instead of the authors'",
            released,
            dataclasses.replace(released, name="released-our-sgan", checkpoint="crowdjax"),
            ("sgan-20",),
            None,
        ),
        (
            "released, S-GAN's growing history with Social-GAN's zero first displacement "
            "(not the authors' true displacements and zero position)",
            released,
            with_options(
                with_options(released, "sgan-20", "released-zero-first", first_step="zero"),
                "sgan-1",
                "released-zero-first",
                first_step="zero",
            ),
            ("sgan-1", "sgan-20"),
            None,
        ),
        (
            "crowdjax, a prediction every control step (as released)",
            ours,
            dataclasses.replace(ours, name="crowdjax-10hz", steps_per_prediction=1),
            ("cv", "sgan-20"),
            None,
        ),
    ]


def _paired(base: pd.DataFrame, variant: pd.DataFrame) -> list[dict]:
    rows = []
    keys = ["condition", "predictor"]
    for (condition, predictor), first in base.groupby(keys, sort=False):
        second = variant[(variant.condition == condition) & (variant.predictor == predictor)]
        first, second = first.sort_values("trial"), second.sort_values("trial")
        _, p, effect = wilcoxon_paired(first.safety.to_numpy(), second.safety.to_numpy())
        rows.append(
            dict(
                condition=condition,
                predictor=predictor,
                safety=f"{first.safety.mean():.3f} -> {second.safety.mean():.3f}",
                safety_wilcoxon_p=p,
                safety_rank_biserial=effect,
                collision=f"{first.collision.mean():.1%} -> {second.collision.mean():.1%}",
                ade_mpc=f"{first.ade_mpc.mean():.3f} -> {second.ade_mpc.mean():.3f}",
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--out", default="experiments/controlled")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument(
        "--only", default="", help="run only the variants whose base profile is this one"
    )
    args = parser.parse_args()
    out = Path(args.out)
    sections = [
        "# Controlled runs: one difference at a time\n",
        "Generated by `experiments/controlled.py`; every variant shares its base's "
        f"seed ({args.seed}) and trials ({args.trials} per condition), so the Wilcoxon "
        "test pairs trial with trial.\n",
    ]
    done = {}  # a base shared by several variants runs once per predictor set
    for description, base, variant, predictors, checkpoint in variants():
        if args.only and base.name != args.only:
            continue
        changed = [row["setting"] for row in differences([base, variant])]
        assert len({c.split(".")[0] for c in changed}) == 1, changed  # one design difference
        frames = []
        for profile in (base, variant):
            key = (profile.name, predictors, checkpoint)
            if key not in done:
                request = Request(
                    out / profile.name,
                    predictors=predictors,
                    num_trials=args.trials,
                    seed=args.seed,
                    checkpoint=checkpoint,
                    smoke=args.smoke,
                    profile=profile,
                    overwrite=True,
                )
                done[key] = run_study(request)["trials"]
            frames.append(done[key])
        table = pd.DataFrame(_paired(*frames))
        sections.append(f"## {description}\n\nChanged: `{'`, `'.join(changed)}`.\n")
        sections.append(tables.to_markdown(table, "{:.2g}"))
    (out / "controlled.md").write_text("\n".join(sections))
    print((out / "controlled.md").read_text())


if __name__ == "__main__":
    main()
