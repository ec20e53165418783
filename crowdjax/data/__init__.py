"""ETH/UCY data: parsing, Social-GAN windows, leave-one-out splits, bucketed padding (NumPy)."""

from crowdjax.data.batching import Batch, bucket_size, bucketed_batches, pad_window
from crowdjax.data.eth_ucy import (
    FRAME_SECONDS,
    FRAME_STEP,
    OBS_LEN,
    PRED_LEN,
    SCENES,
    SPLITS,
    DataError,
    WindowSet,
    load_split,
    read_file,
    resolve_data_dir,
    split_files,
    windows_from_array,
)

__all__ = [
    "FRAME_SECONDS",
    "FRAME_STEP",
    "OBS_LEN",
    "PRED_LEN",
    "SCENES",
    "SPLITS",
    "Batch",
    "DataError",
    "WindowSet",
    "bucket_size",
    "bucketed_batches",
    "load_split",
    "pad_window",
    "read_file",
    "resolve_data_dir",
    "split_files",
    "windows_from_array",
]
