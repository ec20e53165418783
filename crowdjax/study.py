"""The simulated study (``crowdjax run``) and the MPC weight sweep (``crowdjax sweep``).

Host-side orchestration on top of :mod:`crowdjax.evaluate`: one batched call per predictor,
then tables (:mod:`crowdjax.tables`), statistics (:mod:`crowdjax.stats`), figures
(:mod:`crowdjax.plots`) and a report. Predictors are run one after another (never switched
inside ``vmap``); every predictor sees the same trial keys, so the comparison is paired.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.resources
import io
import itertools
import json
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.evaluate import StudyParams, condition_ids, evaluate, stack_weights
from crowdjax.predict import Predictor, get_predictor
from crowdjax.predict.sgan.checkpoint import atomic_write
from crowdjax.profiles import (
    Profile,
    describe,
    differences_markdown,
    get_profile,
    released_checkpoint,
)
from crowdjax.rollout import TrialConfig
from crowdjax.sim.scenarios import CONDITIONS

DEFAULT_PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")


def default_checkpoint() -> str:
    """The committed ETH model (as in the paper), wherever crowdjax is installed: the package's
    ``models/sgan_eth`` in a wheel (pyproject maps ``checkpoints/sgan_eth`` there), else the
    clone's ``checkpoints/sgan_eth`` beside the package (an editable install)."""
    package = Path(str(importlib.resources.files("crowdjax")))
    places = (package / "models" / "sgan_eth", package.parent / "checkpoints" / "sgan_eth")
    for place in places:
        if place.is_dir():
            return str(place)
    raise FileNotFoundError(
        f"the default S-GAN model sgan_eth (config.json, generator.msgpack, provenance.json) "
        f"is in neither {places[0]} (an installed wheel) nor {places[1]} (a clone); reinstall "
        "crowdjax from its repository (python -m pip install .) or pass --checkpoint DIR, e.g. "
        "a clone's checkpoints/sgan_eth"
    )


def profile_checkpoint(profile: Profile, checkpoint: str | None) -> str:
    """The S-GAN checkpoint of a study: ``checkpoint`` if given, else the profile's default
    (ours, or the authors' file for ``released``)."""
    if checkpoint is not None:
        found = checkpoint
    elif profile.checkpoint == "released":
        found = released_checkpoint()
    else:
        found = default_checkpoint()
    if not Path(found).exists():
        raise FileNotFoundError(f"S-GAN checkpoint not found: {found} (pass --checkpoint PATH)")
    return found


def build_predictor(name: str, profile: Profile, checkpoint: str | None) -> Predictor:
    """A predictor by name, configured as ``profile`` wires it; ``sgan-*`` loads a checkpoint
    (:func:`profile_checkpoint`)."""
    options = dict(profile.wiring(name).options)
    if name.startswith("sgan"):
        options["checkpoint"] = profile_checkpoint(profile, checkpoint)
    return get_predictor(name, **options)


def prepare(
    profile: Profile,
    predictors: Sequence[str],
    conditions: Sequence[str],
    num_trials: int,
    checkpoint: str | None,
) -> list[tuple[str, Predictor]]:
    """Check the whole request and build every predictor before any trial runs, so that a bad
    name, a missing checkpoint or an empty batch fails at once, not after hours of work."""
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    if not predictors:
        raise ValueError("no predictor given")
    condition_ids(conditions)
    return [(name, build_predictor(name, profile, checkpoint)) for name in predictors]


def load_weights_file(path: Path, profile: Profile) -> dict:
    """Weight settings per predictor from a JSON file ``{"chosen": {name: {field: value}}}``
    (what ``crowdjax sweep`` writes), as the profile's weight pytrees."""
    try:
        chosen = json.loads(Path(path).read_text())["chosen"]
    except (OSError, ValueError, KeyError) as error:
        raise ValueError(f"cannot read weights file {path}: {error}") from None
    settings = {}
    for name, values in chosen.items():
        kind = type(profile.wiring(name).weights)
        try:
            settings[name] = kind(**{k: float(v) for k, v in values.items()})
        except TypeError as error:
            raise ValueError(f"weights file {path}, predictor {name}: {error}") from None
    return settings


def weight_fields(weights) -> tuple[str, ...]:
    return tuple(field.name for field in dataclasses.fields(weights))


