"""Throughput of crowdjax's batched closed loop on this machine, in one command.

One run measures, in this order and on the same machine (the ``crowdjax`` profile, the
``cooperative`` condition, each predictor with the profile's committed MPC weights, seed 0):

1. **peaks**: float32 matmul GFLOP/s (a timed ``jnp.dot`` of two ``n x n`` matrices) and memory
   bandwidth GB/s (a timed copy of a large array: ``x + 1`` under ``jit`` and NumPy's
   ``copyto``; bytes read plus bytes written);
2. **reference**: the loop a user would write without crowdjax
   (``<repo>/../shared/bench/reference_loop.py``: Python over 0.1 s steps, RVO2 via ``pyrvo``, an
   S-GAN-sized PyTorch generator, a NumPy MPC), as subprocesses, ``--predictor cv --k 20`` and
   ``--predictor sgan --k 20``;
3. **batch-size scaling**: per predictor (``cv``, ``sgan-1``, ``cvn``, ``sgan-20``, built by
   ``crowdjax.study.build_predictor`` with the committed checkpoint)
   ``evaluate(predictor, params, B, ["cooperative"], stack_weights([w]), config, study, seed=0)``
   at every ``--batch-sizes`` ``B`` (512, 2048, 4096), after compilation; the compile time is the
   first call minus a timed call of the same size (``evaluate`` runs chunks of
   ``--chunk-trials`` = 512 trials, so one compilation serves every size from 512 on);
4. **sample-count scaling**: ``cv`` built with ``get_predictor("cv", num_samples=k)`` for
   ``k`` in ``--samples`` (1, 5, 20), at ``--samples-trials`` (512) trials;
5. **roofline**: per predictor arm, floating-point operations and bytes moved per trial-step
   from XLA's cost analysis of the one-tick function (``jax.vmap`` of
   ``crowdjax.rollout._tick`` over ``--roofline-batch`` trials, compiled with every static-length
   loop unrolled: ``compiled.cost_analysis()`` counts a while-loop body once, and the tick holds
   the scan over ``steps_per_prediction`` control steps, the S-GAN LSTMs' scans and ORCA's
   linear-program loops), divided by the batch and by ``steps_per_prediction``; against the
   measured peaks;
6. **end to end**: ``crowdjax run --conditions cooperative --predictors P --trials 4096`` as a
   subprocess (``python -m crowdjax.cli``, fresh output folder, compile without the command's
   compilation cache, tables and figures included), for ``sgan-20`` and ``cvn``, wall time and
   trials/s, against the reference's ``sgan`` (k = 20) and ``cv`` (k = 20) trials/s.

Control steps ("trial-steps"): a trial's *useful* steps are ``time_to_goal / dt`` on success,
else the time limit (``num_steps`` = 300; in this profile a trial ends only on success or timeout).
The lockstep batch runs every lane until the chunk's longest trial ends, so the steps *run* are
``ticks run x steps_per_prediction x chunk`` per chunk (``ticks run = ceil(longest trial's steps
/ steps_per_prediction)``). Both are reported.

Every section records the load average and the other busy processes (CPU % sampled over 0.5 s
from ``/proc``) before it starts. Paths and command lines in the JSON are relative to the
repository (the interpreter is written ``python``).

    python benchmarks/throughput.py                  # everything; ~10-15 min on 2 CPUs
    python benchmarks/throughput.py --smoke          # tiny sizes, short trials, no JSON
    python benchmarks/throughput.py --report benchmarks/results.json   # tables of a JSON
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import functools
import json
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REFERENCE = REPO.parent / "shared" / "bench" / "reference_loop.py"
DEFAULT_OUT = REPO / "benchmarks" / "results.json"

PROFILE = "crowdjax"
CONDITION = "cooperative"
PREDICTORS = ("cv", "sgan-1", "cvn", "sgan-20")
# end-to-end predictor -> the reference run it is compared with
END_TO_END = {"sgan-20": "sgan", "cvn": "cv"}
# in-process predictor -> reference run
IN_PROCESS_PAIRS = {"cv": "cv", "cvn": "cv", "sgan-20": "sgan"}
DEFAULT_REFERENCE_TRIALS = {"cv": 30, "sgan": 10}
PARTS = ("peak", "reference", "batch", "samples", "roofline", "end-to-end", "devices")

# issue 9's goals on this CPU (trials/s at 4096 trials after compilation)
RATE_GOALS = {"sgan-20": 150.0, "cvn": 300.0, "cv": 1000.0, "sgan-1": 1000.0}
FLAT_GOAL = 0.90  # rate at 4096 / rate at 512
COMPILE_GOAL_S = 20.0
END_TO_END_GOAL = 15.0  # end-to-end trials/s over the reference's


def positive_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def name_list(choices):
    def parse(text: str) -> list[str]:
        values = [v.strip() for v in text.split(",") if v.strip()]
        unknown = [v for v in values if v not in choices]
        if unknown or not values:
            raise argparse.ArgumentTypeError(f"expected some of {','.join(choices)}, got {text!r}")
        return values

    return parse


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add = parser.add_argument
    add(
        "--reference",
        type=Path,
        default=DEFAULT_REFERENCE,
        help="the reference loop (default: <repo>/../shared/bench/reference_loop.py)",
    )
    add(
        "--trials-reference",
        type=int,
        default=None,
        help="reference trials per run (default: 30 for cv, 10 for sgan)",
    )
    add("--k", type=int, default=20, help="the reference's samples per prediction (both runs)")
    add(
        "--repeats",
        type=int,
        default=1,
        help="timed runs of every measurement, pooled (total work over total time)",
    )
    add(
        "--predictors",
        type=name_list(PREDICTORS),
        default=list(PREDICTORS),
        help="predictors of the batch-size scaling and the roofline (default: all four)",
    )
    add(
        "--batch-sizes",
        type=positive_list,
        default=[512, 2048, 4096],
        help="trials per evaluate call (default: 512,2048,4096)",
    )
    add(
        "--samples",
        type=positive_list,
        default=[1, 5, 20],
        help="cv's num_samples for the sample-count scaling (default: 1,5,20)",
    )
    add("--samples-trials", type=int, default=512, help="trials of the sample-count scaling")
    add("--chunk-trials", type=int, default=512, help="evaluate's chunk_trials (default: 512)")
    add("--roofline-batch", type=int, default=512, help="trials of the one-tick cost analysis")
    add("--end-to-end-trials", type=int, default=4096, help="trials of the crowdjax run commands")
    add(
        "--end-to-end",
        type=name_list(tuple(END_TO_END)),
        default=list(END_TO_END),
        help="predictors timed end to end (default: sgan-20,cvn)",
    )
    add(
        "--cpu-devices",
        type=int,
        default=None,
        help="JAX CPU devices of every crowdjax measurement (default: one per core, as "
        "crowdjax run uses; the devices part compares with one)",
    )
    add("--matmul-size", type=int, default=4096, help="n of the n x n float32 matmul peak")
    add("--copy-mib", type=int, default=512, help="MiB of the bandwidth copy")
    add(
        "--checkpoint",
        default=None,
        help="S-GAN checkpoint (default: the profile's, checkpoints/sgan_eth)",
    )
    add(
        "--skip",
        type=name_list(PARTS),
        default=[],
        help=f"parts left out (some of {','.join(PARTS)})",
    )
    add(
        "--smoke",
        action="store_true",
        help="tiny run: the profile's short trials, batch sizes 8,16, 2 reference trials, a "
        "16-trial end-to-end --smoke run, small peaks; no JSON unless --out is given",
    )
    add(
        "--out",
        type=Path,
        default=None,
        help="JSON results (default: benchmarks/results.json; none with --smoke)",
    )
    add(
        "--report",
        type=Path,
        default=None,
        help="print the Markdown tables of an existing results JSON and exit (measures nothing)",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.trials_reference = args.trials_reference or 2
        args.batch_sizes, args.samples_trials, args.chunk_trials = [8, 16], 8, 8
        args.roofline_batch, args.end_to_end_trials = 8, 16
        args.matmul_size, args.copy_mib = 512, 32
    elif args.out is None:
        args.out = DEFAULT_OUT
    for name in (
        "trials_reference",
        "repeats",
        "k",
        "samples_trials",
        "chunk_trials",
        "roofline_batch",
        "end_to_end_trials",
        "matmul_size",
        "copy_mib",
        "cpu_devices",
    ):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    return args


# --- paths, the machine and its load ---------------------------------------------------------


def scrub(text: str) -> str:
    """A path or command line with the interpreter written ``python`` and paths relative to
    the repository (no absolute machine path in a committed file)."""
    text = text.replace(sys.executable, "python")
    for python in (os.path.realpath(sys.executable), shutil.which("python") or "\0"):
        text = text.replace(python, "python")
    text = text.replace(str(REPO) + os.sep, "").replace(str(REPO), ".")
    return text.replace(str(REPO.parent) + os.sep, "../")


def cpu_info() -> dict:
    info = {"model": platform.processor() or "unknown", "flags": []}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                info["model"] = value.strip()
            elif key.strip() == "flags" and not info["flags"]:
                wanted = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")
                info["flags"] = [f for f in value.split() if f in wanted]
    except OSError:
        pass
    return info


def _process_ticks() -> dict[int, tuple[int, str]]:
    ticks = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()
            used = int(fields[11]) + int(fields[12])  # utime + stime
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
        except (OSError, ValueError, IndexError):
            continue
        ticks[int(entry.name)] = (used, command or stat[stat.index("(") : stat.rindex(")") + 1])
    return ticks


def busy_processes(min_cpu: float = 10.0, interval: float = 0.5) -> list[str]:
    """Other processes that used at least ``min_cpu`` % of one CPU over the next ``interval``
    seconds (``/proc``), to say whether the machine was shared during a measurement."""
    try:
        before = _process_ticks()
        start = time.monotonic()
        time.sleep(interval)
        after = _process_ticks()
        elapsed = time.monotonic() - start
        hertz = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, AttributeError):
        return []
    busy = []
    for pid, (used, command) in after.items():
        if pid == os.getpid() or pid not in before:
            continue
        cpu = 100.0 * (used - before[pid][0]) / hertz / elapsed
        if cpu >= min_cpu:
            busy.append((cpu, f"{cpu:.0f}% {scrub(command)[:160]}"))
    return [line for _, line in sorted(busy, reverse=True)]


def load_state() -> dict:
    """The load average (1, 5, 15 min) and the other busy processes, now."""
    return {"loadavg": [round(x, 2) for x in os.getloadavg()], "busy": busy_processes()}


def package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict:
    import jax

    cpu = cpu_info()
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**30
    except (ValueError, OSError, AttributeError):
        memory = None
    return {
        "nproc": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "cpu_model": cpu["model"],
        "cpu_flags": cpu["flags"],
        "memory_gib": None if memory is None else round(memory, 1),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": package_version("jaxlib"),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
        "torch": package_version("torch"),
        "pyrvo": package_version("pyrvo"),
        "numpy": package_version("numpy"),
    }


def note(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --- peaks -----------------------------------------------------------------------------------


def best_time(function, repeats: int) -> list[float]:
    function()  # compile and warm
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        seconds.append(time.perf_counter() - start)
    return seconds


def measure_peaks(matmul_size: int, copy_mib: int) -> dict:
    """The machine's float32 matmul rate and copy bandwidth (best of several timed calls)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    n = matmul_size
    a = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(2), (n, n), jnp.float32)
    dot = jax.jit(jnp.dot)
    matmul = best_time(lambda: dot(a, b).block_until_ready(), 5)
    flops = 2.0 * n**3
    elements = copy_mib * 2**20 // 4
    x = jnp.ones((elements,), jnp.float32)
    plus = jax.jit(lambda v: v + 1.0, donate_argnums=0)  # in place: no fresh pages

    def copy():
        nonlocal x
        x = plus(x).block_until_ready()

    jax_copy = best_time(copy, 7)
    source = np.ones(elements, np.float32)
    target = np.empty_like(source)
    numpy_copy = best_time(lambda: np.copyto(target, source), 7)
    moved = 2.0 * elements * 4  # read + write
    jax_gbs, numpy_gbs = moved / min(jax_copy) / 1e9, moved / min(numpy_copy) / 1e9
    return {
        "matmul": {
            "call": f"jax.jit(jnp.dot)(a, b), a and b float32 ({n}, {n})",
            "flop": flops,
            "seconds_all": matmul,
            "gflops": flops / min(matmul) / 1e9,
        },
        "bandwidth": {
            "call": f"jax.jit(lambda v: v + 1.0, donate_argnums=0)(x) and np.copyto(y, x), "
            f"x float32 "
            f"{copy_mib} MiB; bytes = read + write",
            "bytes": moved,
            "jax_seconds_all": jax_copy,
            "numpy_seconds_all": numpy_copy,
            "jax_gbs": jax_gbs,
            "numpy_gbs": numpy_gbs,
            "gbs": max(jax_gbs, numpy_gbs),
        },
    }


