"""Throughput yardstick: crowdjax's batched closed loop against the reference Python loop.

One command runs, on the same machine and interleaved (reference, then crowdjax, per predictor):

* the reference pipeline a user would write without crowdjax
  (``<repo>/../shared/bench/reference_loop.py``: a Python loop over 0.1 s steps, ORCA humans from
  RVO2 via ``pyrvo``, an S-GAN-sized PyTorch generator, a NumPy sampling MPC), as a subprocess,
  for ``--predictor cv`` and ``--predictor sgan --k 20``;
* crowdjax's batched closed loop on the ``cooperative`` condition,
  ``crowdjax.evaluate.evaluate(predictor, params, trials, ["cooperative"],
  stack_weights([MpcWeights()]), TrialConfig(), StudyParams(), seed=0)``, for ``cv`` and
  ``sgan-20`` (the ``checkpoints/sgan_eth`` weights), timed without compilation.

It prints a Markdown table and writes a JSON file (``--out``, default
``benchmarks/results.json``) with both pipelines' results, the ratios crowdjax / reference of
trials/s and control steps/s, and the machine. Run from anywhere::

    python benchmarks/throughput.py            # defaults: 30 / 10 reference trials, 512 crowdjax
    python benchmarks/throughput.py --smoke    # 2 reference trials, 16 crowdjax trials

Control steps of a crowdjax trial: ``time_to_goal / dt`` for a success, else the time limit
(``num_steps`` = 300; a trial ends only on success or timeout). The reference counts its steps the
same way (steps until the goal, at most 300).

Compilation: ``evaluate`` builds a fresh ``jax.jit`` on every call (``make_batch``), so a second
call compiles again. This script memoizes ``crowdjax.evaluate.make_batch`` (same predictor,
config and seed give the same jitted function), calls ``evaluate`` once with the same number of
trials (compiles the same chunk shape; its time is reported as ``first_call_s``) and times the
following call(s). Nothing else of ``evaluate`` changes.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import inspect
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REFERENCE = REPO.parent / "shared" / "bench" / "reference_loop.py"
DEFAULT_CHECKPOINT = REPO / "checkpoints" / "sgan_eth"
DEFAULT_OUT = REPO / "benchmarks" / "results.json"

# (crowdjax predictor, reference --predictor)
PAIRS = (("cv", "cv"), ("sgan-20", "sgan"))
DEFAULT_REFERENCE_TRIALS = {"cv": 30, "sgan": 10}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--reference",
        type=Path,
        default=DEFAULT_REFERENCE,
        help="the reference loop (default: <repo>/../shared/bench/reference_loop.py)",
    )
    parser.add_argument(
        "--trials-reference",
        type=int,
        default=None,
        help="reference trials per predictor (default: 30 for cv, 10 for sgan)",
    )
    parser.add_argument(
        "--trials-crowdjax",
        type=int,
        default=512,
        help="crowdjax trials per predictor (default: 512)",
    )
    parser.add_argument("--k", type=int, default=20, help="reference samples per prediction")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=DEFAULT_CHECKPOINT,
        help="S-GAN checkpoint of sgan-20 (default: <repo>/checkpoints/sgan_eth)",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="timed runs of each pipeline, pooled (total work over total time)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny run: 2 reference trials, 16 crowdjax trials; writes no JSON "
        "unless --out is given",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON results (default: benchmarks/results.json; none with --smoke)",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.trials_reference, args.trials_crowdjax = 2, 16
    elif args.out is None:
        args.out = DEFAULT_OUT
    for name in ("trials_reference", "trials_crowdjax", "repeats", "k"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    return args


# --- the machine -----------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def busy_processes(min_cpu: float = 10.0) -> list[str]:
    """Other processes using at least ``min_cpu`` % CPU (``ps``), to say whether the machine was
    shared during the measurement."""
    try:
        listing = subprocess.run(
            ["ps", "-eo", "pid,pcpu,args", "--sort=-pcpu"],
            check=False,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    busy = []
    for line in listing.splitlines()[1:]:
        pid, cpu, command = (line.split(None, 2) + ["", ""])[:3]
        try:
            if int(pid) == os.getpid() or float(cpu) < min_cpu:
                continue
        except ValueError:
            continue
        busy.append(f"{cpu}% {command[:160]}")
    return busy


def package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict:
    import jax

    return {
        "nproc": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "cpu_model": cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "torch": package_version("torch"),
        "pyrvo": package_version("pyrvo"),
        "numpy": package_version("numpy"),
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
    result["command"] = shlex.join(["python", str(path), *command[2:]])
    return result


def reference_result(path: Path, predictor: str, trials: int, k: int, repeats: int) -> dict:
    # The reference's generator weights are not seeded, so its steps differ from run to run:
    # pool the runs (total trials and steps over total seconds).
    runs = [run_reference(path, predictor, trials, k) for _ in range(repeats)]
    seconds = sum(run["seconds"] for run in runs)
    steps = sum(run["steps"] for run in runs)
    return {
        "pipeline": "reference",
        "predictor": predictor,
        "k": k,
        "trials": trials,
        "runs": repeats,
        "steps": steps / repeats,
        "steps_per_trial": steps / (trials * repeats),
        "seconds": seconds / repeats,
        "seconds_all": [run["seconds"] for run in runs],
        "trials_per_s": trials * repeats / seconds,
        "steps_per_s": steps / seconds,
        "command": runs[0]["command"],
        "raw": runs,
    }


# --- crowdjax --------------------------------------------------------------------------------


def reuse_compiled_batches() -> None:
    """Memoize ``crowdjax.evaluate.make_batch`` so a second ``evaluate`` call reuses the
    compiled function of the first (``evaluate`` calls ``jax.jit`` afresh otherwise)."""
    import crowdjax.evaluate as evaluate_module

    if not hasattr(evaluate_module.make_batch, "cache_info"):
        evaluate_module.make_batch = functools.lru_cache(maxsize=None)(evaluate_module.make_batch)


def crowdjax_result(name: str, trials: int, checkpoint: Path, repeats: int) -> dict:
    import jax
    import numpy as np

    import crowdjax.evaluate as evaluate_module
    from crowdjax.config import MpcWeights
    from crowdjax.evaluate import StudyParams, bytes_per_trial, stack_weights
    from crowdjax.predict import get_predictor
    from crowdjax.rollout import TrialConfig

    reuse_compiled_batches()
    if name == "cv":
        predictor, params = get_predictor("cv"), {}
    else:
        if not checkpoint.is_dir():
            raise SystemExit(
                f"throughput: S-GAN checkpoint not found at {checkpoint} (pass --checkpoint DIR)"
            )
        predictor = get_predictor(name, checkpoint=str(checkpoint))
        params = predictor.init(jax.random.key(0))
    weights = stack_weights([MpcWeights()])
    config, study = TrialConfig(), StudyParams()
    budget = inspect.signature(evaluate_module.evaluate).parameters["memory_budget_bytes"].default
    chunk = min(trials, max(1, budget // bytes_per_trial(predictor, config)))

    def call():
        metrics = evaluate_module.evaluate(
            predictor, params, trials, ["cooperative"], weights, config, study, seed=0
        )
        return jax.block_until_ready(metrics)

    start = time.perf_counter()
    call()  # compiles the chunk shape, then runs once
    first_call = time.perf_counter() - start
    seconds_all = []
    for _ in range(repeats):
        start = time.perf_counter()
        metrics = call()
        seconds_all.append(time.perf_counter() - start)
    seconds = sum(seconds_all) / repeats  # seeded: every run takes the same steps

    success = np.asarray(metrics.success)[0, 0]
    time_to_goal = np.asarray(metrics.time_to_goal)[0, 0]
    per_trial = np.where(
        success, np.rint(np.nan_to_num(time_to_goal) / config.world.dt), config.world.num_steps
    )
    steps = int(per_trial.sum())
    return {
        "pipeline": "crowdjax",
        "predictor": name,
        "k": predictor.num_samples,
        "trials": trials,
        "runs": repeats,
        "chunk": chunk,
        "chunks": -(-trials // chunk),
        "steps": steps,
        "steps_per_trial": steps / trials,
        "success_rate": float(success.mean()),
        "collision_rate": float(np.asarray(metrics.collision)[0, 0].mean()),
        "first_call_s": first_call,
        "seconds": seconds,
        "seconds_all": seconds_all,
        "trials_per_s": trials / seconds,
        "steps_per_s": steps / seconds,
        "call": f"evaluate(get_predictor({name!r}"
        + ("" if name == "cv" else ", checkpoint=...")
        + f"), params, {trials}, "
        "['cooperative'], stack_weights([MpcWeights()]), TrialConfig(), StudyParams(), "
        "seed=0)",
    }


# --- report ----------------------------------------------------------------------------------


def table(results: dict) -> str:
    rows = [
        (
            "| predictor | pipeline | trials | steps/trial | seconds | trials/s | steps/s "
            "| crowdjax / reference (trials/s) | crowdjax / reference (steps/s) |"
        ),
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, entry in results.items():
        for side in ("reference", "crowdjax"):
            r = entry[side]
            label = (
                f"reference ({r['predictor']}, k={r['k']})"
                if side == "reference"
                else f"crowdjax ({r['predictor']})"
            )
            ratio = entry["ratio"]
            ratios = (
                f"**{ratio['trials_per_s']:.1f}x** | **{ratio['steps_per_s']:.1f}x**"
                if side == "crowdjax"
                else " | "
            )
            rows.append(
                f"| {name} | {label} | {r['trials']} | {r['steps_per_trial']:.1f} "
                f"| {r['seconds']:.2f} | {r['trials_per_s']:.2f} "
                f"| {r['steps_per_s']:.0f} | {ratios} |"
            )
    return "\n".join(rows)


def main(argv=None) -> None:
    args = parse_args(argv)
    reference = args.reference.expanduser().resolve()
    if not reference.is_file():
        raise SystemExit(
            f"throughput: reference loop not found at {reference} (pass --reference PATH)"
        )
    began = datetime.datetime.now().astimezone()
    load_before = os.getloadavg()
    busy_before = busy_processes()
    results = {}
    for name, reference_name in PAIRS:
        reference_trials = args.trials_reference or DEFAULT_REFERENCE_TRIALS[reference_name]
        print(
            f"reference {reference_name}: {reference_trials} trials ...",
            file=sys.stderr,
            flush=True,
        )
        ref = reference_result(reference, reference_name, reference_trials, args.k, args.repeats)
        print(
            f"crowdjax {name}: {args.trials_crowdjax} trials (compiling first) ...",
            file=sys.stderr,
            flush=True,
        )
        ours = crowdjax_result(name, args.trials_crowdjax, args.checkpoint, args.repeats)
        results[name] = {
            "reference": ref,
            "crowdjax": ours,
            "ratio": {
                "trials_per_s": ours["trials_per_s"] / ref["trials_per_s"],
                "steps_per_s": ours["steps_per_s"] / ref["steps_per_s"],
            },
        }
    description = machine()
    description["loadavg_before"] = load_before
    description["loadavg_after"] = os.getloadavg()
    description["busy_processes_before"] = busy_before
    description["busy_processes_after"] = busy_processes()
    report = {
        "date": began.isoformat(timespec="seconds"),
        "command": shlex.join(
            ["python", "benchmarks/throughput.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "settings": {
            "smoke": args.smoke,
            "trials_crowdjax": args.trials_crowdjax,
            "trials_reference": {
                n: args.trials_reference or t for n, t in DEFAULT_REFERENCE_TRIALS.items()
            },
            "reference_k": args.k,
            "repeats": args.repeats,
            "condition": "cooperative",
            "reference": str(reference),
            "checkpoint": str(args.checkpoint),
        },
        "machine": description,
        "results": results,
    }
    print(table(results))
    print(
        f"\n{description['nproc']} CPUs ({description['cpu_model']}), jax "
        f"{description['jax']} on {description['jax_backend']}; load average "
        f"{load_before[0]:.2f} before, {description['loadavg_after'][0]:.2f} after"
    )
    if busy_before:
        print("other busy processes at the start: " + "; ".join(busy_before))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
