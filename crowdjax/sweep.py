"""The weight sweep (``crowdjax sweep``): every setting of a grid for every predictor and
condition, one batched call per predictor and program (:mod:`crowdjax.study`), and the balanced
choice among the settings (:func:`rank_settings`).

The grid follows each predictor's controller (:class:`crowdjax.mpc.controller.Controller`): its
fields are the fields of that controller's weight pytree, whatever its type; only the fields
named vary and every other one keeps the wiring's value. With no field named, the controller's
``default_grid`` is swept. ``predictor.OPTION`` names a numeric factory option of the
predictors: where the predictor's ``params`` hold the option (``{OPTION: ()}``, as the oracle
dial's ``level``) every value runs in the one compiled program of the weights
(``Predictor.per_setting_params``), otherwise each value is a program of its own (the predictor
rebuilt with it).

A sweep computes what its ranking needs: each predictor that takes a ``pred_len`` decodes only
the prediction steps the closed loop reads (:func:`planning_steps`) unless ``full_horizon``, and
its online errors are those at the MPC's horizon (``ade_mpc``, ``fde_mpc``); the full-horizon
errors (``ade``, ``fde``, ``ade_full``, ``fde_full``) need the predictor's whole horizon and are
reported only with ``full_horizon``.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import json
import math
import shutil
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.io import atomic_write, check_output_folder, results_folder
from crowdjax.predict import PREDICTORS, Predictor
from crowdjax.profiles import Profile
from crowdjax.report import weight_fields, weights_label
from crowdjax.request import Batch, Request, build_predictor, prepare
from crowdjax.rollout import TrialConfig
from crowdjax.study import announce, arms, evaluate_settings

OPTION_PREFIX = "predictor."  # a grid field ``predictor.OPTION``: a predictor factory option
# Online errors of a sweep: at the MPC's horizon always, over the full horizon when asked for.
HORIZON_ERRORS = ("ade_mpc", "fde_mpc")
FULL_HORIZON_ERRORS = ("ade", "fde", "ade_full", "fde_full")


def weight_grid(grid: dict, base) -> list:
    """Every combination of the values in ``grid`` (field -> values); the fields ``grid`` does
    not name keep ``base``'s value (a weights pytree of the profile's controller)."""
    unknown = [field for field in grid if field not in weight_fields(base)]
    if unknown:
        raise ValueError(
            f"unknown weight {unknown[0]!r} for {type(base).__name__}; expected some of "
            f"{', '.join(weight_fields(base))}"
        )
    repeated = [field for field, values in grid.items() if len(set(values)) != len(values)]
    if repeated:
        raise ValueError(f"grid values of {repeated[0]!r} repeat: {grid[repeated[0]]}")
    fields = list(grid)
    return [
        base.replace(**dict(zip(fields, map(float, combination))))
        for combination in itertools.product(*(grid[field] for field in fields))
    ]


# --- what a sweep varies, per predictor -------------------------------------------------------


class Setting(NamedTuple):
    """One setting of a predictor's grid: the controller's weights and the swept options."""

    weights: Any  # a weights pytree of the predictor's controller
    options: tuple[tuple[str, float], ...] = ()  # (option, value) of the swept factory options


def setting_label(setting: Setting) -> str:
    """``field=value ... predictor.option=value ...``: the setting's name in the tables."""
    options = " ".join(f"{OPTION_PREFIX}{k}={float(v):g}" for k, v in setting.options)
    return weights_label(setting.weights) + (f" {options}" if options else "")


@dataclasses.dataclass(frozen=True)
class PredictorGrid:
    """What a sweep varies for one predictor (:func:`predictor_grid`)."""

    name: str
    controller: str  # the controller's name
    weights: dict  # weight field -> values (the fields named, or the controller's default grid)
    options: dict  # predictor factory option -> values (numbers as the factory takes them)

    def settings(self, base) -> list[Setting]:
        """Every combination, options outermost (``base``: the wiring's weights)."""
        grids = weight_grid(self.weights, base)
        names = list(self.options)
        return [
            Setting(weights, tuple(zip(names, values)))
            for values in itertools.product(*(self.options[n] for n in names))
            for weights in grids
        ]


