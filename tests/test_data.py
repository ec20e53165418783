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

REFERENCE_TEST_COUNTS = {  # windows / pedestrian-trajectories (README, Data)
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


def test_windowing_drops_one_person_windows_and_never_spans_a_frame_gap():
    # Frame 100 missing for everyone: Social-GAN's unique frames (frame_step=None) glue the two
    # sides into windows starting at 0 and 10; crowdjax's windows never span the jump.
    frames = [10 * i for i in range(10)] + [10 * i for i in range(11, 22)]
    tracks = {1: [(f, 1.0, f) for f in frames], 2: [(f, 2.0, f) for f in frames]}
    _, glued = windows_from_array(_rows(tracks), frame_step=None)
    assert glued == [0.0, 10.0]
    assert windows_from_array(_rows(tracks)) == ([], [])
    frames = list(range(0, 250, 10))
    tracks = {1: [(f, 1.0, f) for f in frames], 2: [(f, 2.0, f) for f in frames]}
    _, starts = windows_from_array(_rows(tracks))
    assert starts == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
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
        ("10 1 1 2\n20 1 1 2\n25 1 1 2\n", "bad.txt:3: frame 25 is off the file's 10-frame grid"),
        ("780 1 1 2\n790.0 1 1 2\n805 2 1 2\n", "bad.txt:3: frame 805 is off"),
        (
            "0 1 1 2\n0 2 3 4\n10 1 1 2\n10 2 3 4\n40 2 3 4\n50 2 3 4\n",
            "bad.txt:5: 2 missing frame\\(s\\) between frames 10 and 40 inside the track of "
            "pedestrian 2",
        ),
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


def test_a_jump_nobody_spans_is_an_empty_stretch_not_an_error(tmp_path):
    # People 1, 2 leave at frame 190; frames 200..290 are empty; 3, 4 walk from 300 on.
    rows = [f"{f} {p} {p} {f / 10}" for f in range(0, 200, 10) for p in (1, 2)]
    rows += [f"{f} {p} {p} {f / 10}" for f in range(300, 500, 10) for p in (3, 4)]
    path = tmp_path / "ok.txt"
    path.write_text("\n".join(rows) + "\n")
    windows, starts = windows_from_array(read_file(path))
    assert starts == [0.0, 300.0]
    assert [w.shape for w in windows] == [(20, 2, 2), (20, 2, 2)]


def test_undecodable_file_is_named(tmp_path):
    path = tmp_path / "image.txt"
    path.write_bytes(b"10 1 1.0 2.0\n\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(DataError, match=r"image.txt:2: not a text file") as error:
        read_file(path)
    assert "\n" not in str(error.value)


def test_real_file_with_deleted_frames_is_refused_with_its_line(data_dir, tmp_path):
    """Frames cut out of a real recording (the hotel CV error would silently rise from
    0.32/0.62 to 0.45/0.79) are an error naming the file and the first line after the hole."""
    lines = (data_dir / "hotel" / "test" / "biwi_hotel.txt").read_text().splitlines()
    frames = [float(line.split()[0]) for line in lines]
    middle = sorted(set(frames))[len(set(frames)) // 2]
    cut = {middle, middle + 10, middle + 20}
    kept = [line for line, frame in zip(lines, frames) if frame not in cut]
    path = tmp_path / "biwi_hotel.txt"
    path.write_text("\n".join(kept) + "\n")
    first_after = next(i for i, f in enumerate(f for f in frames if f not in cut) if f > middle)
    with pytest.raises(DataError, match=rf"biwi_hotel.txt:{first_after + 1}: 3 missing frame"):
        read_file(path)


def test_real_files_have_no_missing_frames_inside_tracks(data_dir):
    """Every real file reads (all frames on the grid; the jumps in frame ids are empty
    stretches of the recordings that nobody is observed across)."""
    for path in sorted(data_dir.glob("*/*/*.txt")):
        read_file(path)
