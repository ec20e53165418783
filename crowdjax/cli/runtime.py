"""How a command sets up JAX before it works: one CPU device per core, the persistent
compilation cache, and ``jax.distributed`` across hosts."""

from __future__ import annotations

import os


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


def devices_text(count: int | None = None) -> str:
    """The devices the trials are split across, one chunk each, for the progress bars:
    ``count`` of them (default all)."""
    import jax

    devices = jax.devices()
    count = len(devices) if count is None else count
    kinds = "/".join(sorted({d.platform for d in devices}))
    processes = f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""
    return f"{count} {kinds} device{'s' if count > 1 else ''}{processes}"
