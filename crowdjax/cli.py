"""The ``crowdjax`` command: parses arguments, builds configs, calls one library function.

Every option is checked by its argparse ``type`` (the validators below) before any work starts,
so a bad input is one line on stderr, ``crowdjax COMMAND: error: argument --OPTION: ...``, with
exit code 2; errors found by the library before its work (a missing file, a bad data line) are
one line with exit code 2 too.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from crowdjax.data import SCENES, DataError

SEED_MAX = 2**32 - 1  # seeds are uint32 (jax.random.key)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage block); subcommands inherit it."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _csv_list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_int(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return value


def non_negative_int(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 0")
    return value


def seed(text: str) -> int:
    value = _integer(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer in 0..{SEED_MAX}")
    return value


def positive_float(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def bounded_float(low: float, high: float):
    """A finite number in ``(low, high]``."""

    def parse(text: str) -> float:
        value = _float(text)
        if not low < value <= high:
            raise argparse.ArgumentTypeError(f"{text!r} must be a number in ({low:g}, {high:g}]")
        return value

    return parse


def number_list(text: str) -> list[float]:
    """Comma-separated finite numbers >= 0, at least one, none twice (a repeated grid value or
    dial level would run the same trials twice and count them as more)."""
    items = _csv_list(text)
    if not items:
        raise argparse.ArgumentTypeError(f"{text!r} holds no value")
    values = [_float(item) for item in items]
    if min(values) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: values must be >= 0")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"{text!r} holds a value twice")
    return values


def grid_item(text: str) -> str:
    """``FIELD=V1,V2,...`` with a field name and finite values >= 0 (returned unchanged)."""
    field, _, values = text.partition("=")
    if not field.strip() or not values:
        raise argparse.ArgumentTypeError(f"expected FIELD=V1,V2,..., got {text!r}")
    number_list(values)
    return text


def names(choices, what: str):
    """Comma-separated names from ``choices`` (a sequence, or a function giving one), at least
    one, none twice."""

    def parse(text: str) -> list[str]:
        known = list(choices() if callable(choices) else choices)
        items = _csv_list(text)
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r} names no {what}")
        unknown = [item for item in items if item not in known]
        if unknown:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {unknown[0]!r}; choose from {', '.join(known)}"
            )
        if len(set(items)) != len(items):
            raise argparse.ArgumentTypeError(f"{text!r} names a {what} twice")
        return items

    return parse


def _predictor_names() -> list[str]:
    from crowdjax.predict import available

    return available()


def _condition_names() -> list[str]:
    from crowdjax.sim.scenarios import condition_names

    return condition_names()


def _profile_names() -> list[str]:
    from crowdjax.profiles import profiles

    return profiles()


def _controller_names() -> list[str]:
    from crowdjax.mpc.controller import controllers

    return controllers()


def one_name(choices, what: str):
    """One name from ``choices`` (a function giving them: the registry, read when the argument
    is checked, after the plugins have loaded)."""

    def parse(text: str) -> str:
        known = list(choices())
        name = text.strip()
        if name not in known:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {name!r}; choose from {', '.join(known)}"
            )
        return name

    return parse


def scene_file(text: str) -> str:
    """A scene file (CSV, :mod:`crowdjax.episodes`): it must exist; its content is checked
    before any work."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    return text


def _offline_predictor_names() -> list[str]:
    """The predictors that predict from histories alone (the oracles need a closed loop)."""
    return [name for name in _predictor_names() if not name.startswith("oracle")]


def _no_file_in_the_way(path: Path, text: str) -> None:
    for part in [path, *path.parents]:
        if part.exists() and not part.is_dir():
            where = "is an existing file" if part == path else f"is inside the file {part}"
            raise argparse.ArgumentTypeError(f"{text!r} {where}, not a folder")


def out_dir(text: str) -> str:
    """An output folder: absent or a folder, with no file in the way."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    _no_file_in_the_way(Path(text), text)
    return text


def out_file(text: str) -> str:
    """An output file: not a folder, its folder absent or a folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    _no_file_in_the_way(path.parent, text)
    return text


def existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    return text


def data_folder(text: str) -> str:
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"ETH/UCY directory not found: {text}")
    return text


def _progress_bar(total: int, description: str, unit: str = "win", initial: int = 0):
    from tqdm import tqdm

    return tqdm(
        total=total, desc=description, unit=unit, leave=False, file=sys.stderr, initial=initial
    )