def split_grid(grid: Mapping[str, Sequence[float]] | None) -> tuple[dict, dict]:
    """``grid`` as (weight field -> values, predictor option -> values)."""
    weights, options = {}, {}
    for field, values in (grid or {}).items():
        if field.startswith(OPTION_PREFIX):
            options[field[len(OPTION_PREFIX) :]] = tuple(values)
        else:
            weights[field] = tuple(values)
    return weights, options


def predictor_grid(profile: Profile, name: str, grid: Mapping | None) -> PredictorGrid:
    """Predictor ``name``'s grid in ``profile``: the fields of ``grid`` (weight fields of the
    predictor's controller, ``predictor.OPTION`` factory options), or with none named the
    controller's ``default_grid``. A field the controller's weights lack, an option the
    predictor's factory lacks or takes no number for, or no field and no default grid: a
    one-line ValueError."""
    wiring = profile.wiring(name)
    controller, fields = wiring.controller, weight_fields(wiring.weights)
    weights, options = split_grid(grid)
    for field in weights:
        if field not in fields:
            raise ValueError(
                f"{field!r} is not a weight of controller {controller.name!r} (predictor "
                f"{name!r}, {type(wiring.weights).__name__}): its fields are {', '.join(fields)}"
                f"; a predictor option is {OPTION_PREFIX}OPTION"
            )
    if not weights and not options:
        default = getattr(controller, "default_grid", ())
        if not default:
            raise ValueError(
                f"controller {controller.name!r} (predictor {name!r}) has no default grid: name "
                f"the fields to sweep with --grid FIELD=V1,V2 (its fields: {', '.join(fields)})"
            )
        weights = {field: tuple(values) for field, values in default}
    factory = PREDICTORS.get(name)
    options = {option: _option_values(name, factory, option, v) for option, v in options.items()}
    return PredictorGrid(name, controller.name, weights, options)


def _option_values(name: str, factory, option: str, values) -> tuple:
    """``values`` of a numeric factory option, as the factory takes them (integers for an
    integer option), or a ValueError naming the predictor's numeric options."""
    parameters = inspect.signature(factory).parameters
    numeric = [key for key, p in parameters.items() if _number_kind(p) is not None]
    if option not in parameters:
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
            return tuple(float(v) for v in values)
        raise ValueError(
            f"predictor {name!r} has no option {option!r}; its numeric options: "
            f"{', '.join(numeric) or 'none'}"
        )
    kind = _number_kind(parameters[option])
    if kind is None:
        raise ValueError(
            f"option {option!r} of predictor {name!r} is not a number; its numeric options: "
            f"{', '.join(numeric) or 'none'}"
        )
    if kind is int and any(not float(v).is_integer() for v in values):
        raise ValueError(f"option {option!r} of predictor {name!r} takes integers, got {values}")
    return tuple(kind(v) for v in values)


def _number_kind(parameter: inspect.Parameter) -> type | None:
    """``int`` or ``float`` for a factory parameter that takes a number (by its default, else
    its annotation), None otherwise."""
    default = parameter.default
    if isinstance(default, bool):
        return None
    if isinstance(default, int | float):
        return type(default)
    annotation = str(parameter.annotation)
    if default is None or default is inspect.Parameter.empty:
        if "float" in annotation:
            return float
        if "int" in annotation.replace("Checkpoint", ""):
            return int
    return None


def planning_steps(config: TrialConfig) -> int:
    """Prediction-grid steps the closed loop reads of each prediction.

    A prediction made at control step ``s`` serves the control steps ``s .. s + n - 1`` (``n``
    control steps per prediction), each of which reads it at its controller's rollout times
    after that step (:func:`crowdjax.predict.resample.resample_samples`, linear between grid
    steps): the latest is ``(n - 1) dt + t_H``. The online errors at the MPC's horizon read
    ``mpc_horizon`` steps. For the ``crowdjax`` profile: ``(3 · 0.1 + 1.0) / 0.4`` -> 4 steps
    (1.6 s; 3 steps, the MPC's 1.0 s horizon, would clamp the 1.3 s reads of the last control
    step before the next prediction)."""
    latest = (config.steps_per_prediction - 1) * config.world.dt + max(
        config.controller.rollout_times
    )
    return max(math.ceil(latest / config.grid_seconds - 1e-9), config.mpc_horizon)


