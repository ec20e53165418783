"""The ``crowdjax`` command: parses arguments, builds configs, calls one library function.

One function per command (``run``, ``sweep``, ``dial``, ``show``, ``offline``, ``plugins``,
``import-sgan``; ``train`` and ``evaluate-sgan`` in :mod:`crowdjax.cli.train` and
:mod:`crowdjax.cli.evaluate_sgan`), the parser (:func:`build_parser`) and :func:`main`. Every
option is checked by its argparse ``type`` (:mod:`crowdjax.cli.arguments`) before any work
starts, so a bad input is one line on stderr with exit code 2; errors found by the library before
its work (a missing file, a bad data line) are one line with exit code 2 too. The plugins named
with ``--plugin`` (and the installed ones) load before the arguments are read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from crowdjax.cli.arguments import (
    Parser,
    condition_names,
    controller_names,
    csv_list,
    data_folder,
    existing_file,
    grid_item,
    names,
    negative_values,
    number,
    number_list,
    offline_predictor_names,
    one_name,
    out_dir,
    out_file,
    plugin_arguments,
    positive_float,
    positive_int,
    predictor_names,
    profile_names,
    scene_file,
    seed,
    weights_setting,
)
from crowdjax.cli.progress import StudyProgress, progress_bar
from crowdjax.cli.runtime import (
    compilation_cache_folder,
    cpu_cores,
    start_distributed,
    use_compilation_cache,
    use_cpu_devices,
)
from crowdjax.data import SCENES, DataError

__all__ = [
    "StudyProgress",
    "build_parser",
    "compilation_cache_folder",
    "cpu_cores",
    "main",
    "start_distributed",
    "use_compilation_cache",
    "use_cpu_devices",
]


# Request field -> the parsed argument that sets it, where a command has that argument.
REQUEST_ARGUMENTS = dict(
    conditions="conditions",
    predictors="predictors",
    num_trials="trials",
    seed="seed",
    checkpoint="checkpoint",
    smoke="smoke",
    data_dir="data",
    scenes="scenes",
    repeats="repeats",
    weights_file="weights_file",
    baseline="baseline",
    save_trajectories="save_trajectories",
    overwrite="overwrite",
    chunk_trials="chunk_trials",
)


def build_request(args, **fields):
    """The one :class:`crowdjax.request.Request` of a parsed command line: every field its
    command has an argument for (:data:`REQUEST_ARGUMENTS`), the profile (:func:`study_profile`),
    ``--weights`` for every predictor, ``--out``; ``fields`` replace what the command makes of
    its own arguments."""
    from crowdjax.request import Request

    found = {
        field: getattr(args, name)
        for field, name in REQUEST_ARGUMENTS.items()
        if getattr(args, name, None) is not None
    }
    if getattr(args, "weights", None) is not None:
        found["weights_override"] = {name: args.weights for name in args.predictors}
    if getattr(args, "out", None) is not None:
        found["out"] = Path(args.out)
    return Request(profile=study_profile(args), **(found | fields))


def offline(args) -> None:
    from crowdjax import plots, tables
    from crowdjax.offline import run_offline

    out = Path(args.out)
    bars = {}

    def progress(label, done, total):
        if label not in bars:
            for bar in bars.values():
                bar.close()
            bars[label] = progress_bar(total, label)
        bar = bars[label]
        bar.update(done - bar.n)

    request = build_request(args, scenes=None, progress=progress)  # --scenes: ETH/UCY names
    results = run_offline(
        request,
        args.scenes,
        checkpoint_root=args.checkpoints,
        batch_size=args.batch_size,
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
    """The profile a command runs: ``--profile`` (``crowdjax`` for a command without one),
    every predictor driving ``--controller`` where one is named."""
    from crowdjax.mpc.controller import get_controller
    from crowdjax.profiles import get_profile

    profile = get_profile(getattr(args, "profile", "crowdjax"))
    if getattr(args, "controller", None):
        profile = profile.with_controller(get_controller(args.controller))
    return profile


def check_scene_file(request):
    """A ``--scenes`` file is read and checked before any work (a bad file: one line with its
    file and line)."""
    if request.scenes is not None:
        from crowdjax.request import scene_file

        return scene_file(request.scenes, request.repeats, request.profile)[0]
    return None


def run(args) -> None:
    from crowdjax.config import MpcWeights
    from crowdjax.study import run_study

    check_replay_data(args.conditions, args.data)
    request = build_request(args, progress=StudyProgress())
    profile = request.profile
    check_scene_file(request)
    for name in args.predictors:  # a bad name is one line before any work
        profile.wiring(name)
    if args.baseline is not None and args.baseline not in args.predictors:
        raise ValueError(
            f"--baseline {args.baseline} is not one of --predictors {','.join(args.predictors)}"
        )
    if args.weights is not None:
        other = [
            n for n in args.predictors if not isinstance(profile.wiring(n).weights, MpcWeights)
        ]
        if other:
            raise ValueError(
                "--weights a_g,a_d,a_p,a_c sets the sampling MPC's weights; "
                f"{other[0]} drives {profile.wiring(other[0]).controller.name} here: use "
                "--weights-file"
            )
    if args.weights_file is not None:  # read now: a bad file is one line before any work
        from crowdjax.request import load_weights_file

        load_weights_file(args.weights_file, profile)
    run_study(request)
    if _written_elsewhere(request.out):
        return
    print((request.out / "table_navigation.md").read_text())
    print(f"wrote {request.out}/report.md with its tables and figures")


def sweep_grid(args) -> dict:
    """The grid of ``crowdjax sweep``: the sampling MPC's fields named by their own options,
    then every ``--grid FIELD=V1,V2``; only the fields named vary (none: each controller's
    default grid)."""
    grid = {}
    for field in ("goal", "danger", "personal_space", "consistency"):
        values = getattr(args, field)
        if values is not None:
            grid[field] = tuple(number(v, f"--{field.replace('_', '-')}") for v in values)
    for item in args.grid or []:
        field, _, values = item.partition("=")
        field = field.strip()
        if not values:
            raise ValueError(f"--grid expects FIELD=V1,V2,..., got {item!r}")
        if field in grid:
            raise ValueError(f"--grid {field}: the field is named twice")
        grid[field] = tuple(number(v, f"--grid {field}") for v in csv_list(values))
    return grid


def sweep(args) -> None:
    from crowdjax.sweep import check_grid, run_sweep

    check_replay_data(args.conditions, args.data)
    request = build_request(args, progress=StudyProgress())
    check_scene_file(request)
    grid = sweep_grid(args)
    check_grid(request.profile, args.predictors, grid)  # a bad field is one line before any work
    run_sweep(
        request,
        grid,
        confirm_seed=args.confirm_seed,
        full_horizon=args.full_horizon,
    )
    if _written_elsewhere(request.out):
        return
    print((request.out / "chosen_weights.json").read_text())
    print(f"wrote {request.out}/sweep.csv, sweep.md, pareto.png")


def dial(args) -> None:
    from crowdjax.dial import run_dial

    check_replay_data(args.conditions, args.data)
    request = build_request(args, progress=StudyProgress())
    episodes = check_scene_file(request)
    if episodes is not None:
        from crowdjax.dial import check_episodes

        check_episodes(episodes)
    run_dial(request, args.levels)
    if _written_elsewhere(request.out):
        return
    print((request.out / "dial.md").read_text())
    print(f"wrote {request.out}/dial.csv, dial.md, trials.csv, dial.png")


def show(args) -> None:
    from crowdjax.show import show_trial

    if len(args.predictor) != 1:
        raise ValueError("--predictor takes one name")
    (predictor,) = args.predictor
    request = build_request(args, predictors=(predictor,))
    condition, trial, episodes = _shown_trial(args, request)
    check_replay_data([condition], args.data, "--condition")
    out = Path(args.out or f"out/show/{condition}_{predictor}_trial{trial}.gif")
    request = request.replace(conditions=(condition,), out=out)
    frames = show_trial(request, trial, every=args.every, fps=args.fps)
    episode = "" if episodes is None else f" (episode {episodes.ids[trial // args.repeats]})"
    print(
        f"trial {trial}{episode} of {condition}, {predictor} (profile {args.profile}, seed "
        f"{args.seed}): {frames.outcome} at {frames.time[-1]:.1f} s, Safety "
        f"{frames.safety[-1]:.3f} m"
    )
    print(f"wrote {out} ({len(frames.time)} frames)")


def _shown_trial(args, request) -> tuple[str, int, object]:
    """The condition and trial index ``crowdjax show`` draws, and the scene file's episodes:
    ``--condition`` and ``--trial`` (no episodes), or with ``--scenes`` the file's condition
    and ``--episode``'s trial."""
    if args.scenes is None:
        if args.condition is None or len(args.condition) != 1:
            raise ValueError("--condition takes one name (or give --scenes FILE)")
        if args.episode is not None:
            raise ValueError("--episode needs --scenes FILE")
        return args.condition[0], args.trial, None
    if args.condition is not None:
        raise ValueError("--scenes FILE is the condition: leave --condition out")
    episodes = check_scene_file(request)
    trial = args.trial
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
    return episodes.name, trial, episodes