def offline(args) -> None:
    from crowdjax import plots, tables
    from crowdjax.offline import run_offline

    out = Path(args.out)
    bars = {}

    def progress(label, done, total):
        if label not in bars:
            for bar in bars.values():
                bar.close()
            bars[label] = _progress_bar(total, label)
        bar = bars[label]
        bar.update(done - bar.n)

    results = run_offline(
        args.data,
        args.predictors,
        args.scenes,
        seed=args.seed,
        checkpoint_root=args.checkpoints,
        batch_size=args.batch_size,
        progress=progress,
        checkpoint=args.checkpoint,
        pred_len=args.pred_len,
    )
    for bar in bars.values():
        bar.close()
    out.mkdir(parents=True, exist_ok=True)  # only once there is something to write
    table = tables.offline_table(results)
    steps = results[0].errors.steps_min.shape[-1] if results else 0
    tables.write_csv_and_markdown(
        table,
        out / "offline",
        f"Offline ADE/FDE on ETH/UCY test splits (metres; 8 observed, {steps} predicted steps)",
        markdown_frame=tables.offline_wide(table),
    )
    multistep = tables.offline_multistep_table(results)
    multistep.to_csv(out / "offline_multistep.csv", index=False)
    plots.offline_multistep(multistep, out / "offline_multistep.png")
    print(tables.to_markdown(tables.offline_wide(table)))
    print(f"wrote {out / 'offline.csv'}, {out / 'offline.md'}, {out / 'offline_multistep.png'}")


class _StudyProgress:
    """A study's ``progress(label, done, total)`` on stderr: while a label's program compiles, a
    bar that says so; then a bar of its trials whose rate and time left count the running alone
    (the study repeats ``done`` when compilation ends); at its end, one line with its rate and
    its compile time, and the time the study's other arms are estimated to take. ``plan(arms)``
    (before any work) prints the whole request's estimate from this machine's earlier rates
    (:mod:`crowdjax.rates`), and every arm that runs keeps its rate there for the next."""

    def __init__(self, book=None):
        from crowdjax import rates

        self.book = book or rates.RateBook(
            rates.rates_path(), rates.machine(cpu_cores(), _devices())
        )
        self.phases = {}  # label -> [bar, seconds compiling (None: not yet), start, done at start]
        self.arms = {}  # label -> Arm, of the plan

    def _on(self, name: str) -> str:
        """The devices arm ``name`` runs on (all, where it is not in the plan)."""
        arm = self.arms.get(name)
        return _devices(None if arm is None else arm.devices)

    def _write(self, line: str) -> None:
        from tqdm import tqdm

        tqdm.write(line, sys.stderr)

    def plan(self, arms) -> None:
        from crowdjax import rates

        self.arms = {arm.label: arm for arm in arms}
        estimate = rates.estimate(self.book, arms)
        trials = sum(arm.trials for arm in arms)
        self._write(rates.describe_estimate(estimate, trials, kept=self.book.path is not None))

    def __call__(self, name, done, total):
        now = time.perf_counter()
        if name not in self.phases:
            bar = _progress_bar(total, f"{name}: compiling for {self._on(name)}", unit="trial")
            self.phases[name] = [bar, None, now, done]
            return
        bar, compiled, start, first = self.phases[name]
        if compiled is None and done == bar.n:  # compiled: the trials start now
            bar.close()
            bar = _progress_bar(total, f"{name} trials on {self._on(name)}", "trial", initial=done)
            self.phases[name] = [bar, now - start, now, done]
            return
        bar.update(done - bar.n)
        if done < total:
            return
        bar.close()
        if compiled is None:
            self._write(f"{name}: {total} trials, read back from earlier chunks")
            return
        seconds = now - start
        self._write(
            f"{name}: {done - first} trials in {seconds:.1f} s ({(done - first) / seconds:.1f} "
            f"trials/s) on {self._on(name)}, after {compiled:.1f} s of compilation"
            + self._finished(name, (done - first) / seconds, compiled)
        )

    def _finished(self, name: str, trials_per_second: float, compiled: float) -> str:
        """Keep arm ``name``'s rate; the rest of the plan's estimate, to end its line."""
        from crowdjax import rates

        if name not in self.arms:
            return ""
        self.book.record(self.arms[name].cost, rates.Rate(trials_per_second, compiled))
        rest = [arm for label, arm in self.arms.items() if label not in self.phases]
        if not rest:
            return ""
        estimate = rates.estimate(self.book, rest)
        if not estimate.parts:
            return ""
        bound = "at least " if estimate.unknown else "about "
        return f"; the rest: {bound}{rates.duration(estimate.seconds)}"


def _weights(text: str):
    from crowdjax.config import MpcWeights

    values = _csv_list(text)
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        numbers = []
    if len(numbers) != 4:
        raise argparse.ArgumentTypeError(f"expected four numbers a_g,a_d,a_p,a_c, got {text!r}")
    if not all(math.isfinite(v) and v >= 0 for v in numbers):
        raise argparse.ArgumentTypeError(
            f"a_g,a_d,a_p,a_c must be finite numbers >= 0, got {text!r}"
        )
    return MpcWeights(*numbers)


