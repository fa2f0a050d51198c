"""Frame stores and variants: layout, values, and every bad input named in the issue."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.datasets.kitti import open_sequence, read_poses, write_poses
from pipeline.errors import InputError
from pipeline.frames import FrameStore, write_frame_store
from pipeline.variants import (
    build_index,
    gaussian_blur,
    read_index,
    select,
    step_of,
    write_blurred_variant,
    write_index,
)


def test_frame_store_layout_and_values(tiny_kitti, tmp_path):
    sequence = open_sequence(tiny_kitti, "00")
    out = write_frame_store(tmp_path / "00.h5", sequence, 32, 12, color=True)
    with FrameStore(out) as store:
        assert len(store) == 6 and store.size == (12, 32)
        assert store.images.shape == (6, 12, 32, 3) and store.images.chunks == (1, 12, 32, 3)
        np.testing.assert_array_equal(store.poses, sequence.poses[:, :3])
        np.testing.assert_array_equal(store.frames, np.arange(6))
        # Halving the size halves focal length and maps the principal point by (c + 0.5) / 2 - 0.5.
        np.testing.assert_allclose(store.K[0], [0.58 * 64 / 2, 0, (32 + 0.5) / 2 - 0.5])
        assert store.attrs["native_width"] == 64 and store.attrs["color"]
        # Area interpolation by exactly 2 is the mean of 2x2 blocks.
        from pipeline.datasets.sequence import read_image

        native = read_image(sequence.image_paths[3], True).astype(np.float64)
        expected = native.reshape(12, 2, 32, 2, 3).mean(axis=(1, 3))
        assert np.abs(store.read([3])[0] - expected).max() <= 1


def test_grey_store_and_read_order(tiny_kitti, tmp_path):
    out = write_frame_store(tmp_path / "g.h5", open_sequence(tiny_kitti, "01"), 32, 12, color=False)
    with FrameStore(out) as store:
        assert store.images.shape[-1] == 1
        rows = store.read([4, 1, 4])
        np.testing.assert_array_equal(rows[0], rows[2])
        np.testing.assert_array_equal(rows[1], store.images[1])


def test_real_kitti_frames_prepare(reference, tmp_path):
    sequence = open_sequence(reference / "kitti_mini", "00")
    assert len(sequence) == 300 and sequence.extra["camera"] == "image_0"
    out = write_frame_store(tmp_path / "00.h5", sequence, 300, 94, color=False, frames=range(0, 10))
    with FrameStore(out) as store:
        assert store.images.shape == (10, 94, 300, 1)
        # fx 718.856 at 1241 px -> 300 px
        assert store.K[0, 0] == pytest.approx(718.856 * 300 / 1241)
        np.testing.assert_allclose(store.poses, read_poses(reference / "kitti_mini/poses/00.txt")[:10, :3])


def test_variants_index_and_steps(tiny_kitti, tmp_path):
    stores = {s: write_frame_store(tmp_path / f"{s}.h5", open_sequence(tiny_kitti, s), 32, 12, True) for s in ("00", "01")}
    index = build_index(stores, {"d1": ["00", "01"], "d2": ["01"], "d3": ["00"]})
    assert sorted(index) == ["00_d1", "00_d3", "01_d1", "01_d2"]
    assert index["01_d2"]["frames"] == [0, 2, 4] and index["00_d3"]["frames"] == [0, 3]
    assert index["00_d3"]["step"] == 3 and not index["00_d3"]["blurred"]
    write_index(tmp_path / "index.json", index)
    assert read_index(tmp_path / "index.json") == index
    assert list(select(index, ["d1"], ["01"])) == ["01_d1"]
    with pytest.raises(InputError, match="unknown variant"):
        step_of("d4")
    with pytest.raises(InputError, match="unknown sequence"):
        build_index(stores, {"d1": ["05"]})



def test_every_phase_of_a_training_variant(tiny_kitti, tmp_path):
    """train.phases: all: a step-k variant of a training sequence from each of rows 0..k-1, every pair
    (i, i + k) once; phase 0 keeps its name and entry, so the other sequences' groups do not change."""
    stores = {s: write_frame_store(tmp_path / f"{s}.h5", open_sequence(tiny_kitti, s), 32, 12, True) for s in ("00", "01")}
    first = build_index(stores, {"d3": ["00", "01"]})
    every = build_index(stores, {"d3": ["00", "01"]}, every_phase={"d3": ["00"]})
    assert sorted(every) == ["00_d3", "00_d3.p1", "00_d3.p2", "01_d3"]
    assert {k: every[k] for k in first} == first
    pairs = sorted((a, b) for name in ("00_d3", "00_d3.p1", "00_d3.p2")
                   for a, b in zip(every[name]["frames"], every[name]["frames"][1:]))
    with FrameStore(stores["00"]) as store:
        n = len(store)
    assert pairs == [(i, i + 3) for i in range(n - 3)] and every["00_d3.p2"]["phase"] == 2


