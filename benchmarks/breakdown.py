"""Where a chunk's time goes: the XLA operations of one ``evaluate`` call, by part of the loop.

For each predictor arm (the ``crowdjax`` profile, ``cooperative`` condition, as
``throughput.py``): compile the chunk program, run it once, then trace one more call
(``jax.profiler``) and add up the time of every operation XLA ran (the leaf thunks: a loop's
own entry is not counted on top of its body), each named by the source scope it came from
(``jax.named_scope``, kept in the compiled program's metadata):

* ``predict``: the predictor (S-GAN's encoder, pooling and decoder; CV's extrapolation);
* ``resample``: the predictions interpolated onto the controller's rollout times;
* ``mpc``: the controller's cost terms and choice (``mpc_plan``);
* ``orca``: the humans' ORCA velocities (``orca_velocities``);
* ``world``: the rest of the world step (behaviours, robot, collision checks);
* ``metrics``: the per-trial metrics after the loop (online prediction errors, safety, ...);
* ``loop``: the rest (the history buffer, records, the loop's selects) and the set-up.

The rows are milliseconds per chunk and per cent of the traced operations, and microseconds
per run control step of one trial (``ticks run x steps_per_prediction x chunk``). With more
than one device the chunks run side by side, so the operations add up to about the devices
times the wall time. ``--out`` writes the table as JSON and a stacked bar chart beside it.

    python benchmarks/breakdown.py                       # the four arms, 512 trials, one device
    python benchmarks/breakdown.py --predictors sgan-20 --trials 1024 --cpu-devices 2
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

PARTS = ("predict", "resample", "mpc", "orca", "world", "metrics", "loop")
SCOPES = (  # (part, scope name in the operation's op_name), first match wins
    ("metrics", "metrics"),
    ("resample", "resample"),
    ("predict", "predict"),
    ("predict", "crowd_model"),
    ("mpc", "mpc_plan"),
    ("mpc", "released_mpc_plan"),
    ("orca", "orca_velocities"),
    ("world", "world_step"),
)
SCOPE_PATTERNS = [(part, re.compile(rf"(^|[/(]){scope}[/)]")) for part, scope in SCOPES]


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--predictors", default="cv,sgan-1,cvn,sgan-20")
    parser.add_argument("--trials", type=int, default=512, help="trials of the traced call")
    parser.add_argument("--chunk-trials", type=int, default=512)
    parser.add_argument("--cpu-devices", type=int, default=1, help="JAX CPU devices")
    parser.add_argument("--checkpoint", default=None, help="S-GAN checkpoint (default: ours)")
    parser.add_argument("--smoke", action="store_true", help="short trials (a quick check)")
    parser.add_argument("--out", type=Path, default=None, help="JSON to write (and a .png)")
    return parser.parse_args(argv)


def part_of(op_name: str) -> str:
    for part, pattern in SCOPE_PATTERNS:
        if pattern.search(op_name):
            return part
    return "loop"


def op_parts(hlo_text: str, classify=None) -> dict[str, str]:
    """Instruction name -> part, from the compiled program's text (``op_name`` metadata; a
    fusion's own metadata names its root's scope); ``classify(op_name)`` (default
    :func:`part_of`) names the part."""
    classify = part_of if classify is None else classify
    parts = {}
    pattern = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name=\"([^\"]*)\"")
    for line in hlo_text.splitlines():
        match = pattern.match(line)
        if match and match.group(1) not in parts:
            parts[match.group(1)] = classify(match.group(2))
    return parts


CONTAINERS = re.compile(r"^(while|call|conditional)(\.\d+)?$")


def traced_ops(trace_dir: str) -> tuple[collections.Counter, collections.Counter]:
    """Microseconds and runs per operation name over a ``jax.profiler`` trace (leaf operations
    only)."""
    [path] = list(Path(trace_dir).rglob("*.trace.json.gz"))
    events = json.load(gzip.open(path))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total, runs = collections.Counter(), collections.Counter()
    for event in events:
        name = event.get("name", "")
        if event.get("ph") != "X" or name.startswith("$") or CONTAINERS.match(name):
            continue
        total[name] += event.get("dur", 0)
        runs[name] += 1
    return total, runs


def breakdown(name: str, args) -> dict:
    import jax
    import numpy as np
    import throughput as tp

    from crowdjax.evaluate import condition_ids, make_device_batch, stack_weights
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params

    arm = tp.build_arm(name, args.smoke, args.checkpoint)
    call = tp.evaluate_call(arm, args.trials, args.chunk_trials)
    call()  # compile
    chunk = tp.chunk_size(arm, args.trials, args.chunk_trials)
    devices = tuple(jax.devices())[: max(1, min(len(jax.devices()), -(-args.trials // chunk)))]
    batch = make_device_batch(arm.predictor, arm.config, devices)
    study = study_params(get_profile(tp.PROFILE))
    indices = np.zeros((len(devices), chunk), np.int32)
    compiled = batch.lower(
        arm.params,
        jax.random.key(0),
        indices,
        condition_ids([tp.CONDITION]),
        stack_weights([arm.weights]),
        study,
    ).compile()
    parts_by_op = op_parts(compiled.as_text())
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
        start = time.perf_counter()
        metrics = call()
        seconds = time.perf_counter() - start
        jax.profiler.stop_trace()
        ops, _ = traced_ops(trace_dir)
    by_part = collections.Counter()
    unmatched = 0
    for op, micros in ops.items():
        part = parts_by_op.get(op)
        if part is None:  # not an operation of the program (a host-side event)
            unmatched += micros
        else:
            by_part[part] += micros
    steps = tp.steps_of(arm, metrics, chunk)
    chunks = -(-args.trials // chunk)
    traced = sum(by_part.values())
    return {
        "predictor": name,
        "trials": args.trials,
        "chunk": chunk,
        "devices": len(devices),
        "seconds": seconds,
        "traced_ms": traced / 1e3,
        "unmatched_ms": unmatched / 1e3,
        "run_steps": steps["run_steps"],
        "useful_steps": steps["useful_steps"],
        "ms_per_chunk": {p: by_part[p] / 1e3 / chunks for p in PARTS},
        "percent": {p: 100 * by_part[p] / max(traced, 1) for p in PARTS},
        "us_per_trial_step": {p: by_part[p] / max(steps["run_steps"], 1) for p in PARTS},
    }


def markdown(rows: list[dict]) -> str:
    head = "| arm | " + " | ".join(PARTS) + " | all (ms / chunk) |"
    lines = [head, "|---" * (len(PARTS) + 2) + "|"]
    for row in rows:
        total = sum(row["ms_per_chunk"].values())
        cells = [f"{row['ms_per_chunk'][p]:.0f} ({row['percent'][p]:.0f} %)" for p in PARTS]
        lines.append(f"| {row['predictor']} | " + " | ".join(cells) + f" | {total:.0f} |")
    lines.append("")
    lines.append("µs per run control step of one trial:")
    lines.append("")
    lines.append("| arm | " + " | ".join(PARTS) + " | all |")
    lines.append("|---" * (len(PARTS) + 2) + "|")
    for row in rows:
        per = row["us_per_trial_step"]
        cells = [f"{per[p]:.2f}" for p in PARTS]
        lines.append(
            f"| {row['predictor']} | " + " | ".join(cells) + f" | {sum(per.values()):.2f} |"
        )
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    names = [row["predictor"] for row in rows]
    left = [0.0] * len(rows)
    for part in PARTS:
        widths = [row["us_per_trial_step"][part] for row in rows]
        ax.barh(names, widths, left=left, label=part)
        left = [a + b for a, b in zip(left, widths)]
    ax.invert_yaxis()
    ax.set_xlabel("µs of XLA operations per run control step of one trial")
    ax.legend(ncol=4, fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    args = parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from crowdjax.cli import use_cpu_devices

    use_cpu_devices(args.cpu_devices)
    import jax

    from crowdjax.cli import cpu_cores

    load = [round(x, 2) for x in os.getloadavg()]
    rows = []
    for name in args.predictors.split(","):
        print(f"[breakdown] {name}: {args.trials} trials ...", file=sys.stderr, flush=True)
        rows.append(breakdown(name, args))
    print(markdown(rows))
    if args.out is not None:
        record = {
            "command": "python benchmarks/breakdown.py " + " ".join(argv or sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "jax": jax.__version__,
            "cores": cpu_cores(),
            "loadavg_before": load,
            "loadavg_after": [round(x, 2) for x in os.getloadavg()],
            "rows": rows,
        }
        args.out.write_text(json.dumps(record, indent=1) + "\n")
        figure(rows, args.out.with_suffix(".png"))


if __name__ == "__main__":
    main()