def _number(text: str, option: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{option}: {text!r} must be a finite number >= 0")
    return value


def _written_elsewhere(out: Path) -> bool:
    """In a multi-process run only process 0 writes the results: the others say so."""
    import jax

    if jax.process_index() == 0:
        return False
    print(f"process {jax.process_index()}: done; process 0 writes {out}")
    return True


def check_replay_data(conditions, data: str | None, option: str = "--conditions") -> None:
    """The ETH/UCY test folder of every replay condition exists (before any work); errors name
    the command's ``option``."""
    from crowdjax.data.eth_ucy import split_files
    from crowdjax.sim.scenarios import is_replay

    for condition in conditions:
        if is_replay(condition):
            try:
                split_files(data, condition.removeprefix("replay-"), "test")
            except DataError as error:
                raise DataError(f"{option} {condition}: {error}") from None


def study_profile(args):
    """The profile a command runs: ``--profile``, every predictor driving ``--controller``
    where one is named."""
    from crowdjax.mpc.controller import get_controller
    from crowdjax.profiles import get_profile

    profile = get_profile(args.profile)
    if getattr(args, "controller", None):
        profile = profile.with_controller(get_controller(args.controller))
    return profile


def check_scene_file(args, profile):
    """A ``--scenes`` file is read and checked before any work (a bad file: one line with its
    file and line)."""
    if getattr(args, "scenes", None) is not None:
        from crowdjax.study import scene_file

        return scene_file(args.scenes, args.repeats, profile)[0]
    return None


def run(args) -> None:
    from crowdjax.config import MpcWeights
    from crowdjax.study import run_study

    out = Path(args.out)
    check_replay_data(args.conditions, args.data)
    profile = study_profile(args)
    check_scene_file(args, profile)
    for name in args.predictors:  # a bad name is one line before any work
        profile.wiring(name)
    if args.baseline not in args.predictors:
        raise ValueError(
            f"--baseline {args.baseline} is not one of --predictors {','.join(args.predictors)}"
        )
    if args.weights is not None:
        other = [n for n in args.predictors if not isinstance(profile.wiring(n).weights, MpcWeights)]
        if other:
            raise ValueError(
                "--weights a_g,a_d,a_p,a_c sets the sampling MPC's weights; "
                f"{other[0]} drives {profile.wiring(other[0]).controller.name} here: use "
                "--weights-file"
            )
    if args.weights_file is not None:  # read now: a bad file is one line before any work
        from crowdjax.study import load_weights_file

        load_weights_file(args.weights_file, profile)
    override = None if args.weights is None else {name: args.weights for name in args.predictors}
    run_study(
        out,
        args.conditions,
        args.predictors,
        args.trials,
        seed=args.seed,
        checkpoint=args.checkpoint,
        smoke=args.smoke,
        weights_override=override,
        progress=_StudyProgress(),
        profile=profile,
        weights_file=args.weights_file,
        overwrite=args.overwrite,
        chunk_trials=args.chunk_trials,
        data_dir=args.data,
        scenes=args.scenes,
        repeats=args.repeats,
        save_trajectories=args.save_trajectories,
        baseline=args.baseline,
    )
    if _written_elsewhere(out):
        return
    print((out / "table_navigation.md").read_text())
    print(f"wrote {out}/report.md with its tables and figures")


def sweep(args) -> None:
    from crowdjax.sweep import check_grid, run_sweep

    check_replay_data(args.conditions, args.data)
    check_scene_file(args, study_profile(args))
    grid = {}  # only the fields named vary; none named: each controller's default grid
    for field in ("goal", "danger", "personal_space", "consistency"):
        values = getattr(args, field)
        if values is not None:
            grid[field] = tuple(_number(v, f"--{field.replace('_', '-')}") for v in values)
    for item in args.grid or []:
        field, _, values = item.partition("=")
        field = field.strip()
        if not values:
            raise ValueError(f"--grid expects FIELD=V1,V2,..., got {item!r}")
        if field in grid:
            raise ValueError(f"--grid {field}: the field is named twice")
        grid[field] = tuple(_number(v, f"--grid {field}") for v in _csv_list(values))
    profile = study_profile(args)
    check_grid(profile, args.predictors, grid)  # a bad field is one line before any work
    out = Path(args.out)
    run_sweep(
        out,
        args.conditions,
        args.predictors,
        args.trials,
        grid,
        seed=args.seed,
        checkpoint=args.checkpoint,
        smoke=args.smoke,
        progress=_StudyProgress(),
        profile=profile,
        confirm_seed=args.confirm_seed,
        overwrite=args.overwrite,
        chunk_trials=args.chunk_trials,
        data_dir=args.data,
        scenes=args.scenes,
        repeats=args.repeats,
        full_horizon=args.full_horizon,
    )
    if _written_elsewhere(out):
        return
    print((out / "chosen_weights.json").read_text())
    print(f"wrote {out}/sweep.csv, sweep.md, pareto.png")


def dial(args) -> None:
    from crowdjax.dial import run_dial

    out = Path(args.out)
    check_replay_data(args.conditions, args.data)
    episodes = check_scene_file(args, study_profile(args))
    if episodes is not None:
        from crowdjax.dial import check_episodes

        check_episodes(episodes)
    run_dial(
        out,
        args.conditions,
        args.levels,
        args.trials,
        seed=args.seed,
        profile=study_profile(args),
        smoke=args.smoke,
        predictors=args.predictors,
        checkpoint=args.checkpoint,
        data_dir=args.data,
        progress=_StudyProgress(),
        overwrite=args.overwrite,
        chunk_trials=args.chunk_trials,
        scenes=args.scenes,
        repeats=args.repeats,
    )
    if _written_elsewhere(out):
        return
    print((out / "dial.md").read_text())
    print(f"wrote {out}/dial.csv, dial.md, trials.csv, dial.png")


def show(args) -> None:
    from crowdjax.show import show_trial

    from crowdjax.study import scene_file as read_scene_file

    if len(args.predictor) != 1:
        raise ValueError("--predictor takes one name")
    (predictor,), profile = args.predictor, study_profile(args)
    episodes, trial = None, args.trial
    if args.scenes is not None:
        if args.condition is not None:
            raise ValueError("--scenes FILE is the condition: leave --condition out")
        episodes, (condition,), _ = read_scene_file(args.scenes, args.repeats, profile)
        if args.episode is not None:
            if args.episode not in episodes.ids:
                raise ValueError(
                    f"--episode {args.episode!r} is not in {episodes.source} (episodes: "
                    f"{', '.join(episodes.ids[:8])}{', ...' if len(episodes.ids) > 8 else ''})"
                )
            if args.trial >= args.repeats:
                raise ValueError(f"--trial {args.trial} with --episode: one of its --repeats")
            trial = episodes.ids.index(args.episode) * args.repeats + args.trial
        elif trial >= len(episodes.ids) * args.repeats:
            raise ValueError(f"--trial {trial}: {episodes.source} has {len(episodes.ids)} episodes")
    elif args.condition is None or len(args.condition) != 1:
        raise ValueError("--condition takes one name (or give --scenes FILE)")
    else:
        (condition,) = args.condition
        if args.episode is not None:
            raise ValueError("--episode needs --scenes FILE")
    check_replay_data([condition], args.data, "--condition")
    out = Path(args.out or f"out/show/{condition}_{predictor}_trial{trial}.gif")
    frames = show_trial(
        out,
        fps=args.fps,
        condition=condition,
        predictor=predictor,
        trial=trial,
        profile=profile,
        seed=args.seed,
        checkpoint=args.checkpoint,
        every=args.every,
        smoke=args.smoke,
        data_dir=args.data,
        episodes=episodes,
        repeats=args.repeats,
    )
    episode = "" if episodes is None else f" (episode {episodes.ids[trial // args.repeats]})"
    print(
        f"trial {trial}{episode} of {condition}, {predictor} (profile {args.profile}, seed "
        f"{args.seed}): {frames.outcome} at {frames.time[-1]:.1f} s, Safety "
        f"{frames.safety[-1]:.3f} m"
    )
    print(f"wrote {out} ({len(frames.time)} frames)")


def import_sgan(args) -> None:
    from crowdjax.predict.sgan.torch_import import import_sgan as convert_and_save

    checkpoint = convert_and_save(args.file, args.out, overwrite=args.overwrite)
    provenance = checkpoint.provenance
    print(
        f"converted {provenance['source_file']} (sha256 {provenance['source_sha256'][:12]}..., "
        f"pred_len {checkpoint.config.pred_len}) into {args.out}"
    )


def train(args) -> int:
    from crowdjax.predict.sgan.cli import run_train

    return run_train(args)


def evaluate_sgan(args) -> None:
    from crowdjax.predict.sgan.evaluate import run_evaluate

    run_evaluate(args)


def _add_profile_arguments(command) -> None:
    command.add_argument(
        "--profile",
        default="crowdjax",
        type=one_name(_profile_names, "profile"),
        help="the study's definition (crowdjax.profiles): crowdjax (default), released "
        "(the authors' released MPC, rules and S-GAN checkpoint) or a plugin's",
    )
    command.add_argument(
        "--controller",
        default=None,
        type=one_name(_controller_names, "controller"),
        help="drive every predictor with this registered controller (sampling-mpc, "
        "released-mpc, straight-to-goal or a plugin's), its weights from --weights-file or "
        "the controller's defaults (default: each predictor's wiring in the profile)",
    )


def _add_scene_arguments(command) -> None:
    command.add_argument(
        "--scenes",
        type=scene_file,
        default=None,
        metavar="FILE.csv",
        help="given episodes instead of --conditions and --trials: one row per agent, columns "
        "episode,agent,start_x,start_y,goal_x,goal_y,preferred_speed[,radius][,behaviour] "
        "(README, 'Episodes from a file'); one condition named after the file",
    )
    command.add_argument(
        "--repeats",
        type=positive_int,
        default=1,
        help="trials per episode of --scenes (stochastic predictors; default: 1)",
    )


def _add_study_arguments(command, trials: int, out: str) -> None:
    from crowdjax.sim.scenarios import SIMULATED
    from crowdjax.study import DEFAULT_PREDICTORS

    command.add_argument(
        "--conditions",
        type=names(_condition_names, "condition"),
        default=list(SIMULATED),
        help=f"comma-separated conditions (default: the simulated {','.join(SIMULATED)}; "
        "replay-<scene> replays an ETH/UCY test recording; circle-crossing-5, "
        "square-crossing-10, ...: CrowdNav's scenarios; `crowdjax plugins` lists them all)",
    )
    command.add_argument(
        "--predictors",
        type=names(_predictor_names, "predictor"),
        default=list(DEFAULT_PREDICTORS),
        help="comma-separated predictors (default: cv,cvn,sgan-1,sgan-20)",
    )
    command.add_argument(
        "--trials",
        type=positive_int,
        default=trials,
        help=f"trials per condition (default: {trials})",
    )
    command.add_argument("--out", type=out_dir, default=out, help="output folder")
    command.add_argument(
        "--checkpoint",
        default=None,
        help="S-GAN checkpoint directory for every condition (default: the committed "
        "checkpoints/sgan_eth; on replay-<scene>, the leave-one-out checkpoints/sgan_<scene>)",
    )
    command.add_argument(
        "--data",
        type=data_folder,
        default=None,
        help="ETH/UCY root for the replay conditions (default: $CROWDJAX_DATA)",
    )
    command.add_argument("--seed", type=seed, default=0)
    command.add_argument(
        "--smoke", action="store_true", help="short trials: a CI-sized run of the whole pipeline"
    )
    _add_profile_arguments(command)
    _add_scene_arguments(command)
    command.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results already in --out (default: refuse, before any work)",
    )
    command.add_argument(
        "--chunk-trials",
        type=positive_int,
        default=512,
        help="trials per chunk, the unit of work of one device and of resuming (default: 512; "
        "the results do not depend on the number of devices)",
    )