# --- the reference loop ----------------------------------------------------------------------


def run_reference(path: Path, predictor: str, trials: int, k: int) -> dict:
    command = [
        sys.executable,
        str(path),
        "--trials",
        str(trials),
        "--predictor",
        predictor,
        "--k",
        str(k),
    ]
    process = subprocess.run(command, check=False, capture_output=True, text=True)
    lines = [line for line in process.stdout.splitlines() if line.strip().startswith("{")]
    if process.returncode or not lines:
        raise SystemExit(
            f"throughput: the reference loop failed (exit {process.returncode}): "
            f"{shlex.join(command)}\n{process.stderr.strip()[-2000:]}\n"
            "(its dependencies: python -m pip install torch==2.13.0 pyrvo numpy)"
        )
    result = json.loads(lines[-1])
    result["command"] = scrub(shlex.join(command))
    return result


def reference_result(path: Path, predictor: str, trials: int, k: int, repeats: int) -> dict:
    # The reference's generator weights are not seeded, so its steps differ from run to run:
    # pool the runs (total trials and steps over total seconds).
    load = load_state()
    runs = [run_reference(path, predictor, trials, k) for _ in range(repeats)]
    seconds = sum(run["seconds"] for run in runs)
    steps = sum(run["steps"] for run in runs)
    return {
        "predictor": predictor,
        "k": k,
        "trials": trials,
        "runs": repeats,
        "steps_per_trial": steps / (trials * repeats),
        "seconds": seconds / repeats,
        "seconds_all": [run["seconds"] for run in runs],
        "trials_per_s": trials * repeats / seconds,
        "steps_per_s": steps / seconds,
        "command": runs[0]["command"],
        "load": load,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "raw": runs,
    }


