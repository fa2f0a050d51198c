"""FlowNet: correlation, public checkpoint layouts, pixel units, chairs data, pretraining, benchmark."""

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import pretraining_killed_in_step

from pipeline.datasets.synthetic.chairs import render_chairs_pair
from pipeline.errors import InputError
from pipeline.flow.flownet import flownet_flow, import_checkpoint, load_checkpoint, network_size
from pipeline.flow.flownet.checkpoints import NORMALISATIONS, make_checkpoint, save_checkpoint
from pipeline.flow.flownet.correlation import correlate, correlation_offsets
from pipeline.flow.flownet.networks import Layout, build_flownet, normalise_pair
from pipeline.flow.flownet.pretrain import (
    chairs_test_pairs,
    flip,
    learning_rate,
    mean_epe,
    multiscale_epe,
    pretrain,
    resume_path,
)
from pipeline.io import sha256_file

ROOT = Path(__file__).resolve().parents[1]


def naive_correlation(first, second, max_displacement, stride):
    b, c, h, w = first.shape
    offsets = correlation_offsets(max_displacement, stride)
    out = torch.zeros(b, len(offsets), h, w, dtype=first.dtype)
    for k, (dy, dx) in enumerate(offsets):
        for y in range(h):
            for x in range(w):
                if 0 <= y + dy < h and 0 <= x + dx < w:
                    out[:, k, y, x] = (first[:, :, y, x] * second[:, :, y + dy, x + dx]).sum(1) / c
    return out


