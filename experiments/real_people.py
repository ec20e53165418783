"""The study on real people (issue 10): the four predictors among replayed ETH/UCY pedestrians
and in the S-GAN crowd, and the error dial, with the paper's H1 and H2 tested per scene.

    python experiments/real_people.py [--trials 200] [--dial-trials 200] [--data DIR]
        [--out experiments/real_people] [--work out/real_people] [--skip-dial | --only-dial |
        --only-report]

One ``crowdjax run`` per condition (``replay-<scene>`` for the five test scenes, each padded to
its own crowd size, and ``sgan-crowd``): cv, cvn, sgan-1, sgan-20 of the ``crowdjax`` profile
with their committed weights, seed 0, S-GAN on replay-<scene> with the leave-one-out model
``sgan_<scene>``. Then the error dial (``crowdjax.dial.run_dial``) on the non-reactive
conditions. Each run writes into ``--work`` (not committed); the small outputs are copied into
``--out`` with ``summary.md`` (per scene: offline ADE/FDE of ``experiments/offline`` beside the
online errors, and the tests of H1 and H2) and ``record.json`` (wall time of every run, load).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from scipy import stats

from crowdjax.evaluate import scene_and_key
from crowdjax.profiles import get_profile
from crowdjax.request import (
    DEFAULT_PREDICTORS,
    Request,
    load_replay,
    replay_trial_config,
    study_params,
)
from crowdjax.sim.scenarios import CONDITIONS
from crowdjax.study import run_study

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
KEPT = (
    "report.md",
    "summary.csv",
    "tests.csv",
    "comparisons.csv",
    "table_navigation.md",
    "table_prediction.md",
    "table_social.md",
)
DIAL_KEPT = ("dial.csv", "dial.md", "dial.png")
DIAL_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
OFFLINE = Path(__file__).parent / "offline" / "offline.csv"
WINDOW_METRICS = ("ade", "safety", "time_to_goal")
# one dial per group, each padded to its own crowd (univ's 68 slots are not imposed on the others)
DIAL_GROUPS = {"dial-simulated": ["aggressive", "distracted"]}
DIAL_GROUPS.update({f"dial-replay-{scene}": [f"replay-{scene}"] for scene in SCENES})


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _timed(record: dict, name: str, run) -> None:
    before, start = load(), time.perf_counter()
    run()
    record[name] = dict(
        wall_seconds=round(time.perf_counter() - start, 1), load_before=before, load_after=load()
    )
    print(f"{name}: {record[name]}", flush=True)


def _pair(tests: pd.DataFrame, condition: str, metric: str, first: str, second: str) -> dict:
    """The test row of ``first`` against ``second`` (in either order), signed for ``first``."""
    rows = tests[(tests.condition == condition) & (tests.metric == metric) & (tests.test == "rank")]
    for a, b, sign in ((first, second, 1.0), (second, first, -1.0)):
        row = rows[(rows["first"] == a) & (rows["second"] == b)]
        if len(row):
            row = row.iloc[0]
            means = (row.mean_first, row.mean_second)[:: int(sign)]
            return dict(
                mean_first=means[0],
                mean_second=means[1],
                wilcoxon_p_holm=row.wilcoxon_p_holm,
                paired_rank_biserial=sign * row.paired_rank_biserial,
                mannwhitney_p_holm=row.mannwhitney_p_holm,
            )
    return {}


def _verdict(test: dict, lower_is_better: bool = True) -> str:
    if not test:
        return "n/a"
    better = (test["mean_first"] < test["mean_second"]) == lower_is_better
    if test["wilcoxon_p_holm"] >= 0.05:
        return "no significant difference"
    return "sgan-20 better" if better else "sgan-20 worse"


def trial_windows(condition: str, num_trials: int, data_dir, seed: int = 0) -> np.ndarray:
    """``(num_trials,)`` the recorded window each trial of ``crowdjax run --conditions
    condition`` replays (its index in the scene's table): the scenes rebuilt from the trial keys
    as the run builds them (``crowdjax.evaluate.scene_and_key``)."""
    profile = get_profile("crowdjax")
    config = profile.trial_config("cv")
    data, (table,) = load_replay([condition], config.world, data_dir)
    config = replay_trial_config(config, data)
    study = study_params(profile, data)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(np.arange(num_trials))
    condition_id = CONDITIONS.index(condition)
    scenes, _ = jax.vmap(lambda k: scene_and_key(k, condition_id, study, config))(keys)
    trajectories = np.asarray(scenes.behaviour.trajectory)  # (B, N, F, 2)
    flat = table.positions.reshape(table.num_windows, -1)
    distance = np.abs(trajectories.reshape(num_trials, 1, -1) - flat[None]).max(axis=-1)
    assert (distance.min(axis=1) == 0).all()
    return distance.argmin(axis=1)


def window_test(trials: pd.DataFrame, windows: np.ndarray, metric: str) -> tuple[float, int]:
    """Wilcoxon signed-rank p over windows of the per-window mean paired difference sgan-20 -
    cv (trials sharing a recorded window are not independent; this test counts windows), and
    the number of windows."""
    values = {
        name: trials[trials.predictor == name].sort_values("trial")[metric].to_numpy()
        for name in ("cv", "sgan-20")
    }
    difference = pd.Series(values["sgan-20"] - values["cv"]).groupby(windows).mean().dropna()
    if len(difference) < 2 or not difference.any():
        return float("nan"), len(difference)
    return float(stats.wilcoxon(difference).pvalue), len(difference)


def _tested(tests: pd.DataFrame, condition: str, metric: str) -> str:
    test = _pair(tests, condition, metric, "sgan-20", "cv")
    if not test:
        return "n/a"
    return (
        f"{_verdict(test, metric != 'safety')} ({test['wilcoxon_p_holm']:.2g}, "
        f"{test['paired_rank_biserial']:+.2f})"
    )


def summary_markdown(out: Path, work: Path, conditions: list[str], data_dir=None) -> str:
    """Per condition: offline ADE/FDE beside the online errors, H1 (online ADE) and H2 (Safety,
    Time to goal) of sgan-20 against cv."""
    offline = pd.read_csv(OFFLINE) if OFFLINE.exists() else None
    lines = [
        "| condition | offline ADE/FDE cv | offline ADE/FDE sgan-20 (joint) | online ADE cv | "
        "online ADE sgan-20 | H1: online ADE, sgan-20 vs cv (Wilcoxon p Holm, r) | "
        "online ADE, full histories, cv / sgan-20 | H1 on full histories (p, r) | "
        "H2: Safety (p, r) | H2: Time to goal (p, r) | windows: p of ADE / Safety / Time "
        "(n) | success cv / sgan-20 | collision cv / sgan-20 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for condition in conditions:
        summary = pd.read_csv(out / condition / "summary.csv").set_index("predictor")
        tests = pd.read_csv(out / condition / "tests.csv")
        scene = condition.removeprefix("replay-")
        cells = []
        for predictor, protocol in (("cv", "deterministic"), ("sgan-20", "joint")):
            if offline is not None and scene in set(offline.scene):
                row = offline[
                    (offline.scene == scene)
                    & (offline.predictor == predictor)
                    & (offline.protocol == protocol)
                ].iloc[0]
                cells.append(f"{row.ade:.2f}/{row.fde:.2f}")
            else:
                cells.append("-")
        for predictor in ("cv", "sgan-20"):
            s = summary.loc[predictor]
            cells.append(f"{s.ade:.2f} [{s.ade_low:.2f}, {s.ade_high:.2f}]")

        cells.append(_tested(tests, condition, "ade"))
        full = [f"{summary.loc[p].ade_full:.2f}" for p in ("cv", "sgan-20")]
        cells.append(" / ".join(full))
        cells += [_tested(tests, condition, m) for m in ("ade_full", "safety", "time_to_goal")]
        if condition.startswith("replay-"):
            trials = pd.read_csv(work / condition / "trials.csv")
            windows = trial_windows(condition, trials.trial.nunique(), data_dir)
            tests_over_windows = [window_test(trials, windows, m) for m in WINDOW_METRICS]
            cells.append(
                " / ".join(f"{p:.2g}" for p, _ in tests_over_windows)
                + f" ({tests_over_windows[0][1]})"
            )
        else:
            cells.append("-")
        cells.append(
            f"{summary.loc['cv'].success_rate:.0%} / {summary.loc['sgan-20'].success_rate:.0%}"
        )
        cells.append(
            f"{summary.loc['cv'].collision_rate:.0%} / {summary.loc['sgan-20'].collision_rate:.0%}"
        )
        lines.append(f"| {condition} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def dial_summary(work: Path, groups: list[str]) -> str:
    """One table of every dial group (from its ``trials.csv``): per condition, level or
    predictor, the means of the online ADE at the MPC horizon, Safety, the collision and
    success rates and the time to goal (successful trials)."""
    frames = [pd.read_csv(work / group / "trials.csv") for group in groups]
    trials = pd.concat(frames, ignore_index=True)
    trials["setting"] = np.where(
        trials.level.notna(), "a = " + trials.level.astype(str), trials.predictor
    )
    table = (
        trials.groupby(["condition", "setting"], sort=False)
        .agg(
            trials=("trial", "size"),
            ade_mpc=("ade_mpc", "mean"),
            safety=("safety", "mean"),
            collision=("collision", "mean"),
            success=("success", "mean"),
            time_to_goal=("time_to_goal", "mean"),
        )
        .reset_index()
    )
    lines = [
        "| condition | setting | trials | online ADE, MPC horizon (m) | Safety (m) | collision "
        "| success | Time to goal (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in table.itertuples():
        lines.append(
            f"| {row.condition} | {row.setting} | {row.trials} | {row.ade_mpc:.3f} | "
            f"{row.safety:.2f} | {row.collision:.0%} | {row.success:.0%} | "
            f"{row.time_to_goal:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--dial-trials", type=int, default=200)
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument("--out", type=Path, default=Path("experiments/real_people"))
    parser.add_argument("--work", type=Path, default=Path("out/real_people"))
    parser.add_argument("--skip-dial", action="store_true", help="the studies only")
    parser.add_argument("--only-dial", action="store_true", help="the dial only")
    parser.add_argument(
        "--only-report", action="store_true", help="summary.md and dial_summary.md from --work"
    )
    args = parser.parse_args(argv)
    if args.only_report:
        args.only_dial = args.skip_dial = True
    conditions = [f"replay-{scene}" for scene in SCENES] + ["sgan-crowd"]
    record: dict = {}
    for condition in [] if args.only_dial else conditions:
        _timed(
            record,
            condition,
            lambda condition=condition: run_study(
                Request(
                    args.work / condition,
                    conditions=[condition],
                    predictors=DEFAULT_PREDICTORS,
                    num_trials=args.trials,
                    data_dir=args.data,
                    overwrite=True,
                )
            ),
        )
        (args.out / condition).mkdir(parents=True, exist_ok=True)
        for name in KEPT:
            shutil.copy(args.work / condition / name, args.out / condition / name)
    if not args.skip_dial:
        from crowdjax.dial import DEFAULT_PREDICTORS as DIAL_PREDICTORS
        from crowdjax.dial import run_dial

        for name, group in DIAL_GROUPS.items():
            _timed(
                record,
                name,
                lambda name=name, group=group: run_dial(
                    Request(
                        args.work / name,
                        conditions=group,
                        predictors=DIAL_PREDICTORS,
                        num_trials=args.dial_trials,
                        data_dir=args.data,
                        overwrite=True,
                    ),
                    DIAL_LEVELS,
                ),
            )
            (args.out / name).mkdir(parents=True, exist_ok=True)
            for kept in DIAL_KEPT:
                shutil.copy(args.work / name / kept, args.out / name / kept)
    dials = [g for g in DIAL_GROUPS if (args.work / g / "trials.csv").exists()]
    if dials:
        (args.out / "dial_summary.md").write_text(dial_summary(args.work, dials))
    done = [c for c in conditions if (args.out / c / "summary.csv").exists()]
    (args.out / "summary.md").write_text(summary_markdown(args.out, args.work, done, args.data))
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    path = args.out / "record.json"
    if not record:  # nothing ran (--only-report)
        print((args.out / "summary.md").read_text())
        return
    previous = []
    if path.exists():  # every command that wrote here, oldest first
        document = json.loads(path.read_text())
        previous = document.get("commands", [document])
    command = " ".join(["python", "experiments/real_people.py", *(argv or sys.argv[1:])])
    previous.append(
        dict(
            command=command,
            commit=commit,
            trials=args.trials,
            dial_trials=args.dial_trials,
            cpus=os.cpu_count(),
            runs=record,
        )
    )
    path.write_text(json.dumps(dict(commands=previous), indent=2) + "\n")
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