# --- crowdjax in process ---------------------------------------------------------------------


@dataclasses.dataclass
class Arm:
    """One predictor arm as the study runs it."""

    label: str
    predictor: object
    params: object
    config: object
    weights: object  # the committed MpcWeights (one setting)


def build_arm(name: str, smoke: bool, checkpoint: str | None, num_samples: int | None = None):
    from crowdjax.predict import get_predictor
    from crowdjax.profiles import get_profile
    from crowdjax.request import build_predictor, predictor_params

    profile = get_profile(PROFILE)
    if num_samples is None:
        predictor = build_predictor(name, profile, checkpoint)
        label = name
    else:
        predictor = get_predictor(
            name, **dict(profile.wiring(name).options), num_samples=num_samples
        )
        label = f"{name} k={num_samples}"
    return Arm(
        label,
        predictor,
        predictor_params(predictor, profile, checkpoint, 0),
        profile.trial_config(name, smoke),
        profile.wiring(name).weights,
    )


def chunk_size(arm: Arm, trials: int, chunk_trials: int) -> int:
    """The chunk ``evaluate`` uses for this request (one setting, its default memory budget)."""
    import inspect

    from crowdjax import evaluate as ev

    budget = inspect.signature(ev.evaluate).parameters["memory_budget_bytes"].default
    return ev.chunk_size(arm.predictor, arm.config, trials, 1, budget, chunk_trials)


def steps_of(arm: Arm, metrics, chunk: int) -> dict:
    """Useful and run control steps of one evaluate call (module docstring)."""
    import numpy as np

    config = arm.config
    success = np.asarray(metrics.success)[0, 0]
    time_to_goal = np.asarray(metrics.time_to_goal)[0, 0]
    useful = np.where(
        success,
        np.rint(np.nan_to_num(time_to_goal) / config.world.dt),
        config.world.num_steps,
    ).astype(np.int64)
    spp = config.steps_per_prediction
    ticks = [
        math.ceil(int(useful[begin : begin + chunk].max()) / spp)
        for begin in range(0, len(useful), chunk)
    ]
    return {
        "useful_steps": int(useful.sum()),
        "run_steps": int(sum(t * spp * chunk for t in ticks)),
        "ticks_run": ticks,
        "padded": bool(len(useful) % chunk),  # the last chunk's padded lanes are unseen
        "longest_trial_steps": int(useful.max()),
        "success_rate": float(success.mean()),
        "collision_rate": float(np.asarray(metrics.collision)[0, 0].mean()),
    }


def evaluate_call(arm: Arm, trials: int, chunk_trials: int):
    import jax

    from crowdjax.evaluate import evaluate, stack_weights
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params

    study = study_params(get_profile(PROFILE))
    weights = stack_weights([arm.weights])

    def call(chunk_times: list | None = None):
        """One evaluate call; ``chunk_times`` collects the seconds since the call began at
        the end of every chunk (evaluate's ``progress`` callback, after the chunk's results
        reached the host)."""
        start = time.perf_counter()

        def progress(_done):
            if chunk_times is not None:
                chunk_times.append(time.perf_counter() - start)

        return jax.block_until_ready(
            evaluate(
                arm.predictor,
                arm.params,
                trials,
                [CONDITION],
                weights,
                arm.config,
                study,
                seed=0,
                chunk_trials=chunk_trials,
                progress=progress,
            )
        )

    return call


