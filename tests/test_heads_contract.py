"""Contract 2 metadata (``amot.head``, family keys, ``amot.id_stride``, ``amot.class_map``), the
unchanged contract-1 path, ``amot info`` on a family model, and a model without ``id`` through
``amot track`` (motion-only tracking)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import make_contract_model, run_amot
from head_models import base_props, make_head_model

from amot_cli.detect.head_params import GflParams, YoloParams, params_doc
from amot_cli.detect.model_meta import ModelMeta
from amot_cli.detect.onnx_model import OnnxDetector
from amot_cli.errors import AmotError

pytest.importorskip("onnx")

GFL_KEYS = {"strides": "[8, 16, 32]", "reg_max": "7", "layout": "split"}


def test_contract1_model_unchanged(tmp_path: Path) -> None:
    import onnx
    from onnx import numpy_helper

    path = make_contract_model(tmp_path / "toy.onnx")
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    meta = ModelMeta.from_props(props)
    assert meta.head == "centernet" and meta.head_params is None and meta.to_props() == props
    assert ModelMeta.from_props(dict(props, **{"amot.classes": '["pedestrian", "dog"]'})).category_ids == [1, 11]
    det = OnnxDetector(path, threads=1, min_score=0.6)
    assert det.output_names == ["hm", "wh", "reg", "id"] and det.has_appearance
    # a 4x4 block at cell (5, 3) with RGB (1, 1, 0): the 4x4 mean pool gives hm = sigmoid(1) for both
    # classes there (0.5 elsewhere), wh = (1, 1) cells, reg = (1, 0) -> centre (6, 3) cells = (24, 12) px
    img = np.zeros((64, 96, 3), np.uint8)
    img[12:16, 20:24] = (0, 255, 255)
    dets, frame = det.detect(img)
    np.testing.assert_allclose(dets.boxes_xyxy, [[22, 10, 26, 14]] * 2, atol=1e-4)
    np.testing.assert_allclose(dets.scores, [1 / (1 + math.exp(-1))] * 2, atol=1e-6)
    assert dets.classes.tolist() == [1, 4] and frame.stride == 4 and frame.map_hw == (16, 24)
    w = numpy_helper.to_array(next(i for i in onnx.load(str(path)).graph.initializer if i.name == "id_w"))
    e = w[:, :, 0, 0] @ np.array([1.0, 1.0, 0.0])
    np.testing.assert_allclose(dets.embeddings, [e / np.linalg.norm(e)] * 2, atol=1e-5)


def test_contract2_round_trip() -> None:
    gfl = ModelMeta(input_hw=(416, 416), classes=("person", "car"), contract=2, head="gfl", stride=0,
                    reid_dim=64, head_params=GflParams(strides=(8, 16, 32), reg_max=7, layout="split"),
                    id_stride=8, class_map={"person": 1, "car": 4})
    props = gfl.to_props()
    assert props["amot.head"] == "gfl" and props["amot.gfl.strides"] == "[8, 16, 32]"
    assert props["amot.id_stride"] == "8" and "amot.hm_sigmoid" not in props and "amot.stride" not in props
    assert ModelMeta.from_props(props) == gfl and gfl.appearance_stride == 8
    yolo = ModelMeta(input_hw=(640, 640), classes=("person",), contract=2, head="yolo", stride=0, reid_dim=0,
                     head_params=YoloParams(objectness=True, grid_strides=(8, 16, 32)))
    assert ModelMeta.from_props(yolo.to_props()) == yolo and yolo.appearance_stride is None
    coco = ModelMeta.from_props(base_props((64, 64), ("person", "bicycle", "car", "motorcycle", "bus", "truck",
                                                      "dog", "van"), "yolo", {}))
    assert coco.category_ids == [1, 3, 4, 10, 9, 6, -1, 5]   # COCO table, VisDrone names, dog dropped


@pytest.mark.parametrize("change, needle", [
    ({"amot.contract": "1"}, "amot.head is a contract-2 key"),
    ({"amot.head": "ssd"}, "amot.head must be one of centernet, gfl, yolo"),
    ({"amot.gfl.reg_max": None}, "needs the key amot.gfl.reg_max"),
    ({"amot.gfl.regmax": "7"}, "unknown key amot.gfl.regmax"),
    ({"amot.gfl.layout": "stacked"}, "amot.gfl.layout: expected split or packed"),
    ({"amot.gfl.strides": "[8, -16]"}, "amot.gfl.strides: expected a JSON list of positive integers"),
    ({"amot.gfl.nms_iou": "1.5"}, r"amot.gfl.nms_iou: expected a number in \(0, 1\]"),
    ({"amot.class_map": '{"persn": 1}'}, "amot.class_map names 'persn'"),
    ({"amot.class_map": '{"person": 12}'}, "VisDrone ids 1..11 or null"),
    ({"amot.contract": "3"}, "amot.contract 3 is not one this amot reads"),
])
def test_contract2_bad_metadata_is_one_line_error(change: dict, needle: str) -> None:
    props = base_props((416, 416), ("person", "car"), "gfl", GFL_KEYS)
    for k, v in change.items():
        if v is None:
            props.pop(k)
        else:
            props[k] = v
    with pytest.raises(AmotError, match=needle) as err:
        ModelMeta.from_props(props, "m.onnx")
    assert str(err.value).startswith("m.onnx: bad amot metadata: ") and "\n" not in str(err.value)


@pytest.mark.parametrize("key, value, needle", [
    ("amot.input_size", "0x0", "amot.input_size must be positive, not 0x0"),
    ("amot.classes", '"car"', "amot.classes must be a JSON list of class names"),
    ("amot.classes", "[]", "amot.classes must be a JSON list of class names"),
    ("amot.input_std", "[0, 0, 0]", "amot.input_std values must be positive"),
    ("amot.hm_sigmoid", "yes", "amot.hm_sigmoid must be true or false, not 'yes'"),
    ("amot.stride", "0", "amot.stride must be a positive integer, not 0"),
])
def test_contract1_bad_values_are_one_line_errors(key: str, value: str, needle: str) -> None:
    props = ModelMeta(input_hw=(64, 96), classes=("pedestrian", "car")).to_props()
    props[key] = value
    with pytest.raises(AmotError, match=needle) as err:
        ModelMeta.from_props(props, "m.onnx")
    assert str(err.value).startswith("m.onnx: bad amot metadata: ") and "\n" not in str(err.value)


@pytest.mark.parametrize("key, value, needle", [
    ("amot.classes", '["pedestrian"]', "output 'hm' has 2 channels but the metadata says 1"),
    ("amot.classes", '["pedestrian", "car", "van"]', "output 'hm' has 2 channels but the metadata says 3"),
    ("amot.reid_dim", "128", "output 'id' has 8 channels but the metadata says 128"),
    ("amot.wh_format", "ltrb", "output 'wh' has 2 channels but the metadata says 4"),
])
def test_metadata_contradicting_the_outputs_fails_at_load(tmp_path: Path, key: str, value: str, needle: str) -> None:
    import onnx

    path = make_contract_model(tmp_path / "m.onnx")
    model = onnx.load(str(path))
    for prop in model.metadata_props:
        if prop.key == key:
            prop.value = value
    onnx.save(model, str(path))
    with pytest.raises(AmotError, match=needle):
        OnnxDetector(path, threads=1)


def test_symbolic_channels_are_checked_on_the_first_frame(tmp_path: Path) -> None:
    """A graph that leaves ``hm``'s channel count symbolic passes the load; the first decoded
    frame then compares the real count with ``amot.classes``."""
    import onnx

    from onnx import helper

    path = make_contract_model(tmp_path / "m.onnx")
    model = onnx.load(str(path))
    # hm = the pooled channels up to the input height (all 3 at run time), which shape
    # inference cannot resolve at load: H is symbolic
    model.graph.node.insert(0, helper.make_node("Shape", ["images"], ["in_shape"], start=2, end=3))
    for node in model.graph.node:
        if node.op_type == "Slice" and node.output[0] == "hm_logit":
            node.input[2] = "in_shape"
    for out in model.graph.output:
        if out.name == "hm":
            out.type.tensor_type.shape.dim[1].dim_param = "C"
    for prop in model.metadata_props:
        if prop.key == "amot.classes":
            prop.value = '["pedestrian"]'
    onnx.save(model, str(path))
    det = OnnxDetector(path, threads=1)
    frame = np.zeros((64, 96, 3), np.uint8)
    tensor, lb = det.preprocess(frame)
    assert [o.shape[1] for o in det.session.get_outputs() if o.name == "hm"] != [3]  # not known at load
    with pytest.raises(AmotError, match="output 'hm' has 3 channels but the metadata says 1"):
        det.decode(det.run(tensor), lb, frame.shape[:2])


def test_id_output_needs_a_stride(tmp_path: Path) -> None:
    props = base_props((32, 32), ("car",), "yolo", {})
    outs = {"output": np.zeros((1, 5, 4), np.float32), "id": np.zeros((1, 2, 4, 4), np.float32)}
    with pytest.raises(AmotError, match="'id' output but neither amot.id_stride nor amot.stride"):
        OnnxDetector(make_head_model(tmp_path / "m.onnx", outs, props, (32, 32)), threads=1)
    props["amot.stride"] = "8"
    assert OnnxDetector(make_head_model(tmp_path / "s.onnx", outs, props, (32, 32)),
                        threads=1).meta.appearance_stride == 8


def test_readme_documents_every_contract2_key() -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    keys = [k for cls, fam in ((GflParams, "gfl"), (YoloParams, "yolo")) for k, _, _ in params_doc(cls, fam)]
    for key in keys + ["amot.head", "amot.id_stride", "amot.class_map"]:
        assert f"`{key}`" in readme, key


def test_info_prints_head_family_and_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    props = base_props((48, 80), ("person", "car", "dog"), "gfl",
                       {"strides": "[16, 32]", "reg_max": "3", "layout": "split"}, {"amot.id_stride": "8"})
    outs = {"cls": np.zeros((1, 21, 3), np.float32), "reg": np.zeros((1, 21, 16), np.float32),
            "id": np.zeros((1, 3, 6, 10), np.float32)}
    path = make_head_model(tmp_path / "g.onnx", outs, props, (48, 80))
    assert run_amot(["info", path]) == 0
    out = capsys.readouterr().out
    for text in ("head:", "gfl", "amot.gfl.strides:", "[16, 32]", "amot.gfl.reg_max:", "amot.gfl.layout:",
                 "amot.gfl.nms_iou:", "0.6", "person (1), car (4)", "1 unmapped classes dropped",
                 "appearance map:", "id at stride 8"):
        assert text in out, text
    assert "hm_sigmoid" not in out
    assert run_amot(["info", path, "--json"]) == 0
    meta = json.loads(capsys.readouterr().out)["metadata"]
    assert meta["head"] == "gfl" and meta["head_keys"]["amot.gfl.reg_max"] == "3"
    assert meta["classes"][2] == {"name": "dog", "visdrone_id": None} and meta["id_stride"] == 8


def test_model_without_id_tracks_motion_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from amot_cli.io.mot_text import read_mot
    from amot_cli.synth.writer import write_sequences

    write_sequences(tmp_path / "seqs", 2, 6, seed=3, preset="uav", size=(320, 192))
    rows = np.zeros((2, 6), np.float32)      # cx cy w h, person, car; input px at ratio 0.5
    rows[0] = (40, 30, 20, 10, 0.0, 0.9)     # car -> image (60, 50, 100, 70)
    rows[1] = (100, 60, 8, 16, 0.8, 0.0)     # person -> image (192, 104, 208, 136)
    props = base_props((96, 160), ("person", "car"), "yolo", {"layout": "channels_last"})
    model = make_head_model(tmp_path / "noid.onnx", {"output0": rows[None]}, props, (96, 160))
    out = tmp_path / "out"
    assert run_amot(["track", tmp_path / "seqs", "--model", model, "-o", out, "--no-save-video", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("carries no appearance map") == 1 and "motion-only" in err
    cfg = json.loads((out / "summary.json").read_text())["tracker_config"]
    assert cfg["appearance"] is False and cfg["amc"] is False and cfg["mtc"] is False
    for txt in sorted(out.glob("*.txt")):
        res = read_mot(txt)
        assert len(res) == 2 * 6 and len(np.unique(res.ids)) == 2      # two tracks, every frame
        for i, box, cls in ((0, [60, 50, 40, 20], 4), (1, [192, 104, 16, 32], 1)):
            sel = res.classes == cls
            assert len(np.unique(res.ids[sel])) == 1
            np.testing.assert_allclose(res.boxes_xywh[sel], [box] * 6, atol=0.01)
    one = tmp_path / "one"
    assert run_amot(["track", tmp_path / "seqs", "--model", model, "-o", one, "--no-save-video", "--quiet",
                     "--classes", "pedestrian"]) == 0
    assert all(set(read_mot(t).classes.tolist()) == {1} for t in one.glob("*.txt"))


def test_motion_only_config_switch() -> None:
    from amot_cli.tracking.config import TrackerConfig

    cfg = TrackerConfig().motion_only()
    assert (cfg.appearance, cfg.amc, cfg.mtc) == (False, False, False)
    assert TrackerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(AmotError, match="appearance=false needs amc=false and mtc=false"):
        TrackerConfig.from_dict({"appearance": False})


def test_contract2_centernet_drops_unmapped_classes_and_may_lack_id() -> None:
    from amot_cli.detect.heads import centernet
    from amot_cli.detect.preprocess import Letterbox

    meta = ModelMeta(input_hw=(32, 64), classes=("dog", "car"), contract=2, reid_dim=0)
    hm = np.zeros((1, 2, 8, 16), np.float32)
    hm[0, 0, 2, 2], hm[0, 1, 5, 10] = 0.95, 0.9          # dog (no VisDrone id), car
    out = {"hm": hm, "wh": np.ones((1, 2, 8, 16), np.float32), "reg": np.zeros((1, 2, 8, 16), np.float32)}
    dets, frame = centernet.decode(out, meta, Letterbox(1.0, 0.0, 0.0), (32, 64))
    # car: centre (10, 5) cells, half size 0.5 cell -> (9.5, 4.5, 10.5, 5.5) x 4 px
    np.testing.assert_allclose(dets.boxes_xyxy, [[38, 18, 42, 22]], atol=1e-5)
    assert dets.classes.tolist() == [4] and dets.embeddings.shape == (1, 0) and frame is None
