"""``jde-small-thin`` (the half-width stride-4 part), ``jde-small-thin-id8`` (its ``id`` head also
reading the stride-8 neck), ``jde-small-thin-id8-hc8`` (a stride-8 class context too) and their
least-squares initialisation from a full-width export (:mod:`export.thin`)."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from amot_cli.detect.model_meta import ModelMeta  # noqa: E402
from export.jde_small import DEFAULT_CLASSES, build, load_folded_onnx  # noqa: E402
from export.thin import fit_thin, patches, ridge  # noqa: E402


def test_ridge_and_patches_hand_values() -> None:
    """ridge() recovers an exact linear map with its bias; patches() @ a flattened 3x3 kernel is
    that convolution (zero padding) at the chosen cells."""
    x = torch.tensor([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0], [2.0, 3.0], [-1.0, 2.0]])
    y = x @ torch.tensor([[2.0, -1.0], [0.5, 3.0]]).T + torch.tensor([1.0, -2.0])  # (5, 2)
    w, b = ridge(x, y, lam=0.0)
    np.testing.assert_allclose(w.numpy(), [[2.0, -1.0], [0.5, 3.0]], atol=1e-5)
    np.testing.assert_allclose(b.numpy(), [1.0, -2.0], atol=1e-5)
    fm = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(1, 2, 3, 4)
    kernel = torch.zeros(1, 2, 3, 3)
    kernel[0, 0, 1, 1], kernel[0, 1, 0, 0] = 1.0, 10.0  # own cell of channel 0 + up-left of channel 1
    cells = torch.tensor([0, 5, 11])                    # (row, col) (0,0), (1,1), (2,3)
    got = patches(fm, 3, cells) @ kernel.flatten(1).T
    # channel 0 holds 0..11, channel 1 holds 12..23; the up-left neighbour of (0,0) is padding
    np.testing.assert_allclose(got[:, 0].numpy(), [0.0, 5.0 + 10 * 12, 11.0 + 10 * 18])
    conv = torch.nn.functional.conv2d(fm, kernel, padding=1).flatten()[cells]
    np.testing.assert_allclose(got[:, 0].numpy(), conv.numpy())


def _full_network() -> torch.nn.Module:
    """A jde-small-hcf with random weights, BatchNorm statistics and branches (none at zero)."""
    torch.manual_seed(0)
    full = build("jde-small-hcf", len(DEFAULT_CLASSES))
    with torch.no_grad():
        for m in full.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_var.uniform_(0.5, 2.0), m.running_mean.normal_(0.0, 0.1), m.bias.normal_(0.0, 0.1)
        for conv in (full.fine, full.hm_context[2]):
            torch.nn.init.normal_(conv.weight, std=0.05)
    return full.eval()


def _images(meta: ModelMeta) -> torch.Tensor:
    from amot_cli.detect.preprocess import preprocess
    from amot_cli.synth import render_frames

    frames = render_frames("uav", seed=7, num_frames=3, stride=5) + render_frames("hard", seed=8, num_frames=3, stride=5)
    return torch.from_numpy(np.concatenate([preprocess(f, meta)[0] for f in frames]))


def test_thin_fit_follows_the_full_model_and_round_trips(tmp_path) -> None:
    """Fitted to a full-width network on synthetic frames, the thin network's outputs are far
    closer to it than the same network before the fit; the fitted network survives ONNX export
    -> load_folded_onnx, its arch is recognised from the file, and a full-width file does not load."""
    pytest.importorskip("onnxruntime")
    from export.arch import jde_arch_of
    from export.onnx_export import export_onnx

    meta = ModelMeta(input_hw=(192, 352), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="test")
    full = _full_network()
    images = _images(meta)
    torch.manual_seed(0)
    thin = build("jde-small-thin", len(DEFAULT_CLASSES)).eval()
    thin.load_state_dict({k: v for k, v in full.state_dict().items() if k.startswith(("stem", "s4.", "s8", "s16", "s32"))},
                         strict=False)
    with torch.no_grad():
        ref = full(images)
        before = thin(images)
        fit = fit_thin(full, thin, images, num_cells=20000)
        after = thin(images)
    assert set(fit) >= {"smooth.0", "trunk", "head hm", "head id", "hm context"}
    for key in ("hm", "wh", "id"):
        err_before = float(((before[key] - ref[key]) ** 2).mean())
        err_after = float(((after[key] - ref[key]) ** 2).mean())
        assert err_after < 0.2 * err_before, (key, err_before, err_after)
    assert fit["head hm"] > 0.8 and fit["head id"] > 0.8
    out = tmp_path / "thin.onnx"
    export_onnx(thin, out, meta)
    again = build("jde-small-thin", len(DEFAULT_CLASSES))
    assert load_folded_onnx(again, str(out)) == []
    with torch.no_grad():
        np.testing.assert_allclose(again.eval()(images[:1])["hm"].numpy(), after["hm"][:1].numpy(), atol=1e-4)
    full_path = tmp_path / "full.onnx"
    export_onnx(full, full_path, meta)
    assert jde_arch_of(str(out)) == "jde-small-thin" and jde_arch_of(str(full_path)) == "jde-small-hcf"
    with pytest.raises(ValueError, match="does not fit"):
        load_folded_onnx(build("jde-small-thin", len(DEFAULT_CLASSES)), str(full_path))


def _starts_as(small, big, images, new_keys: list[str]) -> dict:
    """Load ``small``'s weights into ``big`` (``small`` plus zero-initialised layers): exactly
    ``new_keys`` are missing and ``big`` gives ``small``'s outputs on ``images`` (N, 3, H, W)
    bit for bit. Returns ``small``'s outputs."""
    missing = big.load_state_dict(small.state_dict(), strict=False).missing_keys
    assert sorted(missing) == new_keys
    out = small(images)
    for key, value in out.items():
        np.testing.assert_array_equal(big(images)[key].numpy(), value.numpy())
    return out


