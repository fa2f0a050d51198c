"""Brox flow (pipeline.flow.brox) and the compute_flow entry point: accuracy against known motion,
backend agreement, batching, input validation."""

import numpy as np
import pytest
import torch

import pipeline.flow as flow_pkg
from pipeline.errors import InputError
from pipeline.flow import METHODS, compute_flow
from pipeline.flow.brox import (
    OPENCV_PRESET,
    PIPELINE_PRESET,
    BroxParams,
    _level_one,
    _level_torch,
    brox_flow,
    brox_params,
    pyramid_sizes,
)

H, W = 48, 96


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth analytic texture in 0..1, so that warped images are exact."""
    rng = np.random.default_rng(3)
    out = np.zeros_like(x, dtype=np.float64)
    for _ in range(12):
        fx, fy = rng.uniform(-0.6, 0.6, 2)
        out += np.cos(fx * x + fy * y + rng.uniform(0, 2 * np.pi)) / 12
    return 0.5 + 0.45 * out / np.abs(out).max()


def warped_pair(flow_at) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """first = T(x), second = T(g^-1(x)) where g(x) = x + flow_at(x) is affine; returns the true flow."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    fu, fv = flow_at(x, y)
    # invert the affine map numerically: g^-1(p) by fixed-point iteration (the flow is smooth and small)
    sx, sy = x.copy(), y.copy()
    for _ in range(50):
        du, dv = flow_at(sx, sy)
        sx, sy = x - du, y - dv
    first = torch.from_numpy(texture(x, y)).float()[None]
    second = torch.from_numpy(texture(sx, sy)).float()[None]
    return first, second, np.stack([fu, fv]).astype(np.float32)


def interior_epe(flow: np.ndarray, truth: np.ndarray, margin: int = 4) -> float:
    err = np.sqrt(((flow - truth) ** 2).sum(0))
    return float(err[margin:-margin, margin:-margin].mean())


def test_pyramid_matches_opencv_sizes():
    sizes = pyramid_sizes(94, 300, OPENCV_PRESET)
    assert len(sizes) == 10
    assert sizes[:3] == [(94, 300), (76, 240), (61, 193)] and sizes[-1] == (13, 41)
    pipeline = pyramid_sizes(94, 300, PIPELINE_PRESET)
    assert len(pipeline) == 25 and min(pipeline[-2]) > 8 >= min(pipeline[-1])


@pytest.mark.parametrize("params, limit", [(PIPELINE_PRESET, 0.07), (OPENCV_PRESET, 0.05)], ids=["pipeline", "opencv"])
def test_subpixel_translation(params, limit):
    first, second, truth = warped_pair(lambda x, y: (np.full_like(x, 1.3), np.full_like(x, -0.6)))
    flow = brox_flow(first, second, params)[0].numpy()
    assert interior_epe(flow, truth) < limit


def test_smooth_affine_motion():
    def affine(x, y):
        return 0.8 + 0.03 * (x - W / 2) - 0.01 * (y - H / 2), -0.4 + 0.02 * (x - W / 2) + 0.015 * (y - H / 2)

    first, second, truth = warped_pair(affine)
    flow = brox_flow(first, second, PIPELINE_PRESET)[0].numpy()
    assert interior_epe(flow, truth) < 0.1


def test_batch_equals_single_pairs():
    """A batch computes each pair's flow alone. The CPU kernels (one pair a thread) give the singles'
    flow to the bit. The torch path gives each pair the same bits whatever its partners and position
    in a batch of a given size; across batch sizes its kernels may round differently (seen on an AVX2
    EPYC, not on an AVX-512 CPU), and the pipeline preset's low alpha amplifies those roundings in a
    few pixels, so there the bound is on the mean and the 99th percentile (as numba against torch)."""
    pairs = [warped_pair(lambda x, y, s=s: (np.full_like(x, s), np.full_like(x, 0.5 - s))) for s in (0.4, 1.1, -0.7)]
    first = torch.cat([p[0] for p in pairs])
    second = torch.cat([p[1] for p in pairs])

    def flow(rows, backend):
        return brox_flow(first[rows], second[rows], PIPELINE_PRESET, backend=backend)

    singles = torch.cat([flow([i], "numba") for i in range(3)])
    assert torch.equal(flow([0, 1, 2], "numba"), singles)
    batched = flow([0, 1, 2], "torch")
    assert torch.equal(flow([2, 0, 1], "torch"), batched[[2, 0, 1]])
    assert torch.equal(flow([0, 0, 0], "torch")[1], batched[0])
    difference = (batched - torch.cat([flow([i], "torch") for i in range(3)])).abs()
    assert difference.mean() < 0.01 and difference.flatten().quantile(0.99) < 0.2