def _devices(count: int | None = None) -> str:
    """The devices the trials are split across, one chunk each, for the progress bars:
    ``count`` of them (default all)."""
    import jax

    devices = jax.devices()
    count = len(devices) if count is None else count
    kinds = "/".join(sorted({d.platform for d in devices}))
    processes = f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""
    return f"{count} {kinds} device{'s' if count > 1 else ''}{processes}"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="crowdjax", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    command = commands.add_parser("offline", help="ADE/FDE benchmark on the ETH/UCY test splits")
    command.add_argument(
        "--predictors",
        type=names(_offline_predictor_names, "predictor"),
        default=["cv", "cvn"],
        help="comma-separated predictor names (default: cv,cvn)",
    )
    command.add_argument(
        "--scenes",
        type=names(SCENES, "scene"),
        default=list(SCENES),
        help="comma-separated scenes (default: all five)",
    )
    command.add_argument(
        "--data", type=data_folder, default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)"
    )
    command.add_argument("--out", type=out_dir, default="out/offline", help="output folder")
    command.add_argument(
        "--checkpoints", default="checkpoints", help="folder holding sgan_<scene> checkpoints"
    )
    command.add_argument("--seed", type=seed, default=0)
    command.add_argument(
        "--batch-size", type=positive_int, default=128, help="windows per jitted call"
    )
    command.add_argument(
        "--checkpoint",
        default=None,
        help="one S-GAN checkpoint (directory or Social-GAN .pt) for every scene; "
        "its pred_len sets the predicted steps (default: --checkpoints' sgan_<scene>)",
    )
    command.add_argument(
        "--pred-len",
        type=positive_int,
        default=None,
        help="predicted steps, windows of 8 + N frames (default: --checkpoint's, else 12)",
    )
    command.set_defaults(run=offline)

    command = commands.add_parser(
        "run", help="the simulated study: closed-loop trials, tables, tests, figures and a report"
    )
    _add_study_arguments(command, trials=200, out="out/study")
    command.add_argument(
        "--weights",
        type=_weights,
        default=None,
        help="one MPC weight setting a_g,a_d,a_p,a_c for every predictor "
        "(crowdjax profile; default: each predictor's committed setting)",
    )
    command.add_argument(
        "--weights-file",
        type=existing_file,
        default=None,
        help="weights per predictor from a JSON file, e.g. a sweep's chosen_weights.json "
        "(default: the profile's committed setting)",
    )
    command.add_argument(
        "--baseline",
        default="cv",
        help="the predictor every other is compared with in the report (H1-H3, the pairwise "
        "tests; default: cv, one of --predictors)",
    )
    command.add_argument(
        "--save-trajectories",
        action="store_true",
        help="also write trajectories.npz: every trial's per-step robot and human positions, "
        "commands and presence masks (README, 'Trajectories')",
    )
    command.set_defaults(run=run)

    command = commands.add_parser(
        "sweep",
        help="MPC weight grid in one batched call per "
        "predictor; Pareto fronts; a chosen setting per predictor",
    )
    _add_study_arguments(command, trials=20, out="out/sweep")
    for field in ("goal", "danger", "personal_space", "consistency"):
        command.add_argument(
            f"--{field.replace('_', '-')}",
            type=number_list,
            default=None,
            help=f"values of the sampling MPC's {field} weight (comma-separated)",
        )
    command.add_argument(
        "--grid",
        action="append",
        type=grid_item,
        metavar="FIELD=V1,V2",
        help="values of any weight field of the predictors' controller (repeatable), e.g. "
        "--grid q_goal=1,5,25 for the released profile, or of a numeric predictor option, "
        "--grid predictor.level=0,0.5,1; only the fields named vary, the others keep the "
        "wiring's weights (none named: the controller's default grid)",
    )
    command.add_argument(
        "--full-horizon",
        action="store_true",
        help="decode every predictor's whole horizon and report the full-horizon errors "
        "(ade, fde, ade_full, fde_full; default: only the steps the loop reads, ade_mpc)",
    )
    command.add_argument(
        "--confirm-seed",
        type=seed,
        default=None,
        help="rerun the 3 best settings on fresh trials of this seed and choose there",
    )
    command.set_defaults(run=sweep)

    command = commands.add_parser(
        "dial",
        help="how good must prediction be: an oracle blended with CV (every level in one "
        "batched call) against the predictors, where the humans do not react",
    )
    command.add_argument(
        "--conditions",
        type=names(_condition_names, "condition"),
        default=["aggressive", "distracted"],
        help="comma-separated conditions whose humans do not react: aggressive, distracted, "
        "replay-<scene> (default: aggressive,distracted)",
    )
    command.add_argument(
        "--levels",
        type=number_list,
        default=[0.0, 0.25, 0.5, 0.75, 1.0],
        help="blends a in [0, 1] of truth and CV (1: the oracle; default: 0,0.25,0.5,0.75,1)",
    )
    command.add_argument(
        "--predictors",
        type=names(_predictor_names, "predictor"),
        default=["cv", "cvn", "sgan-20"],
        help="comma-separated predictors on the same trials (default: cv,cvn,sgan-20)",
    )
    command.add_argument(
        "--trials", type=positive_int, default=200, help="trials per condition (default: 200)"
    )
    command.add_argument("--out", type=out_dir, default="out/dial", help="output folder")
    command.add_argument("--checkpoint", default=None, help="S-GAN checkpoint, as for run")
    command.add_argument("--data", type=data_folder, default=None, help="as for run")
    command.add_argument("--seed", type=seed, default=0)
    command.add_argument("--smoke", action="store_true", help="short trials, as for run")
    _add_profile_arguments(command)
    _add_scene_arguments(command)
    command.add_argument("--overwrite", action="store_true", help="as for run")
    command.add_argument("--chunk-trials", type=positive_int, default=512, help="as for run")
    command.set_defaults(run=dial)

    command = commands.add_parser(
        "show", help="an animation (GIF or MP4) of one closed-loop trial of crowdjax run"
    )
    command.add_argument(
        "--condition",
        default=None,
        type=names(_condition_names, "condition"),
        help="one condition (or --scenes FILE)",
    )
    command.add_argument(
        "--predictor",
        required=True,
        type=names(_predictor_names, "predictor"),
        help="one predictor",
    )
    command.add_argument(
        "--trial",
        type=seed,
        default=0,
        help="trial index, as in crowdjax run's trials.csv with the same --seed (default: 0)",
    )
    command.add_argument(
        "--out",
        type=out_file,
        default=None,
        help="FILE.gif, or FILE.mp4 with ffmpeg (default: out/show/CONDITION_PREDICTOR_trialN.gif)",
    )
    _add_profile_arguments(command)
    _add_scene_arguments(command)
    command.add_argument(
        "--episode",
        default=None,
        help="with --scenes: the episode id to draw (its first trial; --trial picks among "
        "its --repeats)",
    )
    command.add_argument("--seed", type=seed, default=0, help="as for run (default: 0)")
    command.add_argument(
        "--checkpoint",
        default=None,
        help="S-GAN checkpoint, as for run (default: the profile's; on replay-<scene>, the "
        "leave-one-out checkpoints/sgan_<scene>)",
    )
    command.add_argument(
        "--fps", type=positive_float, default=None, help="frames per second (default: real time)"
    )
    command.add_argument(
        "--every", type=positive_int, default=1, help="a frame every N control steps (default: 1)"
    )
    command.add_argument(
        "--smoke", action="store_true", help="the short trials of run --smoke (CI-sized)"
    )
    command.add_argument(
        "--data",
        type=data_folder,
        default=None,
        help="ETH/UCY root for the replay conditions (default: $CROWDJAX_DATA)",
    )
    command.set_defaults(run=show)

    from crowdjax.predict.sgan.cli import add_train_parser

    add_train_parser(commands).set_defaults(run=train)  # arguments defined next to the model

    from crowdjax.predict.sgan.evaluate import add_evaluate_arguments

    command = commands.add_parser(
        "evaluate-sgan",
        help="test-split ADE/FDE of the sgan_<scene> checkpoints (or --training: their training)",
    )
    add_evaluate_arguments(command).set_defaults(run=evaluate_sgan)

    command = commands.add_parser(
        "import-sgan", help="convert a Social-GAN PyTorch checkpoint into a crowdjax checkpoint"
    )
    command.add_argument(
        "file", type=existing_file, help="the .pt file (dict with args and g_state)"
    )
    command.add_argument("--out", required=True, type=out_dir, help="checkpoint directory to write")
    command.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what --out already holds (default: refuse, unless it is a conversion of "
        "the same file)",
    )
    command.set_defaults(run=import_sgan)

    command = commands.add_parser(
        "plugins",
        help="list every registered predictor, controller, profile and condition, and the "
        "module each came from",
    )
    command.set_defaults(run=plugins)
    for command in commands.choices.values():  # loaded before parsing (plugin_arguments)
        command.add_argument(
            "--plugin",
            action="append",
            metavar="MODULE",
            help="import MODULE (a module name or a .py file) first, so that the names it "
            "registers can be used (repeatable; installed packages' plugins load by themselves)",
        )
    return parser


