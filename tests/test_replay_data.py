"""Replay windows of the ETH/UCY test recordings (crowdjax.data.replay): exact replay of the rows,
slot packing, crop, route centre and flow on hand-built recordings, errors."""

from pathlib import Path

import numpy as np
import pytest

from crowdjax.data.eth_ucy import FRAME_STEP, DataError, read_file
from crowdjax.data.replay import (
    describe,
    pack_slots,
    pad_tables,
    replay_table,
    route_center,
)


@pytest.fixture(scope="module")
def zara1_rows(data_dir) -> np.ndarray:
    return read_file(data_dir / "zara1" / "test" / "crowds_zara01.txt")


@pytest.fixture(scope="module")
def zara1_uncropped(data_dir):
    return replay_table("zara1", data_dir, crop_radius=None)


@pytest.fixture(scope="module")
def zara1_cropped(data_dir):
    return replay_table("zara1", data_dir, crop_radius=4.0)


def window_rows(rows: np.ndarray, start_frame: int, first: int, last: int) -> np.ndarray:
    """Rows of window frames ``first .. last`` (inclusive) of the window at ``start_frame``."""
    frames = rows[:, 0]
    return rows[
        (frames >= start_frame + first * FRAME_STEP) & (frames <= start_frame + last * FRAME_STEP)
    ]


def slot_frames(table, window: int, pedestrian: int) -> tuple[np.ndarray, np.ndarray]:
    slots, frames = np.nonzero(table.pedestrians[window] == pedestrian)
    return slots, frames