def takes_option(name: str, option: str) -> bool:
    """Whether predictor ``name``'s factory takes ``option``."""
    parameters = inspect.signature(PREDICTORS.get(name)).parameters
    return option in parameters or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()
    )


def rewired(profile: Profile, name: str, **options) -> Profile:
    """``profile`` with predictor ``name`` built with ``options`` besides its wiring's."""
    wiring = profile.wiring(name)
    wiring = dataclasses.replace(wiring, options=tuple((dict(wiring.options) | options).items()))
    predictors = tuple((n, wiring if n == name else w) for n, w in profile.predictors)
    if not profile.listed(name):
        predictors += ((name, wiring),)
    return dataclasses.replace(profile, predictors=predictors)


class Program(NamedTuple):
    """One compiled program of a predictor's sweep and the settings it runs."""

    batch: Batch  # its profile builds the predictor of the program
    predictor: Predictor
    params: Any  # (W, ...) leaves where ``predictor.per_setting_params``
    indices: tuple[int, ...]  # the settings it runs, indices into the predictor's settings
    weights: list  # their weights
    suffix: str = ""  # what the progress label adds: the rebuilt options' values

    def label(self, label: str) -> str:
        return f"{label} ({self.suffix})" if self.suffix else label


def parameter_options(batch: Batch, name: str, predictor: Predictor, options, seed: int):
    """The swept ``options`` the predictor's ``params`` hold: ``params`` is a mapping with the
    option's name whose value is the factory's (checked by building with another value), and
    the predictor runs every condition with its own parameters (no leave-one-out checkpoint)."""
    if any(batch.checkpoint_for(predictor, c) is not None for c in batch.conditions):
        return ()
    params = batch.params(predictor, seed)
    if not isinstance(params, Mapping):
        return ()
    held = []
    for option, values in options.items():
        if option not in params or np.shape(params[option]) != ():
            continue
        current = float(params[option])
        probe = next((v for v in values if not np.isclose(float(v), current)), current + 1.0)
        built = build_predictor(name, rewired(batch.profile, name, **{option: probe}), None)
        if np.isclose(float(batch.params(built, seed)[option]), float(probe)):
            held.append(option)
    return tuple(held)


def programs(
    batch: Batch,
    name: str,
    predictor: Predictor,
    settings: list[Setting],
    held: tuple[str, ...],
    checkpoint: str | None,
    seed: int,
) -> list[Program]:
    """The compiled programs of ``settings``: one per combination of the swept options the
    predictor's params do not hold (``held``: :func:`parameter_options`), the held ones on the
    weight axis of it (``per_setting_params``)."""
    groups: dict[tuple, list[int]] = {}
    for index, setting in enumerate(settings):
        rebuilt = tuple((k, v) for k, v in setting.options if k not in held)
        groups.setdefault(rebuilt, []).append(index)
    found = []
    for rebuilt, indices in groups.items():
        group_batch, group_predictor = batch, predictor
        if rebuilt:
            profile = rewired(batch.profile, name, **dict(rebuilt))
            group_batch = dataclasses.replace(batch, profile=profile)
            group_predictor = build_predictor(name, profile, checkpoint)
        params = batch.params(group_predictor, seed, checkpoint)
        if held:
            per_setting = []
            for index in indices:
                values = dict(settings[index].options)
                per_setting.append(
                    {
                        **params,
                        **{k: jnp.asarray(values[k], jnp.asarray(params[k]).dtype) for k in held},
                    }
                )
            params = jax.tree.map(lambda *leaves: jnp.stack(leaves), *per_setting)
            group_predictor = group_predictor._replace(per_setting_params=True)
        weights = [settings[index].weights for index in indices]
        suffix = " ".join(f"{k}={float(v):g}" for k, v in rebuilt)
        found.append(Program(group_batch, group_predictor, params, tuple(indices), weights, suffix))
    return found