def start_distributed() -> None:
    """Join a multi-process run when ``CROWDJAX_COORDINATOR`` (``host:port`` of process 0) is
    set, with ``CROWDJAX_NUM_PROCESSES`` and ``CROWDJAX_PROCESS_ID`` (``jax.distributed``;
    on CPUs the collectives run over gloo). Every process runs the same command; the trials
    are split over all their devices and process 0 writes the results."""
    address = os.environ.get("CROWDJAX_COORDINATOR")
    if not address:
        given = [k for k in ("CROWDJAX_NUM_PROCESSES", "CROWDJAX_PROCESS_ID") if k in os.environ]
        if given:
            raise ValueError(
                f"{given[0]} is set but CROWDJAX_COORDINATOR is not: a multi-process run needs "
                "CROWDJAX_COORDINATOR=host:port of process 0 too (or unset both)"
            )
        return
    import jax

    try:
        count, index = (
            int(os.environ[k]) for k in ("CROWDJAX_NUM_PROCESSES", "CROWDJAX_PROCESS_ID")
        )
    except (KeyError, ValueError):
        raise ValueError(
            "CROWDJAX_COORDINATOR is set: CROWDJAX_NUM_PROCESSES and CROWDJAX_PROCESS_ID must be "
            "integers too"
        ) from None
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(address, num_processes=count, process_id=index)