def weights_label(weights) -> str:
    return " ".join(
        f"{field}={float(getattr(weights, field)):g}" for field in weight_fields(weights)
    )


def trial_config(smoke: bool, timeout_seconds: float | None = None) -> TrialConfig:
    """The ``crowdjax`` profile's trial; ``smoke`` shortens trials to 8.8 s (just enough to
    reach the goal) for CI-sized runs."""
    profile = get_profile("crowdjax")
    config = profile.trial_config("cv", smoke)
    if timeout_seconds is not None:
        steps = round(timeout_seconds / config.world.dt / 4) * 4
        config = dataclasses.replace(
            config, world=dataclasses.replace(config.world, num_steps=steps)
        )
    return config


def study_params(profile: Profile) -> StudyParams:
    return StudyParams(scenario=profile.scenario, sim=profile.sim, cost=profile.cost)


def _snapshot(host: dict, config: TrialConfig) -> dict:
    """The scene figure's state of trial 0 of the first condition (from the batch's records)."""
    first = {key: value[0, 0, 0] for key, value in host.items() if key.startswith("snapshot_")}
    return dict(
        history=first["snapshot_history"][first["snapshot_history_valid"]],
        samples=first["snapshot_samples"],
        rollouts=first["snapshot_rollouts"],
        choice=int(first["snapshot_choice"]),
        valid=first["snapshot_agent_valid"],
        time=int(first["snapshot_step"]) * config.world.dt,
    )


def _evaluate_with_progress(
    name: str,
    predictor: Predictor,
    params,
    num_trials: int,
    conditions: Sequence[str],
    weights,
    config: TrialConfig,
    study: StudyParams,
    seed: int,
    progress: Callable[[str, int, int], None] | None,
    chunks: Path | None = None,
    request: str = "",
    memory_budget_bytes: int = 2 * 2**30,
) -> dict:
    """One predictor's batched trials as host arrays, reporting ``progress(name, done, total)``.

    With ``chunks`` (a folder), finished chunks are kept there under a digest of ``request``
    (a stable text naming everything else the result depends on: profile, predictor, weights),
    the sizes, the seed and the predictor's parameters (:class:`ChunkFolder`); a rerun of the
    same request after an interruption reuses them."""
    store = None
    if chunks is not None:
        digest = hashlib.sha256(
            repr((request, num_trials, tuple(conditions), seed, memory_budget_bytes)).encode()
            + b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(params))
        ).hexdigest()[:16]
        store = ChunkFolder(Path(chunks) / digest)
    done = [0]

    def on_chunk(count):
        done[0] += count
        if progress is not None:
            progress(name, done[0], num_trials)

    on_chunk(0)
    metrics = evaluate(
        predictor,
        params,
        num_trials,
        conditions,
        weights,
        config,
        study,
        seed,
        memory_budget_bytes=memory_budget_bytes,
        progress=on_chunk,
        store=store,
    )
    return tables.study_host_arrays(metrics)


class ChunkFolder:
    """Finished chunks of one batched request as ``.npz`` files (``BEGIN.npz``, the flattened
    leaves of the chunk's :class:`~crowdjax.metrics.TrialMetrics`), written atomically."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def load(self, begin: int, like):
        path = self.folder / f"{begin}.npz"
        if not path.exists():
            return None
        leaves, structure = jax.tree.flatten(like)
        with np.load(path) as stored:
            values = [stored[f"leaf{i}"] for i in range(len(leaves))]
        if any(v.shape != leaf.shape or v.dtype != leaf.dtype for v, leaf in zip(values, leaves)):
            return None  # another request's file: recompute
        return jax.tree.unflatten(structure, [jax.numpy.asarray(v) for v in values])

    def save(self, begin: int, result) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        leaves = jax.device_get(jax.tree.leaves(result))
        buffer = io.BytesIO()
        np.savez(buffer, **{f"leaf{i}": np.asarray(v) for i, v in enumerate(leaves)})
        atomic_write(self.folder / f"{begin}.npz", buffer.getvalue())


def _request(profile: Profile, name: str, smoke: bool, labels) -> str:
    """A stable text of what a batched request depends on beyond sizes, seed and parameters."""
    return repr((describe(profile), name, smoke, list(labels)))


def chunks_folder(out: Path) -> Path:
    """Where a study writing into ``out`` keeps its finished chunks until it completes."""
    return out.parent / f".{out.name}.chunks"


RESULT_MARKERS = ("report.md", "trials.csv", "sweep.csv", "chosen_weights.json")


def check_output_folder(out: Path, overwrite: bool) -> None:
    """Refuse, before any work, a folder that already holds results (unless ``overwrite``) or
    a file in the way."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    found = [name for name in RESULT_MARKERS if (out / name).exists()]
    if found and not overwrite:
        raise ValueError(
            f"--out {out} already holds results ({found[0]}); pass --overwrite or another --out"
        )