def _level_numba(i0, i1, u, v, kernel, p: BroxParams):
    """One level of the CPU kernel for a batch, in `_level_torch`'s calling convention."""
    i0, i1, u, v, kernel = (t.contiguous().numpy() for t in (i0, i1, u, v, kernel))
    du, dv = np.empty_like(u), np.empty_like(v)
    for b in range(len(u)):
        _level_one(i0[b], i1[b], u[b], v[b], kernel, p.alpha, p.gamma, p.eps, p.omega, p.inner_iterations,
                   p.solver_iterations, p.mask_outside, du[b], dv[b])
    return torch.from_numpy(du), torch.from_numpy(dv)


def test_numba_level_equals_torch_level():
    """One pyramid level (warp, lagged nonlinearity, red-black SOR) agrees between the two solvers,
    for OpenCV's over-relaxed omega too, on an odd-sized grid with a non-zero flow."""
    g = torch.Generator().manual_seed(0)
    i0 = torch.rand(2, 13, 41, generator=g)
    i1 = torch.roll(i0, 1, 2) * 0.9 + 0.05
    u, v = torch.randn(2, 2, 13, 41, generator=g).unbind(0)
    kernel = torch.tensor(OPENCV_PRESET.derivative_kernel)
    masked = brox_params("opencv", omega=1.9, mask_outside=True)
    for params, tolerance in ((OPENCV_PRESET, 0.05), (masked, 0.01)):
        expected = _level_torch(i0, i1, u, v, kernel, params)
        got = _level_numba(i0, i1, u, v, kernel, params)
        for a, b in zip(expected, got):
            assert (a - b).abs().max() < tolerance and (a - b).abs().mean() < 1e-3


def test_masked_data_term_vanishes_outside_the_image():
    """mask_outside: every data-term image is zero exactly where (x + u, y + v) leaves the frame."""
    from pipeline.flow.brox import _level_terms

    i0 = torch.rand(1, 10, 12, generator=torch.Generator().manual_seed(1))
    u = torch.zeros(1, 10, 12)
    u[0, :, -3:] = 5.0  # the last three columns look 5 px right: outside
    kernel = torch.tensor(OPENCV_PRESET.derivative_kernel)
    terms = torch.stack(_level_terms(i0, i0.roll(1, 2), u, torch.zeros_like(u), kernel, True))
    assert terms[..., -3:].abs().max() == 0 and terms[..., :-3].abs().sum(dim=(0, 1, 2)).min() > 0
    with pytest.raises(ValueError, match="median_size"):
        BroxParams(median_size=7)


def test_numba_flow_equals_torch_flow():
    """Whole pyramid, every option on (pre-smoothing, median, masking, two warps, an 8 px pyramid):
    the CPU kernels compute the torch path's flow. At OpenCV's smoothness the two agree to float
    rounding; the pipeline preset's low alpha amplifies those roundings in a few pixels, so there the
    bound is on the mean and the 99th percentile."""
    first, second, _ = warped_pair(lambda x, y: (1.5 + 0.02 * (x - W / 2), -0.5 + 0.01 * (y - H / 2)))
    everything = brox_params(PIPELINE_PRESET, alpha=OPENCV_PRESET.alpha, warps=2)
    difference = (brox_flow(first, second, everything, backend="numba")
                  - brox_flow(first, second, everything, backend="torch")).abs()
    assert difference.max() < 1e-4
    difference = (brox_flow(first, second, PIPELINE_PRESET, backend="numba")
                  - brox_flow(first, second, PIPELINE_PRESET, backend="torch")).abs()
    assert difference.mean() < 0.01 and difference.flatten().quantile(0.99) < 0.2


