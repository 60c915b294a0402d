"""The TF.js interpreter, the appearance map and the NanoDet converter, on small graphs built
here (tests/tfjs_builder.py) and checked against NumPy/OpenCV references computed by hand."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from export.appearance import AppearanceConfig, AppearanceMap  # noqa: E402
from export.convert_nanodet import build_nanodet, convert, find_levels  # noqa: E402
from export.tfjs_graph import TfjsError, TfjsModule, load_tfjs  # noqa: E402
from tfjs_builder import TfjsBuilder, f16, nanodet_like  # noqa: E402


def conv_nhwc(x: np.ndarray, f: np.ndarray, b: np.ndarray, stride: int) -> np.ndarray:
    """Plain-loop VALID convolution: x [H, W, Ci], f [kh, kw, Ci, Co] -> [Ho, Wo, Co]."""
    kh, kw, _, co = f.shape
    ho, wo = (x.shape[0] - kh) // stride + 1, (x.shape[1] - kw) // stride + 1
    out = np.zeros((ho, wo, co), np.float64)
    for i in range(ho):
        for j in range(wo):
            patch = x[i * stride:i * stride + kh, j * stride:j * stride + kw]
            out[i, j] = np.tensordot(patch, f, axes=([0, 1, 2], [0, 1, 2])) + b
    return out


def test_conv_pad_transpose_leaky_match_numpy(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    filt, bias = f16(rng.normal(size=(3, 3, 2, 3))), f16(rng.normal(size=3))
    g = TfjsBuilder((1, 2, 8, 8))
    p = g.node("pad", "Pad", ["input_1", g.const("pads", np.array([[0, 0], [0, 0], [1, 1], [1, 1]]))])
    t = g.transpose("t1", p, [0, 2, 3, 1])
    c = g.conv("conv", t, filt, bias, strides=2)
    t2 = g.transpose("t2", c, [0, 3, 1, 2])
    out = g.node("act", "LeakyRelu", [t2], alpha={"f": 0.1})
    graph = load_tfjs(g.save(tmp_path, [out]))
    x = rng.normal(size=(1, 2, 8, 8)).astype(np.float32)
    (got,) = TfjsModule(graph, [out])(torch.from_numpy(x))
    padded = np.pad(x[0].transpose(1, 2, 0), ((1, 1), (1, 1), (0, 0)))
    ref = conv_nhwc(padded, filt, bias, 2).transpose(2, 0, 1)
    ref = np.where(ref > 0, ref, 0.1 * ref)
    assert got.shape == (1, 3, 4, 4)
    np.testing.assert_allclose(got.detach().numpy()[0], ref, atol=1e-5)


def test_round_trip_transposes_vanish_from_the_traced_graph(tmp_path: Path) -> None:
    g = TfjsBuilder((1, 2, 8, 8))
    t = g.transpose("t1", "input_1", [0, 2, 3, 1])
    c = g.conv("conv", t, np.ones((1, 1, 2, 2)), np.zeros(2))
    out = g.transpose("t2", c, [0, 3, 1, 2])
    module = TfjsModule(load_tfjs(g.save(tmp_path, [out])), [out]).eval()
    path = tmp_path / "m.onnx"
    torch.onnx.export(module, (torch.zeros(1, 2, 8, 8),), str(path), dynamo=False,
                      input_names=["images"], output_names=["y"])
    ops = [n.op_type for n in onnx.load(str(path)).graph.node]
    assert "Transpose" not in ops and ops.count("Conv") == 1


def test_a_round_trip_transpose_returns_only_its_own_source(tmp_path: Path) -> None:
    """Undoing a permutation returns the tensor it was made from, and only for that very tensor:
    another tensor that gets a freed permuted temporary's id (CPython reuses ids) must be
    permuted, not answered with the stale source (it was, rarely: a flaky NanoDet fine-tune
    whose heads came back with another layer's channels)."""
    g = TfjsBuilder((1, 2, 8, 8))
    out = g.transpose("t1", "input_1", [0, 2, 3, 1])
    module = TfjsModule(load_tfjs(g.save(tmp_path, [out])), [out])
    module._parents = {}
    x, z = torch.zeros(1, 2, 3, 4), torch.ones(1, 4, 2, 3)
    nhwc = module._permute(x, (0, 2, 3, 1))
    assert module._permute(nhwc, (0, 3, 1, 2)) is x
    # z takes over the id entry of the permuted tensor, as a reused id would
    module._parents[id(z)] = module._parents.pop(id(nhwc))
    back = module._permute(z, (0, 3, 1, 2))
    assert back is not x and back.shape == (1, 3, 4, 2) and torch.equal(back, z.permute(0, 3, 1, 2))
    # a forward leaves no entries behind
    module(torch.zeros(1, 2, 8, 8))
    assert module._parents == {}


def test_depthwise_same_pool_resize_concat_split(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    dw = f16(rng.normal(size=(3, 3, 2, 1)))
    g = TfjsBuilder((1, 2, 6, 6))
    nhwc = g.transpose("t", "input_1", [0, 2, 3, 1])
    d = g.conv("dw", nhwc, dw, None, padding="SAME", depthwise=True)
    pool = g.node("pool", "MaxPool", [d], data_format={"s": "TkhXQw=="}, padding={"s": "U0FNRQ=="},
                  ksize={"list": {"i": ["1", "2", "2", "1"]}},
                  strides={"list": {"i": ["1", "2", "2", "1"]}})
    up = g.node("up", "ResizeBilinear", [pool, g.const("size", np.array([6, 6]))],
                align_corners={"b": False}, half_pixel_centers={"b": True})
    cat = g.node("cat", "ConcatV2", [up, d, g.const("axis", np.array(3))])
    g.node("split", "SplitV", [cat, g.const("sizes", np.array([1, 3])), g.const("dim", np.array(3))])
    sig = g.node("sig", "Sigmoid", ["split"])
    graph = load_tfjs(g.save(tmp_path, [sig, "split:1"]))
    x = rng.normal(size=(1, 2, 6, 6)).astype(np.float32)
    got_sig, got_rest = (v.detach().numpy()[0] for v in TfjsModule(graph, [sig, "split:1"])(torch.from_numpy(x)))
    # reference: SAME depthwise 3x3 (pad 1 each side), 2x2/2 max pool, 2x bilinear (half-pixel)
    xh = np.pad(x[0].transpose(1, 2, 0), ((1, 1), (1, 1), (0, 0)))
    dref = np.stack([conv_nhwc(xh[..., c:c + 1], dw[:, :, c:c + 1, :], np.zeros(1), 1)[..., 0]
                     for c in range(2)], axis=-1)
    pref = dref.reshape(3, 2, 3, 2, 2).max(axis=(1, 3))
    uref = np.stack([cv2.resize(pref[..., c].astype(np.float32), (6, 6), interpolation=cv2.INTER_LINEAR)
                     for c in range(2)], axis=-1)
    np.testing.assert_allclose(got_sig, 1 / (1 + np.exp(-uref[..., :1])), atol=1e-5)
    np.testing.assert_allclose(got_rest, np.concatenate([uref[..., 1:], dref], -1), atol=1e-5)


def test_resize_scales_with_the_input_size(tmp_path: Path) -> None:
    g = TfjsBuilder((1, 1, 4, 4))
    nhwc = g.transpose("t", "input_1", [0, 2, 3, 1])
    up = g.node("up", "ResizeBilinear", [nhwc, g.const("size", np.array([8, 8]))],
                half_pixel_centers={"b": True})
    (out,) = TfjsModule(load_tfjs(g.save(tmp_path, [up])), [up])(torch.zeros(1, 1, 6, 10))
    assert tuple(out.shape) == (1, 12, 20, 1)  # the constant 8x8 meant "twice the 4x4 input"


def test_bad_files_and_unknown_ops_are_named(tmp_path: Path) -> None:
    g = TfjsBuilder((1, 1, 4, 4))
    g.node("weird", "Erf", ["input_1"])
    graph = load_tfjs(g.save(tmp_path / "a", ["weird"]))
    with pytest.raises(TfjsError, match="'Erf'"):
        TfjsModule(graph, ["weird"])(torch.zeros(1, 1, 4, 4))
    g2 = TfjsBuilder((1, 1, 4, 4))
    g2.const("w", np.ones((8, 8)))
    path = g2.save(tmp_path / "b", ["w"])
    (path.parent / "model.bin").write_bytes(b"\0" * 10)
    with pytest.raises(TfjsError, match="end inside w"):
        load_tfjs(path)
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(TfjsError, match="not a TF.js graph model"):
        load_tfjs(tmp_path / "c.json")


def test_colour_layout_by_hand() -> None:
    # 4x4 single-row-varying image, 2x2 cells: cell colours per channel are the row means.
    img = np.zeros((1, 3, 4, 4), np.float32)
    img[0, 0] = np.array([1, 1, 3, 3])[:, None]     # channel 0: rows 1,1,3,3 -> cells 1, 3
    img[0, 1] = 2.0
    amap = AppearanceMap(AppearanceConfig(stride=2, window_hw=(3, 1), smooth=1, colour_weight=1.0,
                                          use_features=False))
    raw = amap.colour_layout(torch.from_numpy(img))[0].numpy()   # [9, 2, 2]
    assert raw.shape == (9, 2, 2)
    # window rows dy = -1, 0, +1 (replicate padding), channels (c0, c1, c2) each
    np.testing.assert_allclose(raw[[0, 3, 6], 0, 0], [1, 1, 3])   # top cell: above=itself, below=3
    np.testing.assert_allclose(raw[[0, 3, 6], 1, 0], [1, 3, 3])
    np.testing.assert_allclose(raw[[1, 4, 7], 1, 1], [2, 2, 2])
    out = amap(torch.from_numpy(img))[0].numpy()
    np.testing.assert_allclose(np.linalg.norm(out, axis=0), 1.0, atol=1e-6)


def test_nanodet_outputs_follow_the_gfl_split_layout(tmp_path: Path) -> None:
    path = nanodet_like(tmp_path)
    cfg = AppearanceConfig(stride=8, window_hw=(3, 3), smooth=1)
    model = build_nanodet(path, cfg)
    levels = find_levels(model.body.graph)
    # level 8 walks back through the head and two transposes to the NHWC neck Add
    assert [lv.feature for lv in levels] == ["neck", "p16"]
    assert levels[0].feature_to_nchw == (0, 3, 1, 2) and levels[1].feature_to_nchw == (0, 3, 1, 2)
    assert model.strides((32, 64)) == [8, 16]
    x = torch.rand(1, 3, 32, 64)
    cls, reg, ident = model(x)
    heads = TfjsModule(model.body.graph, [lv.head for lv in levels])(x)
    flat = [h.detach().numpy()[0].reshape(10, -1).T for h in heads]     # row-major cells
    assert cls.shape == (1, 4 * 8 + 2 * 4, 2) and reg.shape == (1, 40, 8)
    np.testing.assert_allclose(cls[0].detach().numpy(), 1 / (1 + np.exp(-np.concatenate(flat)[:, :2])), atol=1e-6)
    np.testing.assert_allclose(reg[0].detach().numpy(), np.concatenate(flat)[:, 2:], atol=1e-6)
    assert ident.shape == (1, 4 + 27, 4, 8)


def test_convert_writes_a_contract_2_gfl_model(tmp_path: Path) -> None:
    import onnxruntime as ort

    out = tmp_path / "nd.onnx"
    report = convert(nanodet_like(tmp_path / "g"), out, input_hw=(32, 64),
                     appearance=AppearanceConfig(stride=8, window_hw=(3, 3), smooth=1))
    assert max(report["max_abs_diff"].values()) < 1e-4
    props = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert props["amot.contract"] == "2" and props["amot.head"] == "gfl"
    assert json.loads(props["amot.gfl.strides"]) == [8, 16] and props["amot.gfl.reg_max"] == "1"
    assert json.loads(props["amot.classes"]) == ["person", "bicycle"]
    assert json.loads(props["amot.class_map"]) == {"person": 1, "bicycle": 3}
    assert props["amot.reid_dim"] == "31" and props["amot.id_stride"] == "8"
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    cls, reg, ident = sess.run(["cls", "reg", "id"], {"images": np.zeros((1, 3, 64, 96), np.float32)})
    assert cls.shape == (1, 8 * 12 + 4 * 6, 2) and ident.shape == (1, 31, 8, 12)  # dynamic size