def timed_rate(arm: Arm, trials: int, chunk_trials: int, repeats: int) -> dict:
    """``repeats`` timed calls of ``trials`` trials (already compiled), pooled."""
    call = evaluate_call(arm, trials, chunk_trials)
    load = load_state()
    seconds_all, chunk_seconds = [], []
    for _ in range(repeats):
        ends = []
        start = time.perf_counter()
        metrics = call(ends)
        seconds_all.append(time.perf_counter() - start)
        chunk_seconds.append([b - a for a, b in zip([0.0, *ends[:-1]], ends)])
    seconds = sum(seconds_all) / repeats  # seeded: every call runs the same steps
    chunk = chunk_size(arm, trials, chunk_trials)
    steps = steps_of(arm, metrics, chunk)
    return {
        "trials": trials,
        "chunk": chunk,
        "chunks": -(-trials // chunk),
        "runs": repeats,
        "seconds": seconds,
        "seconds_all": seconds_all,
        "trials_per_s": trials / seconds,
        "useful_steps_per_s": steps["useful_steps"] / seconds,
        "run_steps_per_s": steps["run_steps"] / seconds,
        "useful_steps_per_trial": steps["useful_steps"] / trials,
        "run_steps_per_trial": steps["run_steps"] / trials,
        **{k: v for k, v in steps.items() if k not in ("useful_steps", "run_steps")},
        "useful_steps": steps["useful_steps"],
        "run_steps": steps["run_steps"],
        # per timed call, the seconds of every chunk (the first includes evaluate's set-up)
        "chunk_seconds": chunk_seconds,
        "load": load,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }


def measure_arm(arm: Arm, sizes: list[int], chunk_trials: int, repeats: int) -> dict:
    """The rate at every size after compilation, and the compile time.

    Every size is called once untimed-for-the-rate first (``first_call_s``): the first size
    compiles the chunk program (one for every size with the same chunk), and a new size also
    compiles ``evaluate``'s host-side glue for its number of chunks (slices and the final
    concatenation, a fraction of a second). The compile time of a chunk shape is the first call
    of the first size with that chunk minus the timed call of the same size."""
    compiled: dict[int, dict] = {}
    by_size = {}
    for trials in sizes:
        chunk = chunk_size(arm, trials, chunk_trials)
        note(f"  {arm.label}: {trials} trials, first call ...")
        load = load_state()
        start = time.perf_counter()
        evaluate_call(arm, trials, chunk_trials)()
        first = time.perf_counter() - start
        note(f"  {arm.label}: {trials} trials, timed ...")
        rate = timed_rate(arm, trials, chunk_trials, repeats)
        rate["first_call_s"] = first
        by_size[str(trials)] = rate
        note(f"    {rate['trials_per_s']:.1f} trials/s ({first:.1f} s first call)")
        if chunk not in compiled:
            compiled[chunk] = {
                "chunk": chunk,
                "trials": trials,
                "first_call_s": first,
                "timed_call_s": rate["seconds"],
                "compile_s": first - rate["seconds"],
                "load": load,
            }
    rates = [by_size[str(s)]["trials_per_s"] for s in sizes]
    return {
        "predictor": arm.label,
        "k": arm.predictor.num_samples,
        "steps_per_prediction": arm.config.steps_per_prediction,
        "compile": list(compiled.values()),
        "compile_s": next(iter(compiled.values()))["compile_s"],
        "sizes": by_size,
        "largest_over_smallest": rates[-1] / rates[0],
    }


# --- roofline --------------------------------------------------------------------------------


@contextlib.contextmanager
def loops_unrolled():
    """Trace with every ``lax.scan`` (and so every static ``fori_loop`` and Flax ``nn.scan``)
    fully unrolled, so XLA's cost analysis counts every iteration."""
    import jax
    from jax._src.lax.control_flow import loops

    original = loops.scan

    def scan(f, init, xs=None, length=None, reverse=False, unroll=1, **options):
        return original(f, init, xs, length, reverse, unroll=True, **options)

    loops.scan = jax.lax.scan = scan
    try:
        yield
    finally:
        loops.scan = jax.lax.scan = original


def _cost(compiled) -> dict:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):
        analysis = analysis[0]
    return {
        "flops": float(analysis.get("flops", 0.0)),
        "bytes": float(analysis.get("bytes accessed", 0.0)),
        "transcendentals": float(analysis.get("transcendentals", 0.0)),
        "while_loops_left": compiled.as_text().count(" while("),
    }


def tick_costs(arm: Arm, batch: int) -> dict:
    """XLA's cost of one tick of ``batch`` trials (and of its prediction alone), as compiled
    (loop bodies once) and with every loop unrolled."""
    import jax
    import jax.numpy as jnp

    from crowdjax.evaluate import condition_ids, scene_and_key
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params
    from crowdjax.rollout import _initial_loop, _tick
    from crowdjax.types import ControllerParams

    config, predictor = arm.config, arm.predictor
    study = study_params(get_profile(PROFILE))
    condition = condition_ids([CONDITION])[0]
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(batch))
    scenes, predictor_keys = jax.vmap(lambda k: scene_and_key(k, condition, study, config))(keys)
    weights = jax.tree.map(
        lambda w: jnp.broadcast_to(jnp.asarray(w, jnp.float32), (batch,)), arm.weights
    )
    controller_params = ControllerParams(weights, study.cost)
    controller_axes = ControllerParams(0, None)
    initial = functools.partial(_initial_loop, config=config)
    loop = jax.vmap(initial, in_axes=(0, controller_axes))(scenes, controller_params)

    def tick():  # a fresh function per variant: jit's trace cache must not serve the other
        per_trial = functools.partial(
            _tick, study.sim, arm.params, predictor=predictor, config=config
        )
        return jax.jit(jax.vmap(per_trial, in_axes=(None, 0, 0, 0, controller_axes)))

    def predict():
        return jax.jit(jax.vmap(functools.partial(predictor.predict, arm.params)))

    tick_args = (jnp.asarray(0), loop, predictor_keys, scenes, controller_params)
    history = loop.buffer[:, :: config.history_stride]
    agents = jnp.concatenate([jnp.ones((batch, 1), bool), scenes.human_valid], axis=1)
    valid = loop.observed[:, :: config.history_stride] & agents[:, None, :]  # (B, T, 1 + N)
    predict_args = (predictor_keys, history, valid)
    result = {}
    for label, make, arguments in (
        ("tick", tick, tick_args),
        ("prediction", predict, predict_args),
    ):
        compiled = make().lower(*arguments).compile()
        result[f"{label}_rolled"] = _cost(compiled)
        # the code as it runs (loops rolled), alone: best of 5 calls
        seconds = best_time(lambda c=compiled, a=arguments: jax.block_until_ready(c(*a)), 5)
        result[f"{label}_rolled"]["seconds_all"] = seconds
        start = time.perf_counter()
        with loops_unrolled():
            lowered = make().lower(*arguments)
        result[label] = _cost(lowered.compile())
        if result[label]["while_loops_left"]:
            note(
                f"  warning: {result[label]['while_loops_left']} while loops left in the "
                f"unrolled {label} of {arm.label}: their bodies are counted once"
            )
        result[label]["compile_s"] = time.perf_counter() - start
    return result


