"""Middlebury colour wheel and flow files (pipeline.flow.encode)."""

import numpy as np
import pytest
import torch

from pipeline.errors import InputError
from pipeline.flow.encode import read_flo, read_flow, write_flo, write_flow
from pipeline.flowcolor import color_wheel, flow_to_color, flow_to_color_batch


def unit_flows() -> np.ndarray:
    """(2, 1, 5): +u, -u, +v, -v and zero flow, each of norm 1 except the last."""
    return np.array([[[1, -1, 0, 0, 0]], [[0, 0, 1, -1, 0]]], np.float32)


def test_wheel_has_middlebury_segments():
    wheel = color_wheel()
    assert wheel.shape == (55, 3)
    np.testing.assert_array_equal(wheel[0], [255, 0, 0])  # red
    np.testing.assert_array_equal(wheel[15], [255, 255, 0])  # yellow: after RY = 15
    np.testing.assert_array_equal(wheel[21], [0, 255, 0])  # green: + YG = 6
    np.testing.assert_array_equal(wheel[25], [0, 255, 255])  # cyan: + GC = 4
    np.testing.assert_array_equal(wheel[36], [0, 0, 255])  # blue: + CB = 11
    np.testing.assert_array_equal(wheel[49], [255, 0, 255])  # magenta: + BM = 13
    np.testing.assert_array_equal(wheel[54], [255, 0, 43])  # MR's last step back towards red


def test_known_colours():
    rgb = flow_to_color(unit_flows(), max_norm=1.0)[0]
    np.testing.assert_array_equal(rgb[0], [255, 0, 0])  # +u (right): red
    np.testing.assert_array_equal(rgb[1], [0, 209, 255])  # -u (left): cyan-blue, wheel entry 27
    np.testing.assert_array_equal(rgb[2], [255, 229, 0])  # +v (down): yellow-orange
    np.testing.assert_array_equal(rgb[3], [87, 0, 255])  # -v (up): blue-violet
    np.testing.assert_array_equal(rgb[4], [255, 255, 255])  # no motion: white


def test_saturation_and_darkening():
    half = flow_to_color(unit_flows() * 0.5, max_norm=1.0)[0]
    np.testing.assert_array_equal(half[0], [255, 127, 127])  # half norm: half-saturated red
    beyond = flow_to_color(unit_flows() * 2, max_norm=1.0)[0]
    np.testing.assert_array_equal(beyond[0], [191, 0, 0])  # beyond max_norm: 0.75 x red
    auto = flow_to_color(unit_flows() * 3)[0]  # max_norm defaults to the largest magnitude
    np.testing.assert_array_equal(auto[0], [255, 0, 0])


def test_batch_encoding_matches_and_keeps_type():
    flow = np.random.default_rng(0).normal(size=(3, 2, 4, 6)).astype(np.float32)
    flow[1, :, 0, 0] = np.nan
    out = flow_to_color_batch(flow, max_norm=2.0)
    assert out.shape == (3, 3, 4, 6) and out.dtype == np.float32
    assert out.min() >= 0 and out.max() <= 1
    np.testing.assert_array_equal(out[1, :, 0, 0], 0)  # unknown flow is black
    np.testing.assert_array_equal(np.floor(255 * out[2]).astype(np.uint8).transpose(1, 2, 0),
                                  flow_to_color(flow[2], max_norm=2.0))
    tensor = flow_to_color_batch(torch.from_numpy(flow), max_norm=2.0)
    assert isinstance(tensor, torch.Tensor)
    np.testing.assert_allclose(tensor.numpy(), out)
    with pytest.raises(InputError):
        flow_to_color_batch(flow[0], max_norm=1.0)


def test_flo_round_trip_and_layout(tmp_path):
    flow = np.random.default_rng(1).normal(size=(2, 3, 5)).astype(np.float32)
    path = tmp_path / "a.flo"
    write_flo(path, flow)
    raw = path.read_bytes()
    assert len(raw) == 12 + 8 * 15
    assert np.frombuffer(raw, "<f4", 1)[0] == np.float32(202021.25)
    assert tuple(np.frombuffer(raw, "<i4", 2, offset=4)) == (5, 3)  # width, height
    assert np.frombuffer(raw, "<f4", 2, offset=12).tolist() == [flow[0, 0, 0], flow[1, 0, 0]]  # (H, W, 2)
    np.testing.assert_array_equal(read_flo(path), flow)
    np.testing.assert_array_equal(read_flow(path), flow)
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


def test_npy_round_trip(tmp_path):
    flow = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    write_flow(tmp_path / "a.npy", flow)
    np.testing.assert_array_equal(read_flow(tmp_path / "a.npy"), flow)


def test_bad_files(tmp_path):
    bad_magic = tmp_path / "magic.flo"
    bad_magic.write_bytes(np.array([1.0], "<f4").tobytes() + np.array([1, 1], "<i4").tobytes() + bytes(8))
    with pytest.raises(InputError, match="magic"):
        read_flo(bad_magic)
    short = tmp_path / "short.flo"
    short.write_bytes(np.array([202021.25], "<f4").tobytes() + np.array([4, 4], "<i4").tobytes() + bytes(8))
    with pytest.raises(InputError, match="4x4"):
        read_flo(short)
    with pytest.raises(InputError, match="unknown flow file type"):
        write_flow(tmp_path / "a.png", np.zeros((2, 2, 2)))
    with pytest.raises(InputError, match=r"\(2,H,W\)"):
        write_flow(tmp_path / "a.flo", np.zeros((3, 2, 2)))
    with pytest.raises(InputError, match="no such flow file"):
        read_flow(tmp_path / "missing.flo")
