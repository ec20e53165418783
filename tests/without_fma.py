"""Running a test module's function in a second process with FMA contraction off.

XLA on x86 contracts ``a * b + c`` into fused multiply-adds, which RVO2's C++ (compiled without
them) does not; ``--xla_cpu_max_isa=AVX`` turns them off, so float32 arithmetic is RVO2's op
for op. The flag must be set before JAX starts, hence the second process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys


def run_without_fma(module: str, expression: str, timeout: int):
    """The JSON value of ``expression`` (``t`` is the test module ``module``) evaluated in a
    process whose XLA has FMA off."""
    code = (
        f"import json, sys; sys.path.insert(0, sys.argv[1]); import {module} as t;"
        f"print(json.dumps({expression}))"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_max_isa=AVX", JAX_PLATFORMS="cpu")
    result = subprocess.run(
        [sys.executable, "-c", code, os.path.dirname(__file__)],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])