def evaluate_programs(found: list[Program], name: str, seed: int, label: str | None = None) -> dict:
    """Host arrays ``(C, W, B)`` of every setting, in the settings' order."""
    hosts, order = [], []
    for program in found:
        hosts.append(
            evaluate_settings(
                program.batch,
                name,
                program.predictor,
                program.params,
                program.weights,
                seed,
                program.label(label or name),
            )
        )
        order += program.indices
    where = np.argsort(order)
    # Per-step arrays of programs that predict different numbers of steps (a swept pred_len)
    # do not stack; the sweep's summary reads none of them.
    keys = [k for k in hosts[0] if len({h[k].shape[2:] for h in hosts}) == 1]
    return {key: np.concatenate([h[key] for h in hosts], axis=1)[:, where] for key in keys}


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
    the best and its collision rate within two standard errors of the lowest among those
    (``2 sqrt(p (1 - p) / n)``, ``n`` the pooled trials; at least one point), so a rate
    difference the trials cannot resolve does not decide, and a setting that never reaches the
    goal cannot set the collision bar (one that stands still never collides): at least one
    setting is always eligible. Eligible settings are ordered by the rank of Safety (high) plus
    the rank of Time to goal (low)."""
    pooled = frame.groupby("weights", sort=False).agg(
        safety=("safety", "mean"),
        time_to_goal=("time_to_goal", "mean"),
        collision_rate=("collision_rate", "mean"),
        success_rate=("success_rate", "mean"),
    )
    trials = num_trials * frame.condition.nunique()
    pooled = pooled[pooled.success_rate >= pooled.success_rate.max() - 0.01]
    lowest = pooled.collision_rate.min()
    tolerance = max(0.01, 2 * np.sqrt(max(lowest * (1 - lowest), 1 / trials) / trials))
    pooled = pooled[pooled.collision_rate <= lowest + tolerance]
    score = pooled.safety.rank(ascending=False) + pooled.time_to_goal.rank(ascending=True)
    return pooled.assign(score=score).sort_values("score", kind="stable")


def choose_setting(frame: pd.DataFrame, num_trials: int = 1) -> pd.Series:
    """The first of :func:`rank_settings`."""
    return rank_settings(frame, num_trials).iloc[0]


class Choice(NamedTuple):
    """One predictor's sweep and its choice."""

    summary: pd.DataFrame  # per condition and setting of the grid, on the sweep's seed
    confirm: pd.DataFrame | None  # the finalists rerun on the confirmation seed, if any
    weights: Any  # the chosen setting (a weights pytree of the predictor's controller)
    first: str  # the label of the best setting on the sweep's seed
    edges: list[str]  # :func:`grid_edges` of the choice
    options: tuple[tuple[str, float], ...] = ()  # the chosen values of the swept options
    plan: PredictorPlan | None = None  # how it was swept


@dataclasses.dataclass(frozen=True)
class PredictorPlan:
    """How one predictor is swept: its grid, the batch whose profile builds it (truncated to
    the planning steps), the options its params hold, and the steps it decodes."""

    grid: PredictorGrid
    batch: Batch
    predictor: Predictor
    held: tuple[str, ...]  # swept options held in params: one program for all their values
    steps: int  # prediction steps it decodes
    full_steps: int  # prediction steps as the profile builds it
    checkpoint: str | None

    def settings(self) -> list[Setting]:
        return self.grid.settings(self.batch.profile.wiring(self.grid.name).weights)

    def programs(self, settings: list[Setting], seed: int) -> list[Program]:
        return programs(
            self.batch,
            self.grid.name,
            self.predictor,
            settings,
            self.held,
            self.checkpoint,
            seed,
        )

    def compiled(self) -> str:
        """What sweep.csv and sweep.md say of the swept options' programs."""
        rebuilt = [o for o in self.grid.options if o not in self.held]
        held = ", ".join(f"{OPTION_PREFIX}{o}" for o in self.held)
        if not self.grid.options:
            return "one program"
        if not rebuilt:
            return f"one program ({held} a parameter)"
        each = ", ".join(f"{OPTION_PREFIX}{o}" for o in rebuilt)
        return f"one program per value of {each}" + (f" ({held} a parameter)" if held else "")