@contextlib.contextmanager
def results_folder(out: Path, overwrite: bool):
    """Write into a fresh hidden folder beside ``out`` and put it in place only when every
    file is written: a complete folder appears, or nothing (an interrupted or failed run leaves
    the old results as they were)."""
    check_output_folder(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        out.replace(old / "results")
        partial.replace(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        partial.replace(out)


def run_study(
    out: Path,
    conditions: Sequence[str] = CONDITIONS,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 100,
    seed: int = 0,
    checkpoint: str | None = None,
    smoke: bool = False,
    weights_override: dict | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    profile: Profile | str = "crowdjax",
    weights_file: Path | None = None,
    overwrite: bool = False,
    memory_budget_bytes: int = 2 * 2**30,
) -> dict[str, pd.DataFrame]:
    """Run every predictor on ``num_trials`` trials of every condition; write the outputs.

    Weights: the profile's committed setting per predictor, replaced by ``weights_file``'s,
    replaced by ``weights_override``'s. Files in ``out``: ``trials.csv``, ``summary.csv``,
    ``tests.csv``, ``correlations.csv``, ``table_prediction.md``, ``table_navigation.md``,
    ``online_multistep.csv`` and the figures ``online_multistep.png``, ``safety_vs_time.png``,
    ``error_vs_distance.png``, ``error_vs_navigation.png``, ``scene_snapshot.png``, and
    ``report.md``; they appear together when the run ends (:func:`results_folder`). Finished
    chunks are kept beside ``out`` (:func:`chunks_folder`) until then, so an interrupted run,
    rerun with the same arguments, resumes where it stopped with the same tables.
    """
    profile = get_profile(profile) if isinstance(profile, str) else profile
    final = Path(out)
    check_output_folder(final, overwrite)
    study = study_params(profile)
    from_file = load_weights_file(weights_file, profile) if weights_file else {}
    chosen = {**from_file, **(weights_override or {})}
    trial_frames, multistep_frames, distance_frames, snapshots, used = [], [], [], {}, {}
    timeout = profile.world.timeout
    for name, predictor in prepare(profile, predictors, conditions, num_trials, checkpoint):
        config = profile.trial_config(name, smoke)
        timeout = config.world.timeout
        params = predictor.init(jax.random.key(seed))
        weights = chosen.get(name, profile.wiring(name).weights)
        used[name] = weights
        host = _evaluate_with_progress(
            name,
            predictor,
            params,
            num_trials,
            conditions,
            stack_weights([weights]),
            config,
            study,
            seed,
            progress,
            chunks=chunks_folder(final),
            request=_request(profile, name, smoke, [weights_label(weights)]),
            memory_budget_bytes=memory_budget_bytes,
        )
        trial_frames.append(tables.trials_frame(host, name, conditions, [weights_label(weights)]))
        multistep_frames.append(tables.online_multistep_frame(host, name, conditions))
        distance_frames.append(tables.distance_error_frame(host, name, conditions))
        snapshots[name] = _snapshot(host, config)
        if not host["finite"].all():
            raise FloatingPointError(
                f"{name}: non-finite state in {int((~host['finite']).sum())} trials"
            )
    trials = pd.concat(trial_frames, ignore_index=True)
    summary = tables.summary_frame(trials, seed=seed)
    test_metrics = ["safety", "time_to_goal", "path_length", "ade", "fde", "ade_mpc"]
    tests = tables.pairwise_tests_frame(
        trials,
        test_metrics,
        timeout,
        tables.BINARY_TEST_METRICS,
        tables.DISTRIBUTION_TEST_METRICS,
    )
    correlations = tables.correlation_frame(trials)
    multistep = pd.concat(multistep_frames, ignore_index=True)
    distance = pd.concat(distance_frames, ignore_index=True)

    with results_folder(final, overwrite) as out:
        report = _write_study(
            out,
            trials,
            summary,
            tests,
            correlations,
            multistep,
            distance,
            snapshots,
            used,
            num_trials,
            seed,
            profile,
            timeout,
            weights_file,
        )
    shutil.rmtree(chunks_folder(final), ignore_errors=True)
    return dict(
        trials=trials, summary=summary, tests=tests, correlations=correlations, report=report
    )


def _write_study(
    out,
    trials,
    summary,
    tests,
    correlations,
    multistep,
    distance,
    snapshots,
    used,
    num_trials,
    seed,
    profile,
    timeout,
    weights_file,
) -> str:
    """Every file of a study into ``out``; returns the report's text."""
    trials.to_csv(out / "trials.csv", index=False)
    summary.to_csv(out / "summary.csv", index=False)
    tests.to_csv(out / "tests.csv", index=False)
    correlations.to_csv(out / "correlations.csv", index=False)
    multistep.to_csv(out / "online_multistep.csv", index=False)
    prediction_md = tables.to_markdown(tables.prediction_table(summary))
    navigation_md = tables.to_markdown(tables.navigation_table(summary))
    (out / "table_prediction.md").write_text(
        "# Online prediction error (Table I)\n\n" + prediction_md
    )
    (out / "table_navigation.md").write_text("# Navigation\n\n" + navigation_md)
    plots.online_multistep(multistep, out / "online_multistep.png")
    plots.safety_vs_time(trials, out / "safety_vs_time.png", timeout)
    plots.error_vs_distance(distance, out / "error_vs_distance.png")
    plots.error_vs_navigation(trials, out / "error_vs_navigation.png")
    plots.scene_snapshot(snapshots, out / "scene_snapshot.png")
    report = write_report(
        out,
        summary,
        tests,
        correlations,
        used,
        num_trials,
        seed,
        profile,
        timeout,
        prediction_md,
        navigation_md,
        weights_file,
    )
    return report


def _best_per_condition(summary: pd.DataFrame) -> list[str]:
    """``condition: Safety best X (m), Time best Y (s)`` for the H2 line."""
    parts = []
    for condition, part in summary.groupby("condition", sort=False):
        safest = part.loc[part.safety.idxmax()]
        text = f"{condition}: Safety {safest.predictor} ({safest.safety:.2f} m)"
        if part.time_to_goal.notna().any():
            fastest = part.loc[part.time_to_goal.idxmin()]
            text += f", Time {fastest.predictor} ({fastest.time_to_goal:.2f} s)"
        else:
            text += ", no trial reached the goal"
        parts.append(text)
    return parts


def _hypotheses(
    summary: pd.DataFrame, tests: pd.DataFrame, correlations: pd.DataFrame, alpha: float = 0.05
) -> list[str]:
    """A short reading of H1-H3 from the numbers (no judgement beyond the tests)."""
    lines = []

    def significant(frame):
        return frame[frame["mannwhitney_p_holm"] < alpha]

    if {"cv", "sgan-20"} <= set(summary.predictor):
        for condition, part in summary.groupby("condition", sort=False):
            ade = part.set_index("predictor")["ade"]
            row = tests[
                (tests.condition == condition)
                & (tests.metric == "ade")
                & (tests["first"].isin(["cv", "sgan-20"]))
                & (tests["second"].isin(["cv", "sgan-20"]))
            ]
            p = float(row["mannwhitney_p_holm"].iloc[0]) if len(row) else np.nan
            better = "lower" if ade["sgan-20"] < ade["cv"] else "higher"
            lines.append(
                f"- H1, {condition}: S-GAN-20's online ADE over its full horizon ({ade['sgan-20']:.3f} m) is "
                f"{better} than CV's ({ade['cv']:.3f} m); Holm-corrected U-test "
                f"p = {p:.3g}."
            )
    else:
        lines.append("- H1: needs both `cv` and `sgan-20`.")
    tests = tests[tests.test == "rank"] if "test" in tests else tests
    navigation = tests[tests.metric.isin(["safety", "time_to_goal"])]
    hits = significant(navigation)
    lines.append(
        f"- H2: {len(hits)} of {len(navigation)} pairwise Safety / Time-to-goal comparisons are "
        f"significant after Holm correction (alpha {alpha}). Best mean per condition: "
        + "; ".join(_best_per_condition(summary))
        + "."
    )
    pooled = correlations[correlations.predictor == "all"]
    lines.append(
        "- H3 (Spearman, per-trial ADE vs navigation, pooled over predictors): "
        + "; ".join(
            f"{r.condition} {r.target} rho = {r.spearman_rho:.2f} (p = {r.p:.2g}, n = {r.n})"
            for _, r in pooled.iterrows()
        )
        + "."
    )
    return lines


def write_report(
    out: Path,
    summary,
    tests,
    correlations,
    weights: dict,
    num_trials: int,
    seed: int,
    profile: Profile,
    timeout: float,
    prediction_md: str,
    navigation_md: str,
    weights_file: Path | None = None,
) -> str:
    """``report.md``: tables, figures and the reading of H1-H3."""
    weight_lines = "\n".join(f"- `{name}`: {weights_label(w)}" for name, w in weights.items())
    source = f"from `{Path(weights_file).name}`" if weights_file else "the profile's committed"
    rates = tests[tests.test == "mcnemar"]
    rate_rows = rates[
        [
            "condition",
            "metric",
            "first",
            "second",
            "mean_first",
            "mean_second",
            "mcnemar_b",
            "mcnemar_c",
            "rate_difference",
            "p_holm",
        ]
    ]
    spread = tests[tests.test == "ks"][
        ["condition", "metric", "first", "second", "ks_statistic", "p_holm"]
    ]
    tests = tests[tests.test == "rank"]
    significant = tests[tests["mannwhitney_p_holm"] < 0.05]
    shown = significant[
        [
            "condition",
            "metric",
            "first",
            "second",
            "mean_first",
            "mean_second",
            "mannwhitney_p_holm",
            "wilcoxon_p_holm",
            "rank_biserial",
        ]
    ]
    text = f"""# crowdjax study report

Profile `{profile.name}`: {profile.summary}. {num_trials} trials per condition and
predictor, seed {seed}, time limit {timeout:.0f} s, the same trial keys (scenes and noise) for
every predictor. Weights per predictor ({source} setting):

{weight_lines}

How this profile differs from the others (generated from the profile definitions,
`crowdjax.profiles`):

{differences_markdown()}

## Reading of the hypotheses

{chr(10).join(_hypotheses(summary, tests, correlations))}

## Online prediction error (Table I)

Min over samples ("min") and mean over samples ("mean"), 95 % bootstrap intervals.

{prediction_md}
![online multistep error](online_multistep.png)

## Navigation

Safety = min robot-human distance minus both radii, every trial; Time to goal over successful
trials; 95 % bootstrap intervals.

{navigation_md}
![safety vs time](safety_vs_time.png)

## Significant pairwise differences (Holm-corrected Mann-Whitney p < 0.05)

{tables.to_markdown(shown) if len(shown) else "None."}

All tests: `tests.csv`. A trial that did not reach the goal enters the Time-to-goal tests with
the time limit (the worst value); Safety enters for every trial.

## Success and collision rates (exact McNemar on the paired trials)

`mcnemar_b`: trials where only `first` had the event; `mcnemar_c`: only `second`; Holm over
this family.

{tables.to_markdown(rate_rows) if len(rate_rows) else "None."}

## Distributions (two-sample Kolmogorov-Smirnov; Holm over this family)

Means can tie where distributions do not: the Safety quantiles and the fraction of trials
closer than 0.2 m are in `summary.csv` (`safety_q05`, `safety_q50`, `safety_q95`,
`safety_below`).

{tables.to_markdown(spread) if len(spread) else "None."}

## Prediction error and navigation (H3)

![error vs navigation](error_vs_navigation.png)
![error vs distance](error_vs_distance.png)

{tables.to_markdown(correlations)}

## One scene, every predictor

![scene snapshot](scene_snapshot.png)
"""
    (Path(out) / "report.md").write_text(text)
    return text


# --- the weight sweep ----------------------------------------------------------------------------

DEFAULT_GRID = dict(
    goal=(1.0,),
    danger=(4.0, 16.0, 64.0),
    personal_space=(0.0, 0.1, 0.4),
    consistency=(0.0, 1.0, 4.0, 16.0),
)
RELEASED_GRID = dict(
    q_goal=(1.0, 5.0, 25.0),
    q_obs=(0.2, 1.0, 5.0),
    q_wind=(0.0, 5.0, 25.0),
)


def weight_grid(grid: dict, base) -> list:
    """Every combination of the values in ``grid`` (field -> values); the fields ``grid`` does
    not name keep ``base``'s value (a weights pytree of the profile's controller)."""
    unknown = [field for field in grid if field not in weight_fields(base)]
    if unknown:
        raise ValueError(
            f"unknown weight {unknown[0]!r} for {type(base).__name__}; expected some of "
            f"{', '.join(weight_fields(base))}"
        )
    fields = list(grid)
    return [
        base.replace(**dict(zip(fields, map(float, combination))))
        for combination in itertools.product(*(grid[field] for field in fields))
    ]


def grid_edges(grid: dict, chosen) -> list[str]:
    """The swept fields (two or more values) whose chosen value is the grid's smallest or
    largest: where the grid should be extended."""
    edges = []
    for field, values in grid.items():
        value = float(getattr(chosen, field))
        if len(values) > 1 and value in (min(values), max(values)):
            # 0 is the edge of what a weight can be (the term off), not of the grid.
            edges.append(
                f"{field}={value:g}" + (" (term off: weights are >= 0)" if value == 0 else "")
            )
    return edges


def pareto_mask(safety: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Settings not dominated by another (higher-or-equal Safety and lower-or-equal time, one
    strictly)."""
    mask = np.ones(len(safety), bool)
    for i in range(len(safety)):
        dominated = (
            (safety >= safety[i]) & (time <= time[i]) & ((safety > safety[i]) | (time < time[i]))
        )
        mask[i] = not dominated.any()
    return mask


def rank_settings(frame: pd.DataFrame, num_trials: int) -> pd.DataFrame:
    """The eligible settings, best first: the balanced choice over conditions.

    Pooled over conditions, a setting is eligible when its success rate is within one point of
    the best and its collision rate within two standard errors of the lowest (``2 sqrt(p (1 -
    p) / n)``, ``n`` the pooled trials; at least one point), so a rate difference the trials
    cannot resolve does not decide; eligible settings are ordered by the rank of Safety (high)
    plus the rank of Time to goal (low)."""
    pooled = frame.groupby("weights", sort=False).agg(
        safety=("safety", "mean"),
        time_to_goal=("time_to_goal", "mean"),
        collision_rate=("collision_rate", "mean"),
        success_rate=("success_rate", "mean"),
    )
    trials = num_trials * frame.condition.nunique()
    lowest = pooled.collision_rate.min()
    tolerance = max(0.01, 2 * np.sqrt(max(lowest * (1 - lowest), 1 / trials) / trials))
    pooled = pooled[pooled.success_rate >= pooled.success_rate.max() - 0.01]
    pooled = pooled[pooled.collision_rate <= lowest + tolerance]
    score = pooled.safety.rank(ascending=False) + pooled.time_to_goal.rank(ascending=True)
    return pooled.assign(score=score).sort_values("score", kind="stable")


def choose_setting(frame: pd.DataFrame, num_trials: int = 1) -> pd.Series:
    """The first of :func:`rank_settings`."""
    return rank_settings(frame, num_trials).iloc[0]


def _sweep_summary(host: dict, name: str, conditions, labels, timeout: float) -> pd.DataFrame:
    """Per condition and setting: mean Safety, Time to goal (failures at the time limit),
    success and collision rates, ADE."""
    trials = tables.trials_frame(host, name, conditions, labels)
    summary = (
        trials.groupby(["condition", "predictor", "weights"], sort=False)
        .agg(
            safety=("safety", "mean"),
            time_to_goal=("time_to_goal", "mean"),
            success_rate=("success", "mean"),
            collision_rate=("collision", "mean"),
            ade=("ade", "mean"),
        )
        .reset_index()
    )
    summary["time_to_goal"] = summary["time_to_goal"].fillna(timeout)
    return summary


def run_sweep(
    out: Path,
    conditions: Sequence[str] = CONDITIONS,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 20,
    grid: dict | None = None,
    seed: int = 1,
    checkpoint: str | None = None,
    smoke: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    profile: Profile | str = "crowdjax",
    confirm_seed: int | None = None,
    finalists_count: int = 3,
    overwrite: bool = False,
) -> pd.DataFrame:
    """Every weight setting of ``grid`` for every predictor and condition, one batched call per
    predictor. With ``confirm_seed``, the ``finalists_count`` best settings of ``seed`` run again
    on fresh trials (``confirm_seed``) and the choice is made there (both reported). Writes ``sweep.csv``, ``sweep.md``, ``pareto.png`` and ``chosen_weights.json``
    (``crowdjax run --weights-file`` reads it). The default grid is :data:`DEFAULT_GRID` for
    the ``crowdjax`` profile and :data:`RELEASED_GRID` for ``released``."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    grid = grid or (DEFAULT_GRID if profile.name == "crowdjax" else RELEASED_GRID)
    final = Path(out)
    check_output_folder(final, overwrite)
    study = study_params(profile)
    frames, confirm_frames, chosen, edges, confirmations = [], [], {}, {}, {}
    for name, predictor in prepare(profile, predictors, conditions, num_trials, checkpoint):
        config = profile.trial_config(name, smoke)
        settings = weight_grid(grid, profile.wiring(name).weights)
        labels = [weights_label(w) for w in settings]
        params = predictor.init(jax.random.key(seed))
        host = _evaluate_with_progress(
            name,
            predictor,
            params,
            num_trials,
            conditions,
            stack_weights(settings),
            config,
            study,
            seed,
            progress,
            chunks=chunks_folder(final),
            request=_request(profile, name, smoke, labels),
        )
        summary = _sweep_summary(host, name, conditions, labels, config.world.timeout)
        summary["seed"] = seed
        ranking = rank_settings(summary, num_trials)
        best = ranking.iloc[0]
        if confirm_seed is not None:
            finalists = list(ranking.index[:finalists_count])
            picked = [settings[labels.index(label)] for label in finalists]
            host = _evaluate_with_progress(
                f"{name} (confirm)",
                predictor,
                params,
                num_trials,
                conditions,
                stack_weights(picked),
                config,
                study,
                confirm_seed,
                progress,
                chunks=chunks_folder(final),
                request=_request(profile, name, smoke, finalists),
            )
            confirm = _sweep_summary(host, name, conditions, finalists, config.world.timeout)
            confirm["seed"] = confirm_seed
            best = choose_setting(confirm, num_trials)
            confirmations[name] = (ranking.index[0], best.name)
            confirm["chosen"] = confirm["weights"] == best.name
            confirm["pareto"] = False
            confirm_frames.append(confirm)
        chosen[name] = settings[labels.index(best.name)]
        edges[name] = grid_edges(grid, chosen[name])
        summary["chosen"] = summary["weights"] == best.name
        summary["pareto"] = False
        for condition in conditions:
            rows = summary.condition == condition
            summary.loc[rows, "pareto"] = pareto_mask(
                summary.loc[rows, "safety"].to_numpy(), summary.loc[rows, "time_to_goal"].to_numpy()
            )
        frames.append(summary)
    sweep = pd.concat(frames + confirm_frames, ignore_index=True)
    with results_folder(final, overwrite) as out:
        sweep.to_csv(out / "sweep.csv", index=False)
        confirm_lines = "\n".join(
            f"- `{name}`: best on seed {seed} `{first}`; chosen on seed {confirm_seed} among the "
            f"{finalists_count} best: `{final}`" + (" (the same)" if first == final else "")
            for name, (first, final) in confirmations.items()
        )
        edge_lines = "\n".join(
            f"- `{name}`: chosen value on the grid's edge for {', '.join(found)}"
            for name, found in edges.items()
            if found
        )
        (out / "sweep.md").write_text(
            f"# MPC weight sweep (profile `{profile.name}`)\n\n"
            + (
                edge_lines + "\n\n"
                if edge_lines
                else "Every chosen value lies inside its grid.\n\n"
            )
            + (confirm_lines + "\n\n" if confirm_lines else "")
            + tables.to_markdown(sweep)
        )
        plots.pareto_front(sweep, out / "pareto.png")
        document = dict(
            note=(
                f"chosen by `crowdjax sweep --profile {profile.name}` ({num_trials} trials per "
                f"condition and setting, seed {seed}, conditions {', '.join(conditions)}, "
                f"predictors {', '.join(chosen)})"
            ),
            profile=profile.name,
            confirm_seed=confirm_seed,
            edges={name: found for name, found in edges.items()},
            chosen={
                name: {field: float(getattr(w, field)) for field in weight_fields(w)}
                for name, w in chosen.items()
            },
        )
        atomic_write(out / "chosen_weights.json", (json.dumps(document, indent=2) + "\n").encode())
    shutil.rmtree(chunks_folder(final), ignore_errors=True)
    return sweep