def _export_nested(tmp_path, meta: ModelMeta, small: tuple, big: tuple, refusal: str):
    """Export ``small`` and ``big`` ((net, arch) pairs, ``big`` = ``small`` plus layers): each file is
    recognised as its arch, the small file loads into the big net (nothing missing), and the big
    file is refused by the small net with ``refusal``. Returns the big file's path."""
    from export.arch import jde_arch_of
    from export.onnx_export import export_onnx

    paths = []
    for net, arch in (small, big):
        paths.append(tmp_path / f"{arch}.onnx")
        export_onnx(net, paths[-1], meta)
        assert jde_arch_of(str(paths[-1])) == arch
    assert load_folded_onnx(build(big[1], len(DEFAULT_CLASSES)), str(paths[0])) == []
    with pytest.raises(ValueError, match=refusal):
        load_folded_onnx(build(small[1], len(DEFAULT_CLASSES)), str(paths[1]))
    return paths[1]


def test_id8_starts_as_thin_fits_the_id_map_better_and_keeps_the_trunk_int8(tmp_path) -> None:
    """jde-small-thin-id8 with a jde-small-thin file's weights (its stride-8 id conv at zero) gives
    that file's outputs exactly; fitted to the same full network, its id map (trunk + stride-8 neck,
    one least-squares fit) fits at least as well as the trunk alone, and the other layers' fits are
    the thin network's. Exported, it is recognised as jde-small-thin-id8, a thin file loads into it,
    it does not load into jde-small-thin, and int8 quantization keeps only the id path float (the
    two id convs, the upsampling and the sum), not the trunk the upsampling's size could pull in."""
    pytest.importorskip("onnxruntime")
    from export.quantize import head_nodes

    onnx = pytest.importorskip("onnx")
    meta = ModelMeta(input_hw=(192, 352), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="test")
    full, images = _full_network(), _images(meta)
    thin = build("jde-small-thin", len(DEFAULT_CLASSES)).eval()
    id8 = build("jde-small-thin-id8", len(DEFAULT_CLASSES)).eval()
    with torch.no_grad():
        fit_thin_r2 = fit_thin(full, thin, images, num_cells=20000)
        _starts_as(thin, id8, images[:2], ["id8.bias", "id8.weight"])
        fit_id8_r2 = fit_thin(full, id8, images, num_cells=20000)
        ref_id, thin_id, id8_id = full(images)["id"], thin(images)["id"], id8(images)["id"]
    assert fit_id8_r2["head id + stride-8 id"] >= fit_thin_r2["head id"] - 1e-4
    assert float(id8.id8.weight.detach().abs().max()) > 0  # the stride-8 conv carries part of the fit
    assert float(((id8_id - ref_id) ** 2).mean()) <= float(((thin_id - ref_id) ** 2).mean()) * 1.01
    for name in ("smooth.0", "trunk", "head hm", "hm context"):
        assert fit_id8_r2[name] == pytest.approx(fit_thin_r2[name], abs=1e-6)
    out = _export_nested(tmp_path, meta, (thin, "jde-small-thin"), (id8, "jde-small-thin-id8"),
                         "stride-8 id conv id8 .* does not fit")
    graph = onnx.load(str(out))
    ops = {n.name: n.op_type for n in graph.graph.node}
    float_id = [n for n in head_nodes(graph, ["id"]) if ops.get(n) != "Constant"]  # (the scales)
    assert sorted(ops[n] for n in float_id) == ["Add", "Conv", "Conv", "Resize"], float_id