def check_grid(
    profile: Profile, predictors: Sequence[str], grid: Mapping | None
) -> dict[str, PredictorGrid]:
    """Every predictor's :func:`predictor_grid`: a bad field is one line before any work."""
    return {name: predictor_grid(profile, name, grid) for name in predictors}


def plan_predictor(
    batch: Batch,
    name: str,
    predictor: Predictor,
    grid: PredictorGrid,
    checkpoint: str | None,
    full_horizon: bool,
    seed: int,
) -> PredictorPlan:
    """The :class:`PredictorPlan` of one predictor: unless ``full_horizon`` or ``pred_len`` is
    swept, a predictor that takes ``pred_len`` and predicts further than the loop reads is
    rebuilt with ``pred_len = planning_steps`` (the decisions, so the ranking, are the same:
    ``tests/test_sweep_grid.py``)."""
    full_steps = predictor.pred_len
    needed = planning_steps(batch.trial_config(name))
    truncate = (
        not full_horizon
        and "pred_len" not in grid.options
        and takes_option(name, "pred_len")
        and predictor.pred_len > needed
    )
    if truncate:
        batch = dataclasses.replace(batch, profile=rewired(batch.profile, name, pred_len=needed))
        predictor = build_predictor(name, batch.profile, checkpoint)
    held = parameter_options(batch, name, predictor, grid.options, seed)
    return PredictorPlan(grid, batch, predictor, held, predictor.pred_len, full_steps, checkpoint)


def run_sweep(
    request: Request,
    grid: Mapping[str, Sequence[float]] | None = None,
    confirm_seed: int | None = None,
    finalists_count: int = 3,
    full_horizon: bool = False,
) -> pd.DataFrame:
    """Every setting of ``grid`` for every predictor and condition of ``request``, one batched
    call per predictor and program (module docstring: ``grid`` names weight fields of each
    predictor's controller and ``predictor.OPTION`` factory options; None or empty: each
    controller's default grid), on ``request.seed``. With ``confirm_seed``, the
    ``finalists_count`` best settings run again on fresh trials (``confirm_seed``) and the
    choice is made there (both reported). ``full_horizon``: predictors decode their whole
    horizon and the full-horizon errors are reported. Writes ``sweep.csv``, ``sweep.md``,
    ``pareto.png`` and ``chosen_weights.json`` into ``request.out`` (``crowdjax run
    --weights-file`` reads it)."""
    seed, profile = request.seed, request.profile
    check_output_folder(request.out, request.overwrite)
    grids = check_grid(profile, request.predictors, grid)
    batch = prepare(request)
    plans = {
        name: plan_predictor(
            batch, name, predictor, grids[name], request.checkpoint, full_horizon, seed
        )
        for name, predictor in batch.predictors
    }
    announce(batch, _sweep_arms(plans, seed, confirm_seed, finalists_count))
    choices = {
        name: _sweep_predictor(plan, seed, confirm_seed, finalists_count, full_horizon)
        for name, plan in plans.items()
    }
    confirms = [choice.confirm for choice in choices.values() if choice.confirm is not None]
    frames = [choice.summary for choice in choices.values()] + confirms
    sweep = pd.concat(frames, ignore_index=True)
    with results_folder(request.out, request.overwrite) as partial:
        sweep.to_csv(partial / "sweep.csv", index=False)
        markdown = _sweep_markdown(
            sweep, choices, profile, seed, confirm_seed, finalists_count, full_horizon
        )
        (partial / "sweep.md").write_text(markdown)
        plots.pareto_front(sweep, partial / "pareto.png")
        document = _chosen_document(choices, batch, seed, confirm_seed)
        atomic_write(
            partial / "chosen_weights.json", (json.dumps(document, indent=2) + "\n").encode()
        )
    shutil.rmtree(batch.chunks, ignore_errors=True)
    return sweep