def roofline(arm: Arm, batch: int, rate: dict, peaks: dict) -> dict:
    """FLOP and bytes per trial-step of ``arm`` and where its measured rate sits."""
    costs = tick_costs(arm, batch)
    spp = arm.config.steps_per_prediction
    per_step = batch * spp
    flops = costs["tick"]["flops"] / per_step
    moved = costs["tick"]["bytes"] / per_step
    peak_gflops = peaks["matmul"]["gflops"]
    peak_gbs = peaks["bandwidth"]["gbs"]
    intensity = flops / moved
    attainable = min(peak_gflops, intensity * peak_gbs)
    achieved = flops * rate["run_steps_per_s"] / 1e9
    useful = flops * rate["useful_steps_per_s"] / 1e9
    return {
        "predictor": arm.label,
        "batch": batch,
        "steps_per_prediction": spp,
        "flops_per_trial_step": flops,
        "bytes_per_trial_step": moved,
        "transcendentals_per_trial_step": costs["tick"]["transcendentals"] / per_step,
        "prediction_flops_per_trial_step": costs["prediction"]["flops"] / per_step,
        "prediction_bytes_per_trial_step": costs["prediction"]["bytes"] / per_step,
        "rolled_flops_per_trial_step": costs["tick_rolled"]["flops"] / per_step,
        "intensity_flop_per_byte": intensity,
        "machine_balance_flop_per_byte": peak_gflops / peak_gbs,
        "roof": "compute" if intensity >= peak_gflops / peak_gbs else "memory",
        "attainable_gflops": attainable,
        "rate_from": f"{rate['trials']} trials",
        "run_steps_per_s": rate["run_steps_per_s"],
        "useful_steps_per_s": rate["useful_steps_per_s"],
        "achieved_gflops": achieved,
        "achieved_gbs": moved * rate["run_steps_per_s"] / 1e9,
        "useful_gflops": useful,
        "fraction_of_attainable": achieved / attainable,
        "fraction_of_peak_gbs": moved * rate["run_steps_per_s"] / 1e9 / peak_gbs,
        "time_per_trial_step_us": 1e6 / rate["run_steps_per_s"],
        "tick_alone_time_per_trial_step_us": 1e6
        * min(costs["tick_rolled"]["seconds_all"])
        / per_step,
        "prediction_alone_time_per_trial_step_us": 1e6
        * min(costs["prediction_rolled"]["seconds_all"])
        / per_step,
        "roofline_time_per_trial_step_us": 1e6
        * max(flops / (peak_gflops * 1e9), moved / (peak_gbs * 1e9)),
        "costs": costs,
    }


# --- end to end ------------------------------------------------------------------------------


def end_to_end(name: str, trials: int, smoke: bool, checkpoint: str | None) -> dict:
    folder = Path(tempfile.mkdtemp(prefix="crowdjax-throughput-"))
    out = folder / f"run-{name}"
    arguments = [
        "run",
        "--conditions",
        CONDITION,
        "--predictors",
        name,
        "--trials",
        str(trials),
        "--out",
        str(out),
    ]
    if smoke:
        arguments.append("--smoke")
    if checkpoint:
        arguments += ["--checkpoint", checkpoint]
    command = [sys.executable, "-m", "crowdjax.cli", *arguments]
    # Cold: compiled from scratch, not read back from the command's compilation cache.
    environment = {**os.environ, "CROWDJAX_JAX_CACHE": "off"}
    load = load_state()
    start = time.perf_counter()
    process = subprocess.run(
        command, check=False, capture_output=True, text=True, cwd=REPO, env=environment
    )
    wall = time.perf_counter() - start
    files = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    shutil.rmtree(folder, ignore_errors=True)
    if process.returncode:
        raise SystemExit(
            f"throughput: {shlex.join(command)} failed (exit {process.returncode}):\n"
            f"{process.stderr.strip()[-2000:]}"
        )
    return {
        "predictor": name,
        "trials": trials,
        "command": shlex.join(["crowdjax", *[a if a != str(out) else "DIR" for a in arguments]]),
        "wall_s": wall,
        "trials_per_s": trials / wall,
        "files": files,
        "load": load,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }


# --- the run ---------------------------------------------------------------------------------