def cpu_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def use_cpu_devices(count: int | None = None) -> None:
    """On a CPU, ``count`` JAX devices (default one per core), so that chunks run side by side
    (a chunk's program leaves cores idle in its many small sequential steps, ORCA's above all;
    the results do not depend on the number of devices). Left alone where ``XLA_FLAGS``
    already sets the count, and without effect once JAX has started its backends (e.g. a
    command run in-process)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    count = f"--xla_force_host_platform_device_count={count or cpu_cores()}"
    os.environ["XLA_FLAGS"] = f"{flags} {count}".strip()


def compilation_cache_folder(environ=os.environ) -> str | None:
    """The persistent compilation cache's folder: ``$CROWDJAX_JAX_CACHE``, by default
    ``~/.cache/crowdjax/jax``; ``None`` where it is ``off`` (or empty)."""
    folder = environ.get("CROWDJAX_JAX_CACHE", os.path.join("~", ".cache", "crowdjax", "jax"))
    if folder.strip().lower() in ("", "off"):
        return None
    return os.path.expanduser(folder)


def use_compilation_cache() -> None:
    """JAX's persistent compilation cache in :func:`compilation_cache_folder`: a later command
    that runs the same programs (any seed, checkpoint or weight grid: they are arguments) reads
    them back instead of compiling them (the default ``crowdjax run``: 69-96 s the first time, 32 s
    the next, on the project's 2-core CPU). Left off where the folder cannot be made."""
    folder = compilation_cache_folder()
    if folder is None:
        return
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def plugin_arguments(argv: list[str]) -> list[str]:
    """The ``--plugin MODULE`` (or ``--plugin=MODULE``) values of a command line, read before
    the parser is built: a plugin's names are known when the arguments are checked."""
    found = []
    for index, item in enumerate(argv):
        if item == "--plugin" and index + 1 < len(argv):
            found.append(argv[index + 1])
        elif item.startswith("--plugin="):
            found.append(item.partition("=")[2])
    return found


def plugins(args) -> None:
    """``crowdjax plugins``: every registered name, its kind and the module it came from."""
    from crowdjax.plugins import entry_point_plugins, registered

    rows = registered()
    width = max(len(name) for _, name, _ in rows)
    for kind in ("predictor", "controller", "profile", "condition"):
        print(f"{kind}s:")
        for _, name, module in (row for row in rows if row[0] == kind):
            print(f"  {name:<{width}}  {module}")
    points = entry_point_plugins()
    installed = ", ".join(f"{p.name} ({p.value})" for p in points) or "none"
    print(f"installed plugins (entry points crowdjax.plugins): {installed}")


def negative_values(argv: list[str]) -> list[str]:
    """``--option -1,2`` as ``--option=-1,2``: argparse takes a value that starts with ``-``
    (and is not a plain number) for an option, so that the validator would never say what is
    wrong with it (``--weights -1,1,0,1``: "expected one argument")."""
    out: list[str] = []
    for item in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and item[:2] in NEGATIVE:
            out[-1] = f"{out[-1]}={item}"
        else:
            out.append(item)
    return out


NEGATIVE = tuple(f"-{c}" for c in "0123456789.")


def main(argv: list[str] | None = None) -> int:
    argv = negative_values(sys.argv[1:] if argv is None else list(argv))
    try:
        from crowdjax.plugins import load_plugins

        load_plugins(plugin_arguments(argv))
    except (ValueError, FileNotFoundError) as error:  # a plugin that cannot load: one line
        message = " ".join(str(error).split())
        print(f"crowdjax: error: {message}", file=sys.stderr)
        return 2
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit:  # a bad option (one line, 2) or --help (0): a status, no raise
        return exit.code if isinstance(exit.code, int) else int(exit.code is not None)
    try:
        use_compilation_cache()
        if args.command in ("run", "sweep", "dial"):
            use_cpu_devices()
        if args.command in ("run", "sweep"):
            start_distributed()
        status = args.run(args)
    except (DataError, ValueError, FileNotFoundError, FloatingPointError) as error:
        message = " ".join(str(error).split())  # one line
        print(f"crowdjax {args.command}: error: {message}", file=sys.stderr)
        return 2
    except OSError as error:  # e.g. a full disk while writing: what was computed is kept
        where = f" writing {error.filename}" if error.filename else ""
        message = " ".join(f"{error.strerror or error}{where}".split())
        print(f"crowdjax {args.command}: error: {message}{_kept(args)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"crowdjax {args.command}: interrupted{_kept(args)}", file=sys.stderr)
        return 130
    return status or 0


def _kept(args) -> str:
    """What an interrupted or failed ``run``, ``sweep`` or ``dial`` leaves for a rerun: the
    finished chunks, where there are any."""
    if args.command not in ("run", "sweep", "dial"):
        return ""
    from crowdjax.io import chunks_folder

    chunks = chunks_folder(Path(args.out))
    if not chunks.is_dir() or not any(chunks.rglob("*.npz")):
        return "; no chunk had finished, nothing is kept"
    return f"; the finished chunks are kept in {chunks}, and the same command resumes from them"


if __name__ == "__main__":
    sys.exit(main())