def test_motorcycle_epe_pipeline_preset():
    from benchmarks.bench_flow import endpoint_error, motorcycle_pair

    first, second, truth, valid = motorcycle_pair()
    flow = compute_flow(first, second, "bf")
    assert flow.shape == (1, 2, 94, 300) and flow.dtype == np.float32
    assert endpoint_error(flow[0], truth, valid) <= 2.5


def test_presets_and_overrides():
    assert OPENCV_PRESET == BroxParams()
    assert (OPENCV_PRESET.alpha, OPENCV_PRESET.gamma, OPENCV_PRESET.scale_factor) == (0.197, 50.0, 0.8)
    assert (OPENCV_PRESET.inner_iterations, OPENCV_PRESET.solver_iterations, OPENCV_PRESET.omega) == (5, 10, 1.99)
    assert brox_params("opencv", alpha=0.3).alpha == 0.3
    assert brox_params("pipeline") == PIPELINE_PRESET
    with pytest.raises(ValueError, match="unknown Brox parameters"):
        brox_params("pipeline", alpah=0.3)
    with pytest.raises(ValueError, match="unknown Brox preset"):
        brox_params("kitti")
    with pytest.raises(ValueError):
        BroxParams(scale_factor=1.0)


# --- compute_flow -------------------------------------------------------------------------------