def test_hc8_starts_as_id8_adds_a_stride8_class_context_and_quantizes_only_its_last_conv_float(tmp_path) -> None:
    """jde-small-thin-id8-hc8 with a jde-small-thin-id8 file's weights (its stride-8 class context
    at zero) gives that file's outputs exactly, and export.thin fits it as it fits jde-small-thin-id8.
    Once the branch's last conv is non-zero, the hm logits change by a stride-8 map upsampled by
    nearest neighbour (constant over each 2x2 block of cells) and nothing else changes. Exported,
    it is recognised by its weights, an id8 file loads into it, it does not load into id8, and int8
    quantization keeps the branch's last 1x1 float (with the hm conv and the upsampling) but
    quantizes its first 1x1 like the other neck convs."""
    pytest.importorskip("onnxruntime")
    from export.quantize import head_nodes

    onnx = pytest.importorskip("onnx")
    meta = ModelMeta(input_hw=(192, 352), classes=DEFAULT_CLASSES, stride=4, wh_format="wh", source="test")
    full, images = _full_network(), _images(meta)
    id8 = build("jde-small-thin-id8", len(DEFAULT_CLASSES)).eval()
    hc8 = build("jde-small-thin-id8-hc8", len(DEFAULT_CLASSES)).eval()
    with torch.no_grad():
        fit_id8 = fit_thin(full, id8, images, num_cells=20000)
        before = _starts_as(id8, hc8, images[:2], ["hm8.0.bias", "hm8.0.weight", "hm8.2.bias", "hm8.2.weight"])
        assert fit_thin(full, hc8, images, num_cells=20000) == pytest.approx(fit_id8, abs=1e-6)
        torch.nn.init.normal_(hc8.hm8[2].weight, std=0.5), torch.nn.init.constant_(hc8.hm8[2].bias, 0.25)
        after = hc8(images[:2])
    for key in ("wh", "reg", "id"):
        np.testing.assert_array_equal(after[key].numpy(), before[key].numpy())
    delta = (after["hm"] - before["hm"]).numpy()  # (2, C, H/4, W/4)
    assert np.abs(delta).max() > 0.1
    np.testing.assert_allclose(delta, np.repeat(np.repeat(delta[:, :, ::2, ::2], 2, 2), 2, 3), atol=1e-5)
    out = _export_nested(tmp_path, meta, (id8, "jde-small-thin-id8"), (hc8, "jde-small-thin-id8-hc8"),
                         "stride-8 hm context conv hm8.0 .* does not fit")
    graph = onnx.load(str(out))
    ops = {n.name: n.op_type for n in graph.graph.node}
    float_hm = [ops[n] for n in head_nodes(graph, ["hm"]) if ops.get(n) != "Constant"]
    assert float_hm.count("Conv") == 3 and "Resize" in float_hm and "Relu" not in float_hm, float_hm