def measure(args) -> dict:
    reference_path = args.reference.expanduser().resolve()
    skip = set(args.skip)
    need_reference = "reference" not in skip
    if need_reference and not reference_path.is_file():
        raise SystemExit(
            f"throughput: reference loop not found at {reference_path} (pass --reference PATH "
            "or --skip reference)"
        )
    began = datetime.datetime.now().astimezone()
    report = {
        "date": began.isoformat(timespec="seconds"),
        "command": scrub(shlex.join(["python", "benchmarks/throughput.py", *sys.argv[1:]])),
        "settings": {
            "smoke": args.smoke,
            "profile": PROFILE,
            "condition": CONDITION,
            "predictors": args.predictors,
            "batch_sizes": args.batch_sizes,
            "chunk_trials": args.chunk_trials,
            "samples": args.samples,
            "samples_trials": args.samples_trials,
            "roofline_batch": args.roofline_batch,
            "end_to_end_trials": args.end_to_end_trials,
            "end_to_end": args.end_to_end,
            "reference": scrub(str(reference_path)),
            "reference_k": args.k,
            "trials_reference": {
                n: args.trials_reference or t for n, t in DEFAULT_REFERENCE_TRIALS.items()
            },
            "repeats": args.repeats,
            "checkpoint": scrub(args.checkpoint) if args.checkpoint else "the profile's",
            "skip": sorted(skip),
            "cpu_devices": args.cpu_devices,
        },
        "machine": machine(),
        "load_start": load_state(),
    }
    note(f"load at start: {report['load_start']['loadavg']}")

    if "peak" not in skip:
        note("peaks: matmul and copy ...")
        load = load_state()
        report["peak"] = measure_peaks(args.matmul_size, args.copy_mib)
        report["peak"]["load"] = load

    keep(report, args.out)  # what is measured so far survives a later failure
    if need_reference:
        report["reference"] = {}
        for name, trials in DEFAULT_REFERENCE_TRIALS.items():
            trials = args.trials_reference or trials
            note(f"reference {name} (k={args.k}): {trials} trials ...")
            report["reference"][name] = reference_result(
                reference_path, name, trials, args.k, args.repeats
            )

    keep(report, args.out)  # what is measured so far survives a later failure
    arms = {}
    if "batch" in skip and "roofline" not in skip:
        raise SystemExit("throughput: the roofline needs the batch part's rates (--skip batch)")
    if "batch" not in skip:
        report["batch"] = {}
        for name in args.predictors:
            note(f"crowdjax {name}: batch sizes {args.batch_sizes} ...")
            arms[name] = build_arm(name, args.smoke, args.checkpoint)
            report["batch"][name] = measure_arm(
                arms[name], args.batch_sizes, args.chunk_trials, args.repeats
            )

    keep(report, args.out)  # what is measured so far survives a later failure
    if "samples" not in skip:
        report["samples"] = {}
        for k in args.samples:
            note(f"crowdjax cv with num_samples={k}: {args.samples_trials} trials ...")
            arm = build_arm("cv", args.smoke, args.checkpoint, num_samples=k)
            report["samples"][str(k)] = measure_arm(
                arm, [args.samples_trials], args.chunk_trials, args.repeats
            )

    keep(report, args.out)  # what is measured so far survives a later failure
    if "reference" in report and "batch" in report:
        report["ratios"] = {}
        largest = str(args.batch_sizes[-1])
        for name, reference_name in IN_PROCESS_PAIRS.items():
            if name not in report["batch"]:
                continue
            ours, theirs = (
                report["batch"][name]["sizes"][largest],
                report["reference"][reference_name],
            )
            report["ratios"][name] = {
                "crowdjax": f"{name}, {largest} trials, after compilation",
                "reference": f"{reference_name}, k={theirs['k']}",
                "trials_per_s": ours["trials_per_s"] / theirs["trials_per_s"],
                "useful_steps_per_s": ours["useful_steps_per_s"] / theirs["steps_per_s"],
            }

    keep(report, args.out)  # what is measured so far survives a later failure
    if "peak" in report and "roofline" not in skip:
        report["roofline"] = {}
        largest = str(args.batch_sizes[-1])
        for name in args.predictors:
            note(f"roofline {name}: one tick of {args.roofline_batch} trials, loops unrolled ...")
            load = load_state()
            report["roofline"][name] = roofline(
                arms[name],
                args.roofline_batch,
                report["batch"][name]["sizes"][largest],
                report["peak"],
            )
            report["roofline"][name]["load"] = load

    keep(report, args.out)  # what is measured so far survives a later failure
    if "end-to-end" not in skip:
        report["end_to_end"] = {}
        for name in args.end_to_end:
            note(
                f"end to end: crowdjax run --predictors {name} --trials "
                f"{args.end_to_end_trials} ..."
            )
            result = end_to_end(name, args.end_to_end_trials, args.smoke, args.checkpoint)
            reference_name = END_TO_END[name]
            if "reference" in report:
                theirs = report["reference"][reference_name]
                result["reference"] = f"{reference_name}, k={theirs['k']}"
                result["ratio_trials_per_s"] = result["trials_per_s"] / theirs["trials_per_s"]
            report["end_to_end"][name] = result
            note(f"  {result['wall_s']:.1f} s")

    keep(report, args.out)  # what is measured so far survives a later failure
    if "devices" not in skip and "batch" in report and args.cpu_devices > 1:
        largest = args.batch_sizes[-1]
        note(f"devices: the batch part at {largest} trials on one CPU device ...")
        one = one_device_batch(args, largest)
        report["devices"] = {}
        for name in args.predictors:
            ours = report["batch"][name]["sizes"][str(largest)]["trials_per_s"]
            alone = one[name]["sizes"][str(largest)]["trials_per_s"]
            report["devices"][name] = {
                "trials": largest,
                "devices": args.cpu_devices,
                "trials_per_s": ours,
                "one_device_trials_per_s": alone,
                "ratio": ours / alone,
                "one_device_load": one[name]["sizes"][str(largest)]["load"],
            }

    keep(report, args.out)  # what is measured so far survives a later failure
    report["load_end"] = load_state()
    report["goals"] = goals(report)
    return report


def keep(report: dict, out: Path | None) -> None:
    """Write the results measured so far (marked partial) to ``out``."""
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({**report, "partial": True}, indent=2) + "\n")