def uint8_pair(shift: int = 2, colour: bool = False):
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    first = (255 * texture(x, y)).astype(np.uint8)
    second = (255 * texture(x - shift, y)).astype(np.uint8)
    if colour:
        first, second = (np.stack([im, im // 2 + 40, 255 - im], -1) for im in (first, second))
    return first[None], second[None]


@pytest.mark.parametrize("method", ["bf", "dis", "farneback"])
def test_compute_flow_methods_recover_shift(method):
    first, second = uint8_pair(shift=2)
    flow = compute_flow(first, second, method)
    assert flow.shape == (1, 2, H, W) and flow.dtype == np.float32
    inner = flow[0, :, 8:-8, 8:-8]
    assert abs(float(np.median(inner[0])) - 2.0) < 0.2 and abs(float(np.median(inner[1]))) < 0.2


def test_compute_flow_colour_is_luma_of_rgb():
    import cv2

    first, second = uint8_pair(colour=True)
    grey = [cv2.cvtColor(x[0], cv2.COLOR_RGB2GRAY)[None] for x in (first, second)]
    np.testing.assert_array_equal(compute_flow(first, second, "dis"), compute_flow(*grey, "dis"))


def test_compute_flow_batch_size_splits_without_changing_the_result():
    first, second = uint8_pair()
    first, second = np.repeat(first, 3, 0), np.repeat(second, 3, 0)
    whole = compute_flow(first, second, "bf", preset="opencv", device="cpu")
    split = compute_flow(first, second, "bf", preset="opencv", device="cpu", batch_size=2)
    np.testing.assert_allclose(whole, split, atol=1e-5)


def test_compute_flow_rejects_bad_input():
    first, second = uint8_pair()
    with pytest.raises(InputError, match="differ in shape"):
        compute_flow(first, second[:, :-1], "dis")
    with pytest.raises(InputError, match="uint8"):
        compute_flow(first.astype(np.float32), second, "dis")
    with pytest.raises(InputError, match=r"\(B,H,W\)"):
        compute_flow(first[0], second[0], "dis")
    with pytest.raises(ValueError, match="bf, dis, farneback, flownet"):
        compute_flow(first, second, "lucas-kanade")
    assert list(METHODS) == ["bf", "dis", "farneback", "flownet"]


def test_compute_flow_guards_against_nan(monkeypatch):
    import pipeline.flow.brox as brox

    monkeypatch.setattr(brox, "brox_flow", lambda a, b, *args, **kw: torch.full((len(a), 2, *a.shape[1:]), float("nan")))
    first, second = uint8_pair()
    with pytest.raises(InputError, match="NaN"):
        compute_flow(first, second, "bf")


def test_compute_flow_dispatches_flownet_lazily(monkeypatch):
    import pipeline.flow.flownet as flownet

    calls = {}

    def fake(first, second, checkpoint=None, device=None, **kw):
        calls.update(checkpoint=checkpoint, device=device, shape=first.shape)
        return np.zeros((len(first), 2, *first.shape[1:3]), np.float32)

    monkeypatch.setattr(flownet, "flownet_flow", fake)
    first, second = uint8_pair(colour=True)
    flow = compute_flow(first, second, "flownet", checkpoint="model.pt", device="cpu")
    assert flow.shape == (1, 2, H, W)
    assert calls == {"checkpoint": "model.pt", "device": "cpu", "shape": (1, H, W, 3)}
    assert flow_pkg.METHODS["flownet"].checkpoint and flow_pkg.METHODS["flownet"].serial


def test_a_registered_method_is_computed_and_labelled(monkeypatch):
    """One record makes a method: compute_flow runs its home's make_flow and the experiment table labels
    its runs; a name registered twice is refused."""
    import sys
    import types

    from pipeline import experiments

    home = types.ModuleType("pipeline.flow.shift")
    home.make_flow = lambda method, device, params: lambda a, b: np.full((len(a), 2, *a.shape[1:3]), params["u"],
                                                                         np.float32)
    monkeypatch.setitem(sys.modules, "pipeline.flow.shift", home)
    monkeypatch.setattr(flow_pkg, "METHODS", dict(flow_pkg.METHODS))
    monkeypatch.setattr(experiments, "METHODS", flow_pkg.METHODS)
    import pipeline.flow.dispatch as dispatch

    monkeypatch.setattr(dispatch, "METHODS", flow_pkg.METHODS)
    flow_pkg.register(flow_pkg.FlowMethod("shift", "Shift", "shift"))
    first, second = uint8_pair()
    assert np.array_equal(compute_flow(first, second, "shift", u=1.5), np.full((1, 2, H, W), 1.5, np.float32))
    assert experiments.method_label("shift-lsvo") == "LS-VO (Shift)"
    with pytest.raises(ValueError, match="registered already"):
        flow_pkg.register(flow_pkg.FlowMethod("shift", "Shift", "shift"))


@pytest.mark.slow  # 8-18 s: renders a world and runs BF on it
def test_bf_beats_dis_on_synthetic_ground_truth(tmp_path):
    """End-point error against the exact flow of the synthetic world at the pipeline's 300x94, pairs
    at steps 1-3 of two freshly rendered test sequences: BF (pipeline preset) below DIS medium at
    every step, and far below zero flow (the benchmark's 72 pairs: benchmarks/bench_flow.py)."""
    import cv2

    from pipeline.datasets.kitti import open_sequence
    from pipeline.datasets.synthetic import render_dataset, sequence_gt_flow

    root = tmp_path / "raw"
    render_dataset(root, ("08", "09"), frames=32, width=620, height=188, seed=0, progress=False)
    for step in (1, 2, 3):
        first, second, truth, valid = [], [], [], []
        for sequence in ("08", "09"):
            paths = open_sequence(root, sequence).image_paths
            for i in (8, 18, 28):
                for frames, k in ((first, i), (second, i + step)):
                    rgb = cv2.imread(str(paths[k]))[..., ::-1]
                    frames.append(cv2.resize(rgb, (300, 94), interpolation=cv2.INTER_AREA))
                flow, mask = sequence_gt_flow(root, sequence, i, i + step, 300, 94)
                truth.append(flow)
                valid.append(mask)
        first, second, truth, valid = map(np.stack, (first, second, truth, valid))

        def epe(method: str) -> float:
            return float(np.sqrt(((compute_flow(first, second, method) - truth) ** 2).sum(1))[valid].mean())

        bf, dis = epe("bf"), epe("dis")
        zero = float(np.sqrt((truth ** 2).sum(1))[valid].mean())
        assert bf < dis and bf < 0.6 * zero, (step, bf, dis, zero)