def test_blurred_variant_blurs_at_native_resolution(tiny_kitti, tmp_path):
    sequence = open_sequence(tiny_kitti, "00")
    store_path = write_frame_store(tmp_path / "00.h5", sequence, 32, 12, True)
    entry = write_blurred_variant(tmp_path / "00_d2blur.h5", sequence, store_path, "d2blur", radius=2)
    assert entry["frames"] == [0, 1, 2] and entry["blurred"] and entry["step"] == 2
    with FrameStore(tmp_path / "00_d2blur.h5") as blurred, FrameStore(store_path) as plain:
        np.testing.assert_array_equal(blurred.frames, [0, 2, 4])
        np.testing.assert_array_equal(blurred.poses, plain.poses[[0, 2, 4]])
        from pipeline.datasets.sequence import read_image
        from pipeline.imaging import resize

        expected = resize(gaussian_blur(read_image(sequence.image_paths[2], True), 2), 32, 12)
        np.testing.assert_array_equal(blurred.read([1])[0], expected)
        # Blur removes detail: lower gradient energy than the sharp frame.
        assert np.abs(np.diff(blurred.read([1])[0].astype(float), axis=1)).mean() < \
            np.abs(np.diff(plain.read([2])[0].astype(float), axis=1)).mean()


def test_gaussian_blur_sigma_rule():
    impulse = np.zeros((41, 41), np.float32)
    impulse[20, 20] = 1.0
    out = gaussian_blur(impulse, 10).astype(float)
    profile = out[20] / out[20].sum()
    sigma = np.sqrt((profile * (np.arange(41) - 20) ** 2).sum())
    assert sigma == pytest.approx(3.5, abs=0.1)


# --- bad input ---------------------------------------------------------------------------------


def test_missing_frame(tiny_kitti):
    (tiny_kitti / "sequences/00/image_2/000003.png").unlink()
    with pytest.raises(InputError, match=r"image_2: missing frames \['000003.png'\]"):
        open_sequence(tiny_kitti, "00")


def test_extra_file(tiny_kitti):
    (tiny_kitti / "sequences/00/image_2/notes.txt").write_text("x")
    with pytest.raises(InputError, match="unexpected files"):
        open_sequence(tiny_kitti, "00")


def test_pose_count_mismatch(tiny_kitti):
    poses = read_poses(tiny_kitti / "poses/00.txt")
    write_poses(tiny_kitti / "poses/00.txt", poses[:-1])
    with pytest.raises(InputError, match=r"00.txt: 5 poses for 6 images"):
        open_sequence(tiny_kitti, "00")


def test_truncated_pose_file(tiny_kitti):
    path = tiny_kitti / "poses/00.txt"
    path.write_text(path.read_text()[:-40])
    with pytest.raises(InputError, match=r"00.txt:6: expected 12 numbers in a pose line, got"):
        read_poses(path)


def test_truncated_png(tiny_kitti, tmp_path):
    png = tiny_kitti / "sequences/00/image_2/000002.png"
    png.write_bytes(png.read_bytes()[:-30])
    with pytest.raises(InputError, match=r"000002.png: truncated or corrupt image"):
        write_frame_store(tmp_path / "00.h5", open_sequence(tiny_kitti, "00"), 32, 12, True)
    assert not list(tmp_path.glob("00*.h5")), "nothing half-written"


def test_corrupt_png(tiny_kitti, tmp_path):
    png = tiny_kitti / "sequences/00/image_2/000001.png"
    png.write_bytes(b"\x89PNG garbage" + b"IEND\xaeB`\x82")
    with pytest.raises(InputError, match=r"000001.png: corrupt"):
        write_frame_store(tmp_path / "00.h5", open_sequence(tiny_kitti, "00"), 32, 12, True)


def test_mixed_image_sizes(tiny_kitti, tmp_path):
    import cv2

    cv2.imwrite(str(tiny_kitti / "sequences/00/image_2/000004.png"), np.zeros((20, 60, 3), np.uint8))
    with pytest.raises(InputError, match=r"000004.png: image size 60x20 differs from the sequence's 64x24"):
        write_frame_store(tmp_path / "00.h5", open_sequence(tiny_kitti, "00"), 32, 12, True)


def test_unknown_sequence_and_layout(tiny_kitti, tmp_path):
    with pytest.raises(InputError, match=r"unknown sequence '07' \(found: 00, 01\)"):
        open_sequence(tiny_kitti, "07")
    with pytest.raises(InputError, match="unknown sequence"):
        open_sequence(tmp_path, "00")
    with pytest.raises(InputError, match="frame store not found"):
        FrameStore(tmp_path / "none.h5")


def test_blur_radius_is_relative_to_the_frame_width():
    """The paper's radius 10 at KITTI's 1241 px: the same blur relative to the scene on every dataset."""
    from pipeline.variants import blur_radius

    assert blur_radius(10, 1241, 1241) == 10 and blur_radius(10, 1241, 1226) == 10  # KITTI 00-02 / 04-12
    assert blur_radius(10, 1241, 620) == 5 and blur_radius(10, 1241, 1024) == 8     # synthetic, Malaga
    assert blur_radius(10, 1241, 1241, "resized", 300) == 2                          # after resizing to 300 px
    assert blur_radius(10, 1241, 620, "resized", 300) == 2