def one_device_batch(args, trials: int) -> dict:
    """The batch part at ``trials`` trials in a subprocess of this script on one CPU device."""
    out = Path(tempfile.mkdtemp(prefix="crowdjax-throughput-")) / "one.json"
    skip = ",".join(p for p in PARTS if p != "batch")
    command = [
        sys.executable, str(Path(__file__).resolve()), "--cpu-devices", "1", "--skip", skip,
        "--predictors", ",".join(args.predictors), "--batch-sizes", str(trials),
        "--chunk-trials", str(args.chunk_trials), "--repeats", str(args.repeats),
        "--out", str(out),
    ]  # fmt: skip
    if args.checkpoint:
        command += ["--checkpoint", args.checkpoint]
    if args.smoke:
        command.append("--smoke")  # its batch sizes, the largest of which is ``trials``
    process = subprocess.run(command, check=False, capture_output=True, text=True, cwd=REPO)
    if process.returncode:
        raise SystemExit(f"throughput: the one-device run failed:\n{process.stderr[-2000:]}")
    result = json.loads(out.read_text())["batch"]
    shutil.rmtree(out.parent, ignore_errors=True)
    return result


def goals(report: dict) -> list[dict]:
    """Issue 9's goals against this run (only those the run measured)."""
    rows = []
    batch = report.get("batch", {})
    sizes = report["settings"]["batch_sizes"]
    if batch and 4096 in sizes:
        for name, target in RATE_GOALS.items():
            if name in batch:
                measured = batch[name]["sizes"]["4096"]["trials_per_s"]
                rows.append(
                    {
                        "goal": f"{name} trials/s at 4096 trials",
                        "target": f">= {target:g}",
                        "measured": measured,
                        "met": measured >= target,
                    }
                )
    if batch and 512 in sizes and 4096 in sizes:
        for name in batch:
            measured = (
                batch[name]["sizes"]["4096"]["trials_per_s"]
                / batch[name]["sizes"]["512"]["trials_per_s"]
            )
            rows.append(
                {
                    "goal": f"{name} rate at 4096 / rate at 512",
                    "target": f">= {FLAT_GOAL:g}",
                    "measured": measured,
                    "met": measured >= FLAT_GOAL,
                }
            )
    for name, entry in batch.items():
        rows.append(
            {
                "goal": f"{name} compile time (s)",
                "target": f"< {COMPILE_GOAL_S:g}",
                "measured": entry["compile_s"],
                "met": entry["compile_s"] < COMPILE_GOAL_S,
            }
        )
    for name, entry in report.get("end_to_end", {}).items():
        if "ratio_trials_per_s" in entry:
            rows.append(
                {
                    "goal": f"end-to-end {name} / reference {entry['reference']} (trials/s)",
                    "target": f">= {END_TO_END_GOAL:g}x",
                    "measured": entry["ratio_trials_per_s"],
                    "met": entry["ratio_trials_per_s"] >= END_TO_END_GOAL,
                }
            )
    return rows


# --- report ----------------------------------------------------------------------------------


def _load(entry: dict) -> str:
    """1-min load average before (-> after) a measurement, and how many other processes were
    busy (>= 10 % of a CPU) when it began."""
    text = f"{entry['load']['loadavg'][0]:.2f}"
    if "loadavg_after" in entry:
        text += f" → {entry['loadavg_after'][0]:.2f}"
    if entry["load"]["busy"]:
        text += f" ({len(entry['load']['busy'])} busy)"
    return text


def _chunks(entry: dict) -> str:
    """Min / median / max seconds of the chunks of the timed calls (the first chunk of a call
    includes evaluate's set-up)."""
    import statistics

    times = [t for call in entry["chunk_seconds"] for t in call]
    if not times:
        return ""
    return f"{min(times):.2f} / {statistics.median(times):.2f} / {max(times):.2f}"