def import_sgan(args) -> None:
    from crowdjax.predict.sgan.torch_import import import_sgan as convert_and_save

    checkpoint = convert_and_save(args.file, args.out, overwrite=args.overwrite)
    provenance = checkpoint.provenance
    print(
        f"converted {provenance['source_file']} (sha256 {provenance['source_sha256'][:12]}..., "
        f"pred_len {checkpoint.config.pred_len}) into {args.out}"
    )


def train_command(args) -> int:
    from crowdjax.cli.train import run_train

    return run_train(args)


def evaluate_sgan_command(args) -> None:
    from crowdjax.cli.evaluate_sgan import run_evaluate

    run_evaluate(args)


def _add_profile_arguments(command) -> None:
    command.add_argument(
        "--profile",
        default="crowdjax",
        type=one_name(profile_names, "profile"),
        help="the study's definition (crowdjax.profiles): crowdjax (default), released "
        "(the authors' released MPC, rules and S-GAN checkpoint) or a plugin's",
    )
    command.add_argument(
        "--controller",
        default=None,
        type=one_name(controller_names, "controller"),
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
    from crowdjax.request import DEFAULT_PREDICTORS
    from crowdjax.sim.scenarios import SIMULATED

    command.add_argument(
        "--conditions",
        type=names(condition_names, "condition"),
        default=list(SIMULATED),
        help=f"comma-separated conditions (default: the simulated {','.join(SIMULATED)}; "
        "replay-<scene> replays an ETH/UCY test recording; circle-crossing-5, "
        "square-crossing-10, ...: CrowdNav's scenarios; `crowdjax plugins` lists them all)",
    )
    command.add_argument(
        "--predictors",
        type=names(predictor_names, "predictor"),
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


def _add_offline(commands) -> None:
    """The ``offline`` command's arguments."""
    command = commands.add_parser("offline", help="ADE/FDE benchmark on the ETH/UCY test splits")
    command.add_argument(
        "--predictors",
        type=names(offline_predictor_names, "predictor"),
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


def _add_run(commands) -> None:
    """The ``run`` command's arguments."""
    command = commands.add_parser(
        "run", help="the simulated study: closed-loop trials, tables, tests, figures and a report"
    )
    _add_study_arguments(command, trials=200, out="out/study")
    command.add_argument(
        "--weights",
        type=weights_setting,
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
        default=None,
        help="the predictor every other is compared with in the report (H1-H3, the pairwise "
        "tests), one of --predictors (default: cv where it runs, else the first predictor)",
    )
    command.add_argument(
        "--save-trajectories",
        action="store_true",
        help="also write trajectories.npz: every trial's per-step robot and human positions, "
        "commands and presence masks (README, 'Trajectories')",
    )
    command.set_defaults(run=run)


def _add_sweep(commands) -> None:
    """The ``sweep`` command's arguments."""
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


def _add_dial(commands) -> None:
    """The ``dial`` command's arguments."""
    command = commands.add_parser(
        "dial",
        help="how good must prediction be: an oracle blended with CV (every level in one "
        "batched call) against the predictors, where the humans do not react",
    )
    command.add_argument(
        "--conditions",
        type=names(condition_names, "condition"),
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
        type=names(predictor_names, "predictor"),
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


def _add_show(commands) -> None:
    """The ``show`` command's arguments."""
    command = commands.add_parser(
        "show", help="an animation (GIF or MP4) of one closed-loop trial of crowdjax run"
    )
    command.add_argument(
        "--condition",
        default=None,
        type=names(condition_names, "condition"),
        help="one condition (or --scenes FILE)",
    )
    command.add_argument(
        "--predictor",
        required=True,
        type=names(predictor_names, "predictor"),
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


def _add_import_sgan(commands) -> None:
    """The ``import-sgan`` command's arguments."""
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


def build_parser() -> argparse.ArgumentParser:
    """The ``crowdjax`` parser: one subcommand per command, each with ``--plugin``."""
    parser = Parser(prog="crowdjax", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    for add in (_add_offline, _add_run, _add_sweep, _add_dial, _add_show):
        add(commands)
    from crowdjax.cli.train import add_train_parser

    add_train_parser(commands).set_defaults(
        run=train_command
    )  # arguments defined next to the model

    from crowdjax.cli.evaluate_sgan import add_evaluate_arguments

    command = commands.add_parser(
        "evaluate-sgan",
        help="test-split ADE/FDE of the sgan_<scene> checkpoints (or --training: their training)",
    )
    add_evaluate_arguments(command).set_defaults(run=evaluate_sgan_command)
    _add_import_sgan(commands)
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