@pytest.mark.parametrize("max_displacement, stride, size", [(4, 2, (7, 9)), (20, 2, (5, 6)), (3, 1, (6, 5))])
def test_correlation_matches_naive_loop(max_displacement, stride, size):
    gen = torch.Generator().manual_seed(0)
    first, second = torch.randn(2, 2, 3, *size, generator=gen, dtype=torch.float64)
    fast = correlate(first, second, max_displacement, stride)
    assert fast.shape == (2, (2 * max_displacement // stride + 1) ** 2, *size)
    torch.testing.assert_close(fast, naive_correlation(first, second, max_displacement, stride))


@pytest.mark.parametrize("dx, dy", [(4, -2), (-10, 6), (0, 0)])
def test_correlation_channel_order_is_dy_major(dx, dy):
    features = torch.randn(1, 64, 40, 40, generator=torch.Generator().manual_seed(1))
    second = torch.roll(features, shifts=(dy, dx), dims=(2, 3))  # second[y + dy, x + dx] = first[y, x]
    volume = correlate(features, second)[0, :, 12:-12, 12:-12].mean(dim=(1, 2))
    assert volume.shape == (441,)
    assert int(volume.argmax()) == ((dy + 20) // 2) * 21 + (dx + 20) // 2
    assert correlation_offsets()[int(volume.argmax())] == (dy, dx)


# Which layers each public file has (see NOTES.md): variant, batch norm, deconv/predict/upsampled biases.
PUBLIC_FILES = {
    "flownets_EPE1.951": ("clement", Layout("S")),
    "flownets_bn_EPE2.459": ("clement", Layout("S", batch_norm=True)),
    "flownetc_EPE1.766": ("clement", Layout("C")),
    "flownets_from_caffe": ("clement-caffe", Layout("S")),
    "FlowNet2-S": ("nvidia", Layout("S", deconv_bias=True, predict_bias=True)),
    "FlowNet2-C": ("nvidia", Layout("C", deconv_bias=True, predict_bias=True, upsample_bias=True)),
}


def public_file(path: Path, layout: Layout, source: str, seed: int = 0) -> torch.nn.Module:
    """A checkpoint in a public layout, with random weights, as the ports save them."""
    torch.manual_seed(seed)
    model = build_flownet(layout)
    state = model.state_dict()
    if source.startswith("clement"):
        state = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}  # old PyTorch
        data = {"epoch": 300, "arch": "flownets", "state_dict": state, "best_EPE": 1.95, "div_flow": 20}
    else:
        data = {"epoch": 0, "best_EPE": torch.tensor(3.5), "state_dict": state}
    torch.save(data, path)
    return model.eval()


# Each round trip writes and reads 150 MB: one runs in the quick tier, the others with the slow ones.
@pytest.mark.parametrize(
    "name", [n if n == "FlowNet2-C" else pytest.param(n, marks=pytest.mark.slow) for n in PUBLIC_FILES]
)
def test_public_layouts_load_strictly(tmp_path, name):
    source, layout = PUBLIC_FILES[name]
    path = tmp_path / f"{name}.pth"
    original = public_file(path, layout, source)
    info = import_checkpoint(path, source, tmp_path / "MODEL.pt")
    assert info["layout"] == layout.as_dict()
    assert info["normalisation"] == NORMALISATIONS[source]
    assert info["source"] == source and info["source_sha256"] == sha256_file(path)
    assert info["div_flow"] == 20.0
    model, loaded = load_checkpoint(tmp_path / "MODEL.pt")
    assert loaded == info
    x = torch.randn(1, 6, 64, 64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        torch.testing.assert_close(model(x)[0], original(x)[0])


def test_normalisations():
    first = torch.zeros(1, 3, 2, 2)
    first[:, 0] = 255.0  # pure red
    second = torch.zeros(1, 3, 2, 2)
    clement = normalise_pair(first, second, NORMALISATIONS["clement"])[0, :, 0, 0]
    torch.testing.assert_close(clement, torch.tensor([0.55, -0.432, -0.411, -0.45, -0.432, -0.411]))
    caffe = normalise_pair(first, second, NORMALISATIONS["clement-caffe"])[0, :, 0, 0]
    torch.testing.assert_close(caffe, torch.tensor([-0.411, -0.432, 0.55, -0.411, -0.432, -0.45]))
    nvidia = normalise_pair(first, second, NORMALISATIONS["nvidia"])[0, :, 0, 0]
    torch.testing.assert_close(nvidia, torch.tensor([0.5, 0.0, 0.0, -0.5, 0.0, 0.0]))


def test_wrong_layout_fails_with_clear_message(tmp_path):
    good = build_flownet(Layout("S")).state_dict()
    state = dict(good)
    state.pop("predict_flow2.weight")
    state["flow_head.weight"] = torch.zeros(2)
    torch.save({"state_dict": state}, tmp_path / "renamed.pth")
    with pytest.raises(InputError, match=r"renamed.pth.*1 missing keys \(predict_flow2.weight\).*1 unexpected keys \(flow_head.weight\)"):
        import_checkpoint(tmp_path / "renamed.pth", "clement", tmp_path / "out.pt")

    torch.save({"state_dict": {f"layer{i}.weight": torch.zeros(1) for i in range(10)}}, tmp_path / "other.pth")
    with pytest.raises(InputError, match=r"10 unexpected keys \(layer0.weight, layer1.weight, layer2.weight, layer3.weight and 6 more\)"):
        import_checkpoint(tmp_path / "other.pth", "nvidia", tmp_path / "out.pt")

    wide = dict(good)
    wide["conv1.0.weight"] = torch.zeros(64, 12, 7, 7)  # flownet2's inner FlowNetS takes 12 channels
    torch.save({"state_dict": wide}, tmp_path / "wide.pth")
    with pytest.raises(InputError, match=r"wrong shape \(conv1.0.weight \(64, 12, 7, 7\) != \(64, 6, 7, 7\)\)"):
        import_checkpoint(tmp_path / "wide.pth", "nvidia", tmp_path / "out.pt")
    assert not (tmp_path / "out.pt").exists()

    with pytest.raises(InputError, match="not a project FlowNet checkpoint"):
        load_checkpoint(tmp_path / "wide.pth")


def test_flow_comes_back_in_input_pixels(tmp_path):
    """A network whose flow2 is forced to a constant: pixels at the input resolution, u and v rescaled."""
    model = build_flownet(Layout("S", predict_bias=True))
    with torch.no_grad():
        model.predict_flow2.weight.zero_()
        model.predict_flow2.bias.copy_(torch.tensor([0.5, -0.25]))  # x div_flow 20 -> (10, -5) network px
    save_checkpoint(tmp_path / "const.pt", make_checkpoint(model, "pretrained"))
    grey = np.random.default_rng(0).integers(0, 256, (2, 94, 300), dtype=np.uint8)
    assert network_size(94, 300) == (128, 384)
    flow = flownet_flow(grey, grey, tmp_path / "const.pt", batch_size=1)
    assert flow.shape == (2, 2, 94, 300) and flow.dtype == np.float32
    np.testing.assert_allclose(flow[:, 0], 10 * 300 / 384, rtol=1e-5)
    np.testing.assert_allclose(flow[:, 1], -5 * 94 / 128, rtol=1e-5)
    colour = np.repeat(grey[..., None], 3, axis=-1)[:1]
    small = flownet_flow(colour, colour, tmp_path / "const.pt", input_hw=(64, 192))
    np.testing.assert_allclose(small[:, 0], 10 * 300 / 192, rtol=1e-5)
    np.testing.assert_allclose(small[:, 1], -5 * 94 / 64, rtol=1e-5)


def test_checkpoint_is_required_unless_random_is_asked_for(tmp_path):
    frames = np.zeros((1, 64, 64), np.uint8)
    with pytest.raises(InputError, match="no checkpoint"):
        flownet_flow(frames, frames, None)
    with pytest.raises(InputError, match="not found"):
        flownet_flow(frames, frames, tmp_path / "missing.pt")
    with pytest.raises(InputError, match="uint8"):
        flownet_flow(frames.astype(np.float32), frames, None, allow_random=True)
    flow = flownet_flow(frames, frames, None, allow_random=True)
    assert flow.shape == (1, 2, 64, 64) and np.isfinite(flow).all()


def warp_error(img1, img2, flow):
    """Mean |img1 - img2 warped back through flow| where the warp stays inside the frame."""
    h, w = img1.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(img2.astype(np.float32), xs + flow[0], ys + flow[1], cv2.INTER_LINEAR, borderValue=-1)
    inside = (warped >= 0).all(axis=-1)
    return float(np.abs(warped - img1)[inside].mean())


def test_chairs_pairs_are_deterministic_with_exact_flow():
    a = render_chairs_pair(np.random.default_rng(3), 64, 96)
    b = render_chairs_pair(np.random.default_rng(3), 64, 96)
    assert a[0].shape == (64, 96, 3) and a[0].dtype == np.uint8 and a[2].shape == (2, 64, 96)
    assert a[2].dtype == np.float32 and all(np.array_equal(x, y) for x, y in zip(a, b))
    for objects in [(0, 1), (3, 4)]:
        img1, img2, flow = render_chairs_pair(np.random.default_rng(4), 96, 128, objects=objects)
        assert np.abs(flow).max() > 2  # it moves
        exact = warp_error(img1, img2, flow)
        # Bilinear resampling of the finest texture octave leaves a few grey levels; off by one pixel is much worse.
        assert exact < 0.6 * warp_error(img1, img2, flow + 1.0)
        assert exact < 0.6 * warp_error(img1, img2, np.zeros_like(flow))


def test_flip_changes_flow_sign():
    img1 = np.random.default_rng(5).integers(0, 256, (16, 20, 3)).astype(np.float32)
    img2 = np.roll(img1, shift=(1, 2), axis=(0, 1))  # moves right 2, down 1
    flow = np.stack([np.full((16, 20), 2.0), np.full((16, 20), 1.0)]).astype(np.float32)
    images, flipped = flip(np.stack([img1, img2]), flow, horizontal=True, vertical=True)
    np.testing.assert_array_equal(flipped[0], -2.0)
    np.testing.assert_array_equal(flipped[1], -1.0)
    np.testing.assert_array_equal(np.roll(images[0], shift=(-1, -2), axis=(0, 1)), images[1])


def test_multiscale_epe_values():
    flows = tuple(torch.zeros(2, 2, 16 // 2**k, 16 // 2**k) for k in range(5))
    target = torch.zeros(2, 2, 64, 64)
    target[:, 0], target[:, 1] = 60.0, 80.0  # |flow| = 100 px = 5 in div_flow units
    valid = torch.ones(2, 1, 64, 64)
    expected = sum(w * 5.0 * (16 // 2**k) ** 2 for k, w in enumerate((0.32, 0.08, 0.02, 0.01, 0.005)))
    assert float(multiscale_epe(flows, target, valid)) == pytest.approx(expected)
    valid[:, :, :32] = 0  # the upper half unknown: only the lower half counts, and flow6's one cell drops
    assert float(multiscale_epe(flows, target, valid)) == pytest.approx((expected - 0.005 * 5.0) / 2)


def test_learning_rate_schedules():
    assert [learning_rate(1e-3, "constant", k, 10) for k in (0, 5, 9)] == [1e-3] * 3
    assert learning_rate(1e-3, "cosine", 0, 10) == pytest.approx(1e-3)
    assert learning_rate(1e-3, "cosine", 5, 10) == pytest.approx(5e-4)
    assert learning_rate(1e-3, "cosine", 9, 10) == pytest.approx(1e-3 * (1 - np.cos(np.pi / 10)) / 2)
    with pytest.raises(InputError, match="unknown learning-rate schedule 'step'"):
        learning_rate(1e-3, "step", 0, 10)


def test_cosine_pretraining_decays_and_resumes_only_into_the_same_length(tmp_path, caplog):
    settings = dict(variant="S", batch_size=2, size=(64, 64), n_pairs=1, seed=2, progress=False, width=0.125,
                    lr_schedule="cosine", checkpoint_every=1)
    info = pretrain(tmp_path / "done.pt", steps=2, **settings)
    assert info["training"]["lr_schedule"] == "cosine" and info["training"]["steps"] == 2
    assert not resume_path(tmp_path / "done.pt").exists()  # finished: nothing left to resume
    with pretraining_killed_in_step(2):
        pretrain(tmp_path / "k.pt", steps=2, **settings)
    state = torch.load(resume_path(tmp_path / "k.pt"), weights_only=True)
    assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-4)  # saved after step 1 of 2, whose rate is the full 1e-4
    with caplog.at_level("WARNING"):  # a 3-step cosine is another decay: the 2-step state is not used
        info = pretrain(tmp_path / "k.pt", steps=3, **settings)
    assert "other settings" in caplog.text and len(info["training"]["losses"]) == 3


@pytest.mark.slow
def test_pretraining_reduces_epe_and_resumes_exactly(tmp_path, caplog):
    settings = dict(variant="S", batch_size=2, lr=1e-3, size=(64, 64), n_pairs=3, seed=7, progress=False,
                    width=0.25)
    pairs = chairs_test_pairs(3, 64, 64, seed=7)  # n_pairs=3 renders this same tiny set first
    info = pretrain(tmp_path / "a.pt", steps=30, checkpoint_every=30, **settings)
    model, loaded = load_checkpoint(tmp_path / "a.pt")
    assert loaded["source"] == "pretrained" and loaded["normalisation"] == NORMALISATIONS["clement"]
    assert loaded["training"]["steps"] == 30 and info == loaded
    # The prediction heads start at zero, so the untrained network's EPE is the zero-flow EPE.
    before = float(np.mean([np.linalg.norm(p[2], axis=0).mean() for p in pairs]))
    assert mean_epe(model, loaded, pairs) < 0.95 * before  # measured 0.92 (30 steps, CPU)

    assert not resume_path(tmp_path / "a.pt").exists()  # a finished run leaves no state to resume


def test_pretraining_killed_after_a_mid_run_checkpoint_resumes_exactly(tmp_path):
    """A crash between checkpoints resumes from the last one (its step, weights and generator state)."""
    settings = dict(variant="S", batch_size=2, lr=2e-4, size=(64, 64), n_pairs=3, seed=7, progress=False,
                    width=0.25)
    pretrain(tmp_path / "straight.pt", steps=5, **settings)
    with pretraining_killed_in_step(4):
        pretrain(tmp_path / "killed.pt", steps=5, checkpoint_every=2, **settings)
    assert torch.load(resume_path(tmp_path / "killed.pt"), weights_only=True)["step"] == 2
    pretrain(tmp_path / "killed.pt", steps=5, checkpoint_every=2, **settings)
    a, b = (torch.load(tmp_path / f"{n}.pt", weights_only=True) for n in ("straight", "killed"))
    assert a["training"]["losses"] == b["training"]["losses"]
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=0, atol=0)


@pytest.mark.slow
def test_benchmark_script_writes_table_and_json(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("bench_flownet", ROOT / "benchmarks" / "bench_flownet.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "flownet.json"
    bench.main(["--batch-sizes", "1", "--repeats", "1", "--input-size", "30", "60", "--out", str(out)])
    results = json.loads(out.read_text())
    assert {(r["variant"], r["batch_size"]) for r in results["timings"]} == {("S", 1), ("C", 1)}
    assert all(r["network_size"] == [64, 128] and r["ms_per_pair"] > 0 for r in results["timings"])
    assert "ms per pair" in capsys.readouterr().out


def parameter_count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("variant", ["S", "C"])
def test_width_one_is_the_public_layout_and_narrow_networks_shrink(variant):
    layout = Layout(variant)
    assert layout.width == 1.0 and layout.as_dict()["width"] == 1.0
    public = build_flownet(layout, init=False)
    shapes = {k: tuple(v.shape) for k, v in public.state_dict().items()}
    # FlowNetPytorch's shapes (ConvTranspose2d weights are (in, out, k, k)).
    assert shapes["conv1.0.weight"] == ((64, 6, 7, 7) if variant == "S" else (64, 3, 7, 7))
    assert shapes["conv3_1.0.weight"] == ((256, 256, 3, 3) if variant == "S" else (256, 473, 3, 3))
    assert shapes["conv6_1.0.weight"] == (1024, 1024, 3, 3) and shapes["deconv5.0.weight"] == (1024, 512, 4, 4)
    assert shapes["deconv4.0.weight"] == (1026, 256, 4, 4) and shapes["deconv2.0.weight"] == (386, 64, 4, 4)
    assert shapes["predict_flow5.weight"] == (2, 1026, 3, 3) and shapes["predict_flow2.weight"] == (2, 194, 3, 3)
    narrow = build_flownet(Layout(variant, batch_norm=True, width=0.25), init=False)
    assert set(narrow.state_dict()) == set(build_flownet(Layout(variant, batch_norm=True), init=False).state_dict())
    assert narrow.conv1[0].in_channels == (6 if variant == "S" else 3) and narrow.conv1[0].out_channels == 16
    assert narrow.predict_flow2.in_channels == 32 + 16 + 2  # conv2, deconv2 and the upsampled flow
    if variant == "C":
        assert narrow.conv3_1[0].in_channels == 8 + 441  # conv_redir (32 / 4) and the full correlation
    assert parameter_count(narrow) < parameter_count(public) / 10


def test_narrow_network_runs_and_round_trips(tmp_path):
    torch.manual_seed(0)
    model = build_flownet(Layout("S", batch_norm=True, width=0.25)).eval()
    x = torch.randn(2, 6, 64, 192, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        flows = model(x)
    assert [tuple(f.shape) for f in flows] == [(2, 2, 16 // 2**k, 48 // 2**k) for k in range(5)]
    save_checkpoint(tmp_path / "narrow.pt", make_checkpoint(model, "pretrained"))
    loaded, info = load_checkpoint(tmp_path / "narrow.pt")
    assert info["layout"]["width"] == 0.25 and loaded.layout == model.layout
    with torch.no_grad():
        torch.testing.assert_close(loaded(x)[0], flows[0], rtol=0, atol=0)


def test_checkpoint_without_width_loads_as_width_one(tmp_path):
    checkpoint = make_checkpoint(build_flownet(Layout("S")), "pretrained")
    del checkpoint["layout"]["width"]  # written before the width existed
    save_checkpoint(tmp_path / "old.pt", checkpoint)
    model, _ = load_checkpoint(tmp_path / "old.pt")
    assert model.layout == Layout("S")


def test_pretrain_records_width_and_restarts_for_another(tmp_path, caplog):
    settings = dict(variant="S", batch_size=2, size=(64, 64), n_pairs=1, seed=1, progress=False, width=0.125)
    info = pretrain(tmp_path / "n.pt", steps=1, **settings)
    assert info["layout"]["width"] == 0.125 and info["training"]["width"] == 0.125
    assert load_checkpoint(tmp_path / "n.pt")[0].conv1[0].out_channels == 8
    with pretraining_killed_in_step(2):  # leaves a resume state of width 0.125 after step 1
        pretrain(tmp_path / "n.pt", steps=2, checkpoint_every=1, **settings)
    with caplog.at_level("WARNING"):
        info = pretrain(tmp_path / "n.pt", steps=2, **{**settings, "width": 0.25})
    assert "other settings" in caplog.text and "'width': 0.125" in caplog.text
    assert info["layout"]["width"] == 0.25 and len(info["training"]["losses"]) == 2