def markdown(report: dict) -> str:
    """The tables of a results JSON (what benchmarks/README.md shows)."""
    out = []
    add = out.append
    if "peak" in report:
        peak = report["peak"]
        add("**Peaks**\n")
        add("| measure | call | best of | seconds (best) | rate | load (1 min) |")
        add("|---|---|---:|---:|---:|---:|")
        m, b = peak["matmul"], peak["bandwidth"]
        add(
            f"| float32 matmul | {m['call']} | {len(m['seconds_all'])} "
            f"| {min(m['seconds_all']):.3f} | **{m['gflops']:.1f} GFLOP/s** | {_load(peak)} |"
        )
        add(
            f"| copy, XLA | `x + 1.0`, {b['bytes'] / 2**20 / 2:.0f} MiB read + written "
            f"| {len(b['jax_seconds_all'])} | {min(b['jax_seconds_all']):.4f} "
            f"| {b['jax_gbs']:.1f} GB/s | {_load(peak)} |"
        )
        add(
            f"| copy, NumPy | `np.copyto`, same bytes | {len(b['numpy_seconds_all'])} "
            f"| {min(b['numpy_seconds_all']):.4f} | {b['numpy_gbs']:.1f} GB/s | {_load(peak)} |"
        )
        add("")
    if "reference" in report:
        add("**Reference loop** (one trial at a time)\n")
        add("| command | trials | steps/trial | seconds | trials/s | steps/s | load (1 min) |")
        add("|---|---:|---:|---:|---:|---:|---:|")
        for r in report["reference"].values():
            add(
                f"| `{r['command']}` | {r['trials'] * r['runs']} | {r['steps_per_trial']:.1f} "
                f"| {r['seconds']:.2f} | {r['trials_per_s']:.2f} | {r['steps_per_s']:.0f} "
                f"| {_load(r)} |"
            )
        add("")
    if "batch" in report:
        add("**Batch-size scaling** (after compilation)\n")
        add(
            "| predictor | k | trials | seconds | trials/s | useful steps/trial "
            "| run steps/trial | useful steps/s | run steps/s | chunk s: min / median / max "
            "| success | load (1 min) |"
        )
        add("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for name, entry in report["batch"].items():
            for size, r in entry["sizes"].items():
                add(
                    f"| {name} | {entry['k']} | {size} | {r['seconds']:.2f} "
                    f"| **{r['trials_per_s']:.1f}** | {r['useful_steps_per_trial']:.1f} "
                    f"| {r['run_steps_per_trial']:.1f} | {r['useful_steps_per_s']:.0f} "
                    f"| {r['run_steps_per_s']:.0f} | {_chunks(r)} | {r['success_rate']:.3f} "
                    f"| {_load(r)} |"
                )
        add("")
        add("**Compile time** (first call minus a timed call of the same size)\n")
        add(
            "| predictor | chunk | first call (s) | timed call (s) | compile (s) "
            "| rate largest / smallest size | load (1 min) |"
        )
        add("|---|---:|---:|---:|---:|---:|---:|")
        for name, entry in report["batch"].items():
            c = entry["compile"][0]
            add(
                f"| {name} | {c['chunk']} | {c['first_call_s']:.1f} | {c['timed_call_s']:.2f} "
                f"| **{c['compile_s']:.1f}** | {entry['largest_over_smallest']:.2f} "
                f"| {_load(c)} |"
            )
        add("")
    if "devices" in report:
        add("**Devices** (the batch part's largest size; one CPU device in a subprocess)\n")
        add("| predictor | trials | devices | trials/s | on one device | ratio | load (1 min) |")
        add("|---|---:|---:|---:|---:|---:|---:|")
        for name, r in report["devices"].items():
            add(
                f"| {name} | {r['trials']} | {r['devices']} | {r['trials_per_s']:.1f} "
                f"| {r['one_device_trials_per_s']:.1f} | **{r['ratio']:.2f}x** "
                f"| {_load({'load': r['one_device_load']})} |"
            )
        add("")
    if "samples" in report:
        add('**Sample-count scaling** (`get_predictor("cv", num_samples=k)`, after compilation)\n')
        add("| k | trials | seconds | trials/s | run steps/s | compile (s) | load (1 min) |")
        add("|---:|---:|---:|---:|---:|---:|---:|")
        for k, entry in report["samples"].items():
            for size, r in entry["sizes"].items():
                add(
                    f"| {k} | {size} | {r['seconds']:.2f} | **{r['trials_per_s']:.1f}** "
                    f"| {r['run_steps_per_s']:.0f} | {entry['compile_s']:.1f} | {_load(r)} |"
                )
        add("")
    if "ratios" in report or "end_to_end" in report:
        add("**Against the reference loop** (trials/s ratios)\n")
        add("| crowdjax | reference | crowdjax trials/s | reference trials/s | ratio |")
        add("|---|---|---:|---:|---:|")
        largest = str(report["settings"]["batch_sizes"][-1])
        for name, ratio in report.get("ratios", {}).items():
            reference = report["reference"][ratio["reference"].split(",")[0]]
            ours = report["batch"][name]["sizes"][largest]["trials_per_s"]
            add(
                f"| {name}, {largest} trials, after compilation | {ratio['reference']} "
                f"| {ours:.1f} | {reference['trials_per_s']:.2f} "
                f"| **{ratio['trials_per_s']:.1f}x** |"
            )
        for e in report.get("end_to_end", {}).values():
            reference = report.get("reference", {}).get(e.get("reference", "").split(",")[0])
            if reference is None:
                continue
            add(
                f"| end to end: `{e['command']}` ({e['wall_s']:.1f} s wall) "
                f"| {e['reference']} | {e['trials_per_s']:.1f} "
                f"| {reference['trials_per_s']:.2f} | **{e['ratio_trials_per_s']:.1f}x** |"
            )
        add("")
    if "roofline" in report:
        peak = report["peak"]
        add(
            f"**Roofline** (per trial-step; peaks {peak['matmul']['gflops']:.1f} GFLOP/s, "
            f"{peak['bandwidth']['gbs']:.1f} GB/s, balance "
            f"{peak['matmul']['gflops'] / peak['bandwidth']['gbs']:.1f} FLOP/byte)\n"
        )
        add(
            "| predictor | FLOP | of which prediction | bytes | FLOP/byte | roof "
            "| attainable GFLOP/s | run steps/s | achieved GFLOP/s | of attainable "
            "| achieved GB/s | us per trial-step: in evaluate / tick alone / its prediction "
            "alone / roofline |"
        )
        add("|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|")
        for name, r in report["roofline"].items():
            add(
                f"| {name} | {r['flops_per_trial_step'] / 1e3:.1f} k "
                f"| {r['prediction_flops_per_trial_step'] / 1e3:.1f} k "
                f"| {r['bytes_per_trial_step'] / 1e3:.1f} k "
                f"| {r['intensity_flop_per_byte']:.2f} | {r['roof']} "
                f"| {r['attainable_gflops']:.1f} | {r['run_steps_per_s']:.0f} "
                f"| {r['achieved_gflops']:.2f} | {100 * r['fraction_of_attainable']:.1f} % "
                f"| {r['achieved_gbs']:.2f} | {r['time_per_trial_step_us']:.1f} / "
                f"{r['tick_alone_time_per_trial_step_us']:.1f} / "
                f"{r['prediction_alone_time_per_trial_step_us']:.1f} / "
                f"{r['roofline_time_per_trial_step_us']:.2f} |"
            )
        add("")
    if report.get("goals"):
        add("**Issue 9's goals**\n")
        add("| goal | target | measured | met |")
        add("|---|---:|---:|---|")
        for g in report["goals"]:
            add(
                f"| {g['goal']} | {g['target']} | {g['measured']:.2f} "
                f"| {'yes' if g['met'] else '**no**'} |"
            )
        add("")
    return "\n".join(out)


def use_cpu_devices(count: int | None) -> int:
    """Set JAX's CPU device count (before JAX starts; default one per core, as ``crowdjax
    run`` does); the count set."""
    if count is None:
        from crowdjax.cli import cpu_cores

        count = cpu_cores()
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
    flags.append(f"--xla_force_host_platform_device_count={count}")
    os.environ["XLA_FLAGS"] = " ".join(flags)
    return count


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.report is not None:
        print(markdown(json.loads(args.report.read_text())))
        return
    args.cpu_devices = use_cpu_devices(args.cpu_devices)
    report = measure(args)
    print(markdown(report))
    start, end = report["load_start"], report["load_end"]
    print(f"load average {start['loadavg']} at the start, {end['loadavg']} at the end")
    for label, state in (("start", start), ("end", end)):
        if state["busy"]:
            print(f"other busy processes at the {label}: " + "; ".join(state["busy"]))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {scrub(str(args.out.resolve()))}")


if __name__ == "__main__":
    main()
