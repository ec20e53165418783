import os
from pathlib import Path

import pytest

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "eth_ucy"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The real ETH/UCY folder: $CROWDJAX_DATA, else ../shared/datasets/eth_ucy."""
    path = Path(os.environ.get("CROWDJAX_DATA", DEFAULT_DATA))
    if not (path / "eth").is_dir():
        pytest.skip(f"ETH/UCY data not found at {path} (set CROWDJAX_DATA)")
    return path
