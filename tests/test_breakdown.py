"""benchmarks/breakdown.py: every operation of a chunk's program is put in the part of the loop
whose source scope it came from."""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import breakdown  # noqa: E402

PREFIX = "jit(on_device)/evaluate_cvn/run_trials/while/body/vmap()/while/body/closed_call/"


@pytest.mark.parametrize(
    "op_name, part",
    [
        (PREFIX + "mpc_plan/jit(_where)/select_n", "mpc"),
        (PREFIX + "resample/vmap()/dot_general", "resample"),
        (PREFIX + "world_step/orca_velocities/vmap()/while/body/add", "orca"),
        (PREFIX + "world_step/jit(_where)/select_n", "world"),
        ("jit(on_device)/evaluate_cvn/run_trials/while/body/vmap(predict)/stack", "predict"),
        ("jit(on_device)/evaluate_cvn/metrics/vmap()/reduce_sum", "metrics"),
        ("jit(on_device)/evaluate_cvn/run_trials/while/body/vmap()/concatenate", "loop"),
        ("jit(on_device)/evaluate_cvn/metrics_table/add", "loop"),  # a scope name, not a part
    ],
)
def test_operations_go_to_the_part_of_their_scope(op_name, part):
    assert breakdown.part_of(op_name) == part


def test_the_chunk_program_names_every_part():
    """The loop's named scopes are in the program of a smoke chunk of S-GAN trials: its
    operations' source names fall in every part (a scope renamed or dropped would fail here;
    XLA keeps them as the compiled operations' ``op_name``, which ``op_parts`` reads)."""
    import re

    import throughput

    from crowdjax.evaluate import condition_ids, make_device_batch, stack_weights
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params

    arm = throughput.build_arm("sgan-1", True, None)
    batch = make_device_batch(arm.predictor, arm.config, tuple(jax.devices()[:1]))
    lowered = batch.lower(
        arm.params,
        jax.random.key(0),
        np.zeros((1, 2), np.int32),
        condition_ids(["cooperative"]),
        stack_weights([arm.weights]),
        study_params(get_profile(throughput.PROFILE)),
    )
    names = re.findall(r'loc\("([^"]+)"', lowered.as_text(debug_info=True))
    assert {breakdown.part_of(name) for name in names} == set(breakdown.PARTS)


def test_the_walled_program_names_every_stage_of_the_humans_orca():
    """benchmarks/walls_rate.py --breakdown: the walled closed loop's operations fall in each
    stage of the humans' ORCA (a scope renamed or dropped in crowdjax.sim would fail here), and
    the open floor's in none of the obstacle stages."""
    import re

    import walls_rate

    run, batches = walls_rate.programs(2, 4)
    found = {}
    for name, batch in batches.items():
        text = run.lower(batch).as_text(debug_info=True)
        found[name] = {walls_rate.part_of(op) for op in re.findall(r'loc\("([^"]+)"', text)}
    stages = {part for part, _ in walls_rate.ORCA_SCOPES} | {"orca: the rest"}
    assert stages <= found["walls"]
    assert found["open"] & {"orca: neighbours", "orca: obstacle lines"} == set()
    assert {"orca: 2-D program", "orca: 3-D fallback", "mpc", "world"} <= found["open"]