def test_replayed_slots_equal_the_recording_rows(zara1_rows, zara1_uncropped):
    table = zara1_uncropped
    for window in (0, 1, table.num_windows // 2, table.num_windows - 1):
        start = int(table.start_frames[window])
        rows = window_rows(zara1_rows, start, 0, table.num_frames - 1)
        recorded = {int(p) for p in rows[:, 1]}
        replayed = set(table.pedestrians[window][table.present[window]].tolist())
        assert replayed == recorded  # uncropped: everybody recorded in the window's frames
        for pedestrian in recorded:
            own = rows[rows[:, 1] == pedestrian]
            expected_frames = np.round((own[:, 0] - start) / FRAME_STEP).astype(int)
            slots, frames = slot_frames(table, window, pedestrian)
            assert len(set(slots.tolist())) == 1  # one slot for the whole track
            slot = slots[0]
            np.testing.assert_array_equal(frames, np.sort(expected_frames))
            assert table.present[window, slot, frames].all()
            np.testing.assert_array_equal(
                table.positions[window, slot, expected_frames], own[:, 2:4].astype(np.float32)
            )
    assert np.isfinite(table.positions).all()
    assert (table.pedestrians[~table.present] == -1).all()
    assert table.num_frames == 84 and table.past_frames == 8
    assert table.positions.dtype == np.float32 and table.center.dtype == np.float32
    assert set(table.sources) == {"crowds_zara01.txt"}


def test_windows_are_consecutive_frames_every_stride(zara1_rows, zara1_uncropped):
    table = zara1_uncropped
    recorded_frames = set(np.unique(zara1_rows[:, 0]).astype(int).tolist())
    for start in table.start_frames:
        window_frames = start + FRAME_STEP * np.arange(table.num_frames)
        assert set(window_frames.tolist()) <= recorded_frames  # no gap in the frame grid
    for start, following in zip(table.start_frames[:-1], table.start_frames[1:]):
        between = set(range(int(start), int(following) + 1, FRAME_STEP))
        # Every window_stride (10) frames within a stretch of consecutive recorded frames.
        assert (following - start) % (10 * FRAME_STEP) == 0 or not between <= recorded_frames


def test_packing_separates_occupants_by_an_absent_frame_and_is_optimal(zara1_cropped):
    for table in (zara1_cropped,):
        for window in range(table.num_windows):
            present, pedestrians = table.present[window], table.pedestrians[window]
            # Consecutive present frames of a slot hold the same pedestrian.
            both = present[:, 1:] & present[:, :-1]
            assert (pedestrians[:, 1:][both] == pedestrians[:, :-1][both]).all()
            # Each pedestrian is one contiguous run (the data have no holes inside tracks).
            ids = set(pedestrians[present].tolist())
            extended = np.zeros(table.num_frames + 1, dtype=int)
            for pedestrian in ids:
                slots, frames = slot_frames(table, window, pedestrian)
                assert len(set(slots.tolist())) == 1
                assert frames.max() - frames.min() + 1 == len(frames)
                extended[frames.min() : frames.max() + 2] += 1
            used = int(present.any(1).sum())
            assert used == extended.max()  # as few slots as the extended intervals allow
            assert present[:used].any(1).all()  # slots filled from the lowest
        assert table.num_slots == table.present.any(2).sum(1).max()


def test_pack_slots_on_hand_intervals():
    # (0..3) and (5..9) share a slot (frame 4 between them); (4..6) needs its own.
    np.testing.assert_array_equal(pack_slots(np.array([0, 4, 5]), np.array([3, 6, 9])), [0, 1, 0])
    # Back to back (3 then 4) is not allowed in one slot.
    np.testing.assert_array_equal(pack_slots(np.array([0, 4]), np.array([3, 7])), [0, 1])
    np.testing.assert_array_equal(pack_slots(np.array([0, 5]), np.array([3, 7])), [0, 0])


def test_crop_keeps_exactly_the_pedestrians_near_the_centre(
    zara1_rows, zara1_cropped, zara1_uncropped
):
    uncropped = {
        (source, int(start)): index
        for index, (source, start) in enumerate(
            zip(zara1_uncropped.sources, zara1_uncropped.start_frames)
        )
    }
    table, dropped_someone = zara1_cropped, False
    assert table.crop_radius == 4.0
    for window in range(table.num_windows):
        start = int(table.start_frames[window])
        full = uncropped[(table.sources[window], start)]
        np.testing.assert_array_equal(table.center[window], zara1_uncropped.center[full])
        trial = window_rows(zara1_rows, start, table.past_frames, table.num_frames - 1)
        distances = np.linalg.norm(trial[:, 2:4] - table.center[window], axis=1)
        expected = {int(p) for p in trial[distances <= 4.0, 1]}
        kept = set(table.pedestrians[window][table.present[window]].tolist())
        assert kept == expected
        everyone = set(zara1_uncropped.pedestrians[full][zara1_uncropped.present[full]].tolist())
        dropped_someone |= len(everyone) > len(kept)
    assert dropped_someone
    assert table.num_slots <= zara1_uncropped.num_slots


def test_real_centres_are_cell_middles_and_flows_are_unit(zara1_cropped):
    table = zara1_cropped
    np.testing.assert_array_equal(table.center - 0.5, np.floor(table.center))
    np.testing.assert_allclose(np.linalg.norm(table.flow, axis=1), 1.0, rtol=1e-5)
    # Every kept window starts among 2+ kept people for its first 4 s.
    start_period = slice(table.past_frames, table.past_frames + 11)
    assert (table.present[:, :, start_period].sum(1) >= 2).all()


# --- hand-built recordings ----------------------------------------------------------------------

STANDING = ((2.3, 2.4), (2.6, 2.5), (2.5, 2.7))  # three people in the 1 m cell [2, 3) x [2, 3)


def write_recording(root: Path, walkers, num_frames: int = 40, name: str = "synthetic.txt"):
    """``root/zara1/test/name``: the STANDING group for ``num_frames`` frames, a very slow
    walker in the same cell, and ``walkers`` ``(first_frame, x, y0, vy m/frame)`` walking along
    ``x`` while ``-4 <= y <= 9``."""
    rows = []
    for frame in range(num_frames):
        for person, (x, y) in enumerate(STANDING):
            rows.append((frame, person + 1, x, y))
        rows.append((frame, 4, 2.8, 2.95 - 0.02 * frame))  # 0.05 m/s: not walking
        for walker, (first, x, y0, vy) in enumerate(walkers):
            y = y0 + vy * (frame - first)
            if frame >= first and -4 <= y <= 9:
                rows.append((frame, 10 + walker, x, y))
    folder = root / "zara1" / "test"
    folder.mkdir(parents=True, exist_ok=True)
    lines = [f"{f * FRAME_STEP}\t{p}.0\t{x:.3f}\t{y:.3f}" for f, p, x, y in rows]
    (folder / name).write_text("\n".join(lines) + "\n")
    return root


def hand_table(root: Path, **options):
    options = dict(past_frames=2, future_frames=28, crop_radius=None) | options
    return replay_table("zara1", root, **options)


def test_centre_is_the_busiest_cell_and_flow_the_stream_near_it(tmp_path):
    # Three walkers going +y at 1 m/s on x = 5.2 (2.7 m from the centre at their closest).
    walkers = [(first, 5.2, -3.0, 0.4) for first in (0, 4, 8)]
    table = hand_table(write_recording(tmp_path, walkers))
    assert table.num_windows == 2 and tuple(table.start_frames) == (0, 100)
    np.testing.assert_array_equal(table.center[0], [2.5, 2.5])
    np.testing.assert_allclose(table.flow[0], [0.0, 1.0], atol=1e-6)
    assert table.flow_strength[0] == pytest.approx(1.0)


def test_a_weak_mean_direction_gives_the_principal_axis(tmp_path):
    # One walker up and one down the same line, equally long within 3 m of the centre.
    walkers = [(0, 5.2, -3.0, 0.4), (3, 5.2, 8.0, -0.4)]
    table = hand_table(write_recording(tmp_path, walkers))
    np.testing.assert_array_equal(table.center[0], [2.5, 2.5])
    assert table.flow_strength[0] < 0.3
    np.testing.assert_allclose(table.flow[0], [0.0, 1.0], atol=1e-6)  # axis, signed +y


def test_a_mostly_one_way_stream_gives_its_mean_direction(tmp_path):
    walkers = [(first, 5.2, 8.0, -0.4) for first in (0, 4, 8)] + [(2, 5.2, -3.0, 0.4)]
    table = hand_table(write_recording(tmp_path, walkers))
    assert 0.3 <= table.flow_strength[0] < 1.0
    np.testing.assert_allclose(table.flow[0], [0.0, -1.0], atol=1e-6)


def test_route_center_smooths_then_breaks_ties_by_own_count_then_position():
    present = np.ones((3, 5), dtype=bool)
    # Two people in cell (3, 2), one in (2, 2): equal 3 x 3 scores, more in (3, 2) itself.
    positions = np.broadcast_to(np.array([[3.2, 2.5], [3.7, 2.5], [2.5, 2.5]])[:, None], (3, 5, 2))
    np.testing.assert_array_equal(route_center(positions, present), [3.5, 2.5])
    # One person each in (2, 2) and (3, 2), a third in (4, 2): (3, 2)'s block holds all three.
    positions = np.broadcast_to(np.array([[2.5, 2.5], [3.5, 2.5], [4.5, 2.5]])[:, None], (3, 5, 2))
    np.testing.assert_array_equal(route_center(positions, present), [3.5, 2.5])
    # Equal scores and counts: the smaller x cell.
    np.testing.assert_array_equal(route_center(positions[:2], present[:2]), [2.5, 2.5])


def test_crop_radius_on_a_hand_built_recording(tmp_path):
    walkers = [(0, 5.2, -3.0, 0.4)]  # at least 2.7 m from the centre (2.5, 2.5)
    root = write_recording(tmp_path, walkers)
    near = hand_table(root, crop_radius=2.8)
    far = hand_table(root, crop_radius=2.6)
    assert 10 in near.pedestrians[0] and 10 not in far.pedestrians[0]
    assert far.num_slots == 4 and near.num_slots == 5


def test_pad_tables_appends_empty_slots(tmp_path, zara1_cropped):
    small = hand_table(
        write_recording(tmp_path, [], num_frames=90), past_frames=8, future_frames=76
    )
    with pytest.raises(ValueError, match="zara1.*frames"):
        pad_tables([zara1_cropped, hand_table(tmp_path)])
    padded = pad_tables([zara1_cropped, small])
    assert {table.num_slots for table in padded} == {zara1_cropped.num_slots}
    np.testing.assert_array_equal(padded[0].positions, zara1_cropped.positions)
    extra = padded[1]
    assert not extra.present[:, small.num_slots :].any()
    assert (extra.pedestrians[:, small.num_slots :] == -1).all()
    np.testing.assert_array_equal(extra.positions[:, : small.num_slots], small.positions)
    with pytest.raises(ValueError, match="zara1: has"):
        pad_tables([zara1_cropped], num_slots=zara1_cropped.num_slots - 1)
    summary = describe(padded[1])
    assert summary["windows"] == small.num_windows and summary["slots"] == padded[1].num_slots
    assert summary["mean_present_at_start"] == 4.0


def one_line_error(error) -> str:
    message = str(error.value)
    assert "\n" not in message
    return message


def test_errors_name_the_scene_or_file(tmp_path, data_dir):
    with pytest.raises(DataError, match="unknown scene 'mars'") as error:
        replay_table("mars", data_dir)
    one_line_error(error)
    with pytest.raises(DataError, match="split folder not found") as error:
        replay_table("eth", tmp_path)
    one_line_error(error)
    write_recording(tmp_path, [], num_frames=20, name="short.txt")
    with pytest.raises(
        DataError, match=r"short\.txt: too short .* 20 frames, .* needs 30"
    ) as error:
        hand_table(tmp_path)
    one_line_error(error)
    write_recording(tmp_path, [], num_frames=40, name="short.txt")
    with pytest.raises(DataError, match="zara1/test: no replay window with 5\\+ people"):
        hand_table(tmp_path, min_pedestrians=5)