def _sweep_arms(plans: dict[str, PredictorPlan], seed: int, confirm_seed, finalists_count: int):
    """The arms of :func:`run_sweep`: each predictor's programs, then its finalists'
    confirmation (its first program's shape)."""
    planned = []
    for name, plan in plans.items():
        settings = plan.settings()
        for program in plan.programs(settings, seed):
            count = len(program.indices)
            planned += arms(program.batch, name, program.predictor, count, program.label(name))
        if confirm_seed is not None:
            finalists = min(finalists_count, len(settings))
            planned += arms(plan.batch, name, plan.predictor, finalists, f"{name} (confirm)")
    return planned


def _sweep_predictor(
    plan: PredictorPlan,
    seed: int,
    confirm_seed: int | None,
    finalists_count: int,
    full_horizon: bool = False,
) -> Choice:
    """The grid on ``seed``, ranked; with ``confirm_seed``, the finalists again and the choice
    among them; the Pareto settings marked per condition."""
    name, batch = plan.grid.name, plan.batch
    settings = plan.settings()
    labels = [setting_label(s) for s in settings]
    host = evaluate_programs(plan.programs(settings, seed), name, seed)
    summary = _sweep_summary(batch, name, labels, seed, host, full_horizon)
    ranking = rank_settings(summary, batch.num_trials)
    best, confirm = ranking.iloc[0], None
    if confirm_seed is not None:
        finalists = [settings[labels.index(text)] for text in ranking.index[:finalists_count]]
        label = f"{name} (confirm)"
        host = evaluate_programs(plan.programs(finalists, confirm_seed), name, confirm_seed, label)
        confirm_labels = [setting_label(s) for s in finalists]
        confirm = _sweep_summary(batch, name, confirm_labels, confirm_seed, host, full_horizon)
        best = choose_setting(confirm, batch.num_trials)
        confirm["chosen"] = confirm["weights"] == best.name
        confirm["pareto"] = False
    chosen = settings[labels.index(best.name)]
    summary["chosen"] = summary["weights"] == best.name
    summary["pareto"] = False
    for condition in batch.conditions:
        rows = summary.condition == condition
        summary.loc[rows, "pareto"] = pareto_mask(
            summary.loc[rows, "safety"].to_numpy(), summary.loc[rows, "time_to_goal"].to_numpy()
        )
    frames = [summary] + ([confirm] if confirm is not None else [])
    for frame in frames:
        frame["controller"] = plan.grid.controller
        frame["pred_len"] = plan.steps
        if plan.grid.options:
            values = {label: dict(s.options) for label, s in zip(labels, settings)}
            for option in plan.grid.options:
                frame[f"{OPTION_PREFIX}{option}"] = [values[t][option] for t in frame["weights"]]
            frame["compiled"] = plan.compiled()
    edges = grid_edges(plan.grid.weights, chosen.weights) + _option_edges(plan.grid, chosen)
    return Choice(summary, confirm, chosen.weights, ranking.index[0], edges, chosen.options, plan)


def _option_edges(grid: PredictorGrid, chosen: Setting) -> list[str]:
    """:func:`grid_edges` of the swept options."""
    edges = []
    for option, value in chosen.options:
        values = grid.options[option]
        if len(values) > 1 and value in (min(values), max(values)):
            edges.append(f"{OPTION_PREFIX}{option}={float(value):g}")
    return edges


