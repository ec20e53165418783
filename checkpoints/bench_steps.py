"""Time one discriminator step and one generator step per agent bucket (batch 64, best_k 20).

Run from the repository root: ``python checkpoints/bench_steps.py [DATA_DIR]``.
"""

import sys
import time

import jax

from crowdjax.data import bucketed_batches, load_split, resolve_data_dir
from crowdjax.predict.sgan.train import TrainConfig, init_state, make_steps


def main() -> None:
    data_dir = resolve_data_dir(sys.argv[1] if len(sys.argv) > 1 else None)
    config = TrainConfig()
    d_step, g_step, _ = make_steps(config)
    state = init_state(jax.random.PRNGKey(0), config)
    windows = load_split(data_dir, "eth", "train").windows
    first = {}
    for batch in bucketed_batches(windows, config.batch_size, None, config.min_bucket):
        first.setdefault(batch.positions.shape[2], batch)
    for agents, batch in sorted(first.items()):
        times = []
        for step in (d_step, g_step):
            start = time.perf_counter()
            jax.block_until_ready(step(state, jax.random.PRNGKey(0), batch.positions, batch.valid))
            compiled = time.perf_counter() - start
            start = time.perf_counter()
            for repeat in range(3):
                key = jax.random.PRNGKey(repeat)
                jax.block_until_ready(step(state, key, batch.positions, batch.valid))
            times.append((compiled, (time.perf_counter() - start) / 3))
        (dc, d), (gc, g) = times
        print(
            f"agents {agents:3d}: D step {d:.3f} s, G step {g:.3f} s (compile {dc:.1f} / {gc:.1f} s)"
        )


if __name__ == "__main__":
    main()
