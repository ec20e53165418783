"""Trials/s of the study's compiled batch (one chunk, called directly after a warm-up: no
tracing in the timing) with and without the robot-free counterfactual, per predictor.
"without": crowdjax.evaluate.humans_without_robot replaced by zeros."""
import sys, time
import jax, jax.numpy as jnp, numpy as np
import crowdjax.evaluate as ev
from crowdjax.evaluate import condition_ids, stack_weights
from crowdjax.profiles import get_profile
from crowdjax.request import build_predictor, predictor_params, study_params

trials = int(sys.argv[1]); names = sys.argv[2].split(",")
profile = get_profile("crowdjax"); study = study_params(profile)
conditions = condition_ids(["cooperative", "aggressive", "distracted"])
real = ev.humans_without_robot
def zeros(scenes, params, config, num_steps):
    p, n = scenes.human_valid.shape
    return jnp.zeros((p, config.num_steps, n, 2)), jnp.zeros((p, config.num_steps, n), bool)
for name in names:
    predictor = build_predictor(name, profile, None)
    params = predictor_params(predictor, profile, None, 0)
    config = profile.trial_config(name, False)
    weights = stack_weights([profile.wiring(name).weights])
    args = (params, jax.random.key(0), jnp.arange(trials)[None], conditions, weights, study)
    batches = {}
    for label, function in (("without", zeros), ("with", real)):
        ev.humans_without_robot = function
        ev._device_batch.cache_clear()
        batches[label] = ev.make_device_batch(predictor, config, tuple(jax.devices()))
        jax.block_until_ready(batches[label](*args))
    ev.humans_without_robot = real
    times = {"without": [], "with": []}
    for _ in range(int(sys.argv[3]) if len(sys.argv) > 3 else 5):  # interleaved: the machine's load hits both alike
        for label in times:
            start = time.perf_counter(); jax.block_until_ready(batches[label](*args))
            times[label].append(time.perf_counter() - start)
    rate = {k: trials * 3 / min(v) for k, v in times.items()}
    print(f"{name}: without {rate['without']:.1f} trials/s, with {rate['with']:.1f} trials/s "
          f"(min of 5: {min(times['without']):.3f} s, {min(times['with']):.3f} s); "
          f"counterfactual {100 * (min(times['with']) / min(times['without']) - 1):.1f} % of the trial time",
          flush=True)