def _sweep_summary(
    batch: Batch, name: str, labels: list, seed: int, host: dict, full_horizon: bool = False
) -> pd.DataFrame:
    """Per condition and setting of the calls over the settings named ``labels`` on ``seed``
    (their host arrays): mean Safety, Time to goal (failures at the time limit), success and
    collision rates, the online errors at the MPC's horizon (and over the full horizon where
    ``full_horizon``), and the seed."""
    trials = tables.trials_frame(host, name, batch.conditions, labels)
    errors = HORIZON_ERRORS + (FULL_HORIZON_ERRORS if full_horizon else ())
    summary = (
        trials.groupby(["condition", "predictor", "weights"], sort=False)
        .agg(
            safety=("safety", "mean"),
            time_to_goal=("time_to_goal", "mean"),
            success_rate=("success", "mean"),
            collision_rate=("collision", "mean"),
            **{error: (error, "mean") for error in errors},
        )
        .reset_index()
    )
    timeout = batch.profile.trial_config(name, batch.smoke).world.timeout
    summary["time_to_goal"] = summary["time_to_goal"].fillna(timeout)
    summary["seed"] = seed
    return summary


def _sweep_markdown(
    sweep: pd.DataFrame,
    choices: dict[str, Choice],
    profile: Profile,
    seed: int,
    confirm_seed: int | None,
    finalists_count: int,
    full_horizon: bool = False,
) -> str:
    """``sweep.md``: what was swept, the choices on a grid edge, the confirmations, every
    row."""
    plan_lines = []
    for name, choice in choices.items():
        plan = choice.plan
        if plan is None:
            continue
        fields = ", ".join(
            [f"{f} ({len(v)})" for f, v in plan.grid.weights.items() if len(v) > 1]
            + [f"{OPTION_PREFIX}{o} ({len(v)})" for o, v in plan.grid.options.items()]
        )
        steps = (
            f"decodes {plan.steps} of its {plan.full_steps} prediction steps (what the loop reads)"
            if plan.steps < plan.full_steps
            else f"decodes its {plan.steps} prediction steps"
        )
        plan_lines.append(
            f"- `{name}`: controller `{plan.grid.controller}`, varied {fields or 'nothing'}, "
            f"other fields at the wiring's weights; {plan.compiled()}; {steps}"
        )
    errors = (
        "Online errors at the MPC's horizon (`ade_mpc`, `fde_mpc`); the full-horizon errors "
        "are left out (`--full-horizon` to decode and report them).\n\n"
    )
    errors = "" if full_horizon else errors
    edge_lines = "\n".join(
        f"- `{name}`: chosen value on the grid's edge for {', '.join(choice.edges)}"
        for name, choice in choices.items()
        if choice.edges
    )
    confirm_lines = "\n".join(
        f"- `{name}`: best on seed {seed} `{choice.first}`; chosen on seed {confirm_seed} among "
        f"the {finalists_count} best: `{_choice_label(choice)}`"
        + (" (the same)" if choice.first == _choice_label(choice) else "")
        for name, choice in choices.items()
        if choice.confirm is not None
    )
    return (
        f"# Weight sweep (profile `{profile.name}`)\n\n"
        + ("\n".join(plan_lines) + "\n\n" if plan_lines else "")
        + errors
        + (edge_lines + "\n\n" if edge_lines else "Every chosen value lies inside its grid.\n\n")
        + (confirm_lines + "\n\n" if confirm_lines else "")
        + tables.to_markdown(sweep)
    )


def _choice_label(choice: Choice) -> str:
    return setting_label(Setting(choice.weights, choice.options))


def _chosen_document(
    choices: dict[str, Choice], batch: Batch, seed: int, confirm_seed: int | None
) -> dict:
    """``chosen_weights.json`` (what ``crowdjax run --weights-file`` reads: ``chosen``, the
    weights; ``options``, the chosen values of swept predictor options, where any)."""
    note = (
        f"chosen by `crowdjax sweep --profile {batch.profile.name}` ({batch.num_trials} trials "
        f"per condition and setting, seed {seed}, conditions {', '.join(batch.conditions)}, "
        f"predictors {', '.join(choices)})"
    )
    document = dict(
        note=note,
        profile=batch.profile.name,
        confirm_seed=confirm_seed,
        edges={name: choice.edges for name, choice in choices.items()},
        chosen={
            name: {
                field: float(getattr(choice.weights, field))
                for field in weight_fields(choice.weights)
            }
            for name, choice in choices.items()
        },
    )
    options = {name: dict(choice.options) for name, choice in choices.items() if choice.options}
    if options:
        document["options"] = options
    return document
