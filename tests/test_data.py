import numpy as np
import pytest

from crowdjax.data import (
    DataError,
    bucket_size,
    bucketed_batches,
    load_split,
    read_file,
    resolve_data_dir,
    windows_from_array,
)

REFERENCE_TEST_COUNTS = {  # SPEC section 2: windows / pedestrian-trajectories
    "eth": (70, 181),
    "hotel": (301, 1053),
    "univ": (947, 24334),
    "zara1": (602, 2253),
    "zara2": (921, 5833),
}


@pytest.mark.parametrize("scene", sorted(REFERENCE_TEST_COUNTS))
def test_reference_counts_on_real_test_splits(data_dir, scene):
    windows = load_split(data_dir, scene, "test")
    assert (len(windows), windows.num_trajectories) == REFERENCE_TEST_COUNTS[scene]
    assert all(w.shape[0] == 20 and w.shape[2] == 2 for w in windows.windows)


def test_train_split_counts_match_dataset_readme(data_dir):
    windows = load_split(data_dir, "eth", "train")
    assert (len(windows), windows.num_trajectories) == (2785, 29809)


def _rows(tracks):
    """tracks: {ped: [(frame, x, y), ...]} -> (L, 4) array, frame-sorted."""
    rows = [(f, p, x, y) for p, obs in tracks.items() for f, x, y in obs]
    return np.asarray(sorted(rows), dtype=float)


def test_windowing_counts_people_present_in_all_twenty_frames():
    frames = [10 * i for i in range(25)]
    tracks = {
        1: [(f, f / 10, 0.0) for f in frames],  # all 25 frames
        2: [(f, 0.0, f / 10) for f in frames[2:24]],  # frames 2..23
        3: [(f, 5.0, 5.0) for f in frames[:10]],  # leaves early: never a full window
    }
    windows, starts = windows_from_array(_rows(tracks))
    # Starts 0..5 exist; ped 2 covers starts 2, 3, 4 (frames 2..23 hold 20-frame runs from 2 to 4).
    assert starts == [20.0, 30.0, 40.0]
    assert all(w.shape == (20, 2, 2) for w in windows)
    np.testing.assert_allclose(windows[0][:, 0, 0], np.arange(2, 22))
    np.testing.assert_allclose(windows[0][:, 1, 1], np.arange(2, 22))


def test_windowing_drops_one_person_windows_and_uses_unique_frames_across_gaps():
    # A gap in frame ids (frame 100 missing for everyone) is not a gap over unique frames.
    frames = [10 * i for i in range(10)] + [10 * i for i in range(11, 22)]
    tracks = {1: [(f, 1.0, f) for f in frames], 2: [(f, 2.0, f) for f in frames]}
    _, starts = windows_from_array(_rows(tracks))
    assert starts == [0.0, 10.0]
    only_one = windows_from_array(_rows({1: tracks[1]}))
    assert only_one == ([], [])


def test_person_missing_from_one_frame_is_excluded():
    frames = [10 * i for i in range(20)]
    tracks = {
        1: [(f, 1.0, f) for f in frames],
        2: [(f, 2.0, f) for f in frames],
        3: [(f, 3.0, f) for f in frames if f != 50],  # internal gap
    }
    windows, _ = windows_from_array(_rows(tracks))
    assert len(windows) == 1 and windows[0].shape[1] == 2


def test_bucketed_batches_pad_and_mask():
    rng = np.random.default_rng(0)
    windows = [rng.normal(size=(20, n, 2)) for n in (2, 3, 5, 2, 9)]
    batches = list(bucketed_batches(windows, batch_size=2))
    assert [b.positions.shape[2] for b in batches] == [2, 4, 8, 16]
    seen = sorted(int(i) for b in batches for i in b.index if i >= 0)
    assert seen == list(range(5))
    for batch in batches:
        for row, index in enumerate(batch.index):
            if index < 0:
                assert not batch.valid[row].any()
                continue
            n = windows[index].shape[1]
            assert batch.valid[row].sum() == n
            np.testing.assert_allclose(batch.positions[row, :, :n], windows[index], rtol=1e-6)
            assert (batch.positions[row, :, n:] == 0).all()
    assert bucket_size(1) == 2 and bucket_size(17) == 32


@pytest.mark.parametrize(
    "content, message",
    [
        ("10 1 1.0 2.0\n20 1 1.0\n", "bad.txt:2: expected 4 numbers"),
        ("10 1 1.0 2.0\n20 1 x 2.0\n", "bad.txt:2: not a number"),
        ("10 1 1.0 nan\n", "bad.txt:1: non-finite"),
        ("10 1 1.0 2.0\n10 1 3.0 2.0\n", "bad.txt:2: repeated observation"),
        ("\n\n", "bad.txt: no observations"),
    ],
)
def test_bad_files_name_file_and_line(tmp_path, content, message):
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(DataError, match=message):
        read_file(path)


def test_missing_directory_and_empty_split(tmp_path, monkeypatch):
    monkeypatch.delenv("CROWDJAX_DATA", raising=False)
    with pytest.raises(DataError, match="--data DIR or set CROWDJAX_DATA"):
        resolve_data_dir(None)
    with pytest.raises(DataError, match="not found"):
        resolve_data_dir(tmp_path / "nowhere")
    monkeypatch.setenv("CROWDJAX_DATA", str(tmp_path))
    with pytest.raises(DataError, match="split folder not found"):
        load_split(None, "eth", "test")
    (tmp_path / "eth" / "test").mkdir(parents=True)
    (tmp_path / "eth" / "test" / "short.txt").write_text("10\t1\t1.0\t2.0\n20\t1\t1.0\t2.0\n")
    with pytest.raises(DataError, match="eth/test: no window"):
        load_split(None, "eth", "test")
    with pytest.raises(DataError, match="unknown scene"):
        load_split(None, "mars", "test")
