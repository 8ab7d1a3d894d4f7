"""scripts/salient_finetune.py: its PyTorch interpreter of the salient network's ONNX graph
against onnxruntime, the trained weights written back into the same graph (read by
onnxruntime and by godeform's own interpreter alike), and a run that resumes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from PIL import Image

from godeform import _native
from scripts_under_test import load

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"
SMALL = ROOT / "assets" / "salient" / "u2netp.onnx"
PHOTO = ROOT / "assets" / "photos" / "coffee.png"
finetune = load("salient_finetune")


def small():
    assert SMALL.exists(), f"{SMALL} is missing: scripts/setup.sh fetches it"
    return onnx.load(str(SMALL))


def onnxruntime_outputs(model_or_path, x):
    source = model_or_path if isinstance(model_or_path, (str, Path)) else model_or_path.SerializeToString()
    sess = ort.InferenceSession(str(source) if isinstance(source, Path) else source)
    return sess.run(None, {sess.get_inputs()[0].name: x})


def test_the_interpreter_matches_onnxruntime_on_every_output():
    model = small()
    net = finetune.OnnxNet(model)
    x = finetune.preprocess(Image.open(PHOTO))[None]
    ref = onnxruntime_outputs(SMALL, x)
    with torch.no_grad():
        ours = net(torch.from_numpy(x))
    assert len(ours) == len(ref) == 7
    for o, r in zip(ours, ref):
        assert o.shape == r.shape and np.abs(o.numpy() - r).max() < 1e-4, np.abs(o.numpy() - r).max()
    # rembg's preprocessing, written independently in test_salient.py's rembg_input.
    photo = Image.open(PHOTO).convert("RGB").resize((320, 320), Image.LANCZOS)
    a = np.asarray(photo) / np.max(np.asarray(photo))
    expected = np.stack([(a[:, :, c] - finetune.MEAN[c]) / finetune.STD[c] for c in range(3)])
    assert np.abs(x[0] - expected).max() < 1e-5


def test_changed_weights_go_back_into_the_same_graph():
    model = small()
    net = finetune.OnnxNet(model)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(torch.from_numpy(1 + 0.05 * rng.standard_normal(p.shape).astype(np.float32)))
    out = net.to_onnx(model)
    assert [n.op_type for n in out.graph.node] == [n.op_type for n in model.graph.node]
    x = rng.standard_normal((1, 3, 320, 320)).astype(np.float32)
    with torch.no_grad():
        ours = net(torch.from_numpy(x))[0].numpy()
    ref = onnxruntime_outputs(out, x)[0]
    old = onnxruntime_outputs(SMALL, x)[0]
    assert np.abs(ours - ref).max() < 1e-4, np.abs(ours - ref).max()
    assert np.abs(ref - old).max() > 1e-2, "the perturbation changed the network"


def test_a_run_trains_resumes_and_exports_a_file_godeform_reads(tmp_path):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    data, run = tmp_path / "data", tmp_path / "run"
    gen = subprocess.run([str(BINARY), "dataset", "generate", str(data), "--shapes-per-category", "2",
                          "--templates", "1", "--resolution", "64", "--views", "1", "--points", "128",
                          "--seed", "5", "--appearance", "random", "-q"], capture_output=True, text=True)
    assert gen.returncode == 0, gen.stderr
    keep = tmp_path / "keep"
    keep.mkdir()
    Image.open(PHOTO).resize((160, 120)).save(keep / "photo.png")
    script = [sys.executable, str(ROOT / "scripts" / "salient_finetune.py")]
    common = ["--weights", str(SMALL), "--batch", "1", "--every", "1", "--lr", "1e-3", "--keep", str(keep)]
    first = subprocess.run(script + [str(data), str(run), "--steps", "1", *common], capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    second = subprocess.run(script + [str(data), str(run), "--steps", "2", *common], capture_output=True, text=True)
    assert second.returncode == 0 and "resumed at step 1" in second.stderr, second.stderr
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [line["step"] for line in log] == [1, 2] and all(np.isfinite(line["loss"]) for line in log)
    out = tmp_path / "tuned.onnx"
    exported = subprocess.run(script + ["--weights", str(SMALL), "--export", str(run), str(out)],
                              capture_output=True, text=True)
    assert exported.returncode == 0, exported.stderr
    x = finetune.preprocess(Image.open(PHOTO))
    ref = onnxruntime_outputs(out, x[None])[0][0, 0]
    ours = _native.SalientNet(str(out), "cpu").run(np.ascontiguousarray(x.transpose(1, 2, 0)))
    assert np.abs(ours - ref).max() < 1e-4, np.abs(ours - ref).max()
    assert np.abs(ref - onnxruntime_outputs(SMALL, x[None])[0][0, 0]).max() > 1e-3, "two steps moved it"


def test_photo_crops_keep_a_quarter_to_all_of_the_photo():
    rng = np.random.default_rng(1)
    image = Image.fromarray(np.tile(np.arange(200, dtype=np.uint8)[None, :, None], (100, 1, 3)))
    x = finetune.crops([image], rng, 20)
    assert x.shape == (20, 3, 320, 320) and torch.isfinite(x).all()
    # A crop of a horizontal ramp spans a quarter of it at least: its red channel's range
    # (normalised, 0..1 before ImageNet's scaling) is at least a quarter of the ramp's.
    spans = (x[:, 0].amax(dim=(1, 2)) - x[:, 0].amin(dim=(1, 2))) * finetune.STD[0]
    assert (spans > 0.2).all(), spans


def test_a_view_linked_outside_the_dataset_is_refused(tmp_path):
    data = tmp_path / "data"
    view = data / "shapes" / "mug" / "mug_0000" / "views" / "00"
    view.mkdir(parents=True)
    (data / "manifest.json").write_text(json.dumps({"shapes": [{"role": "train", "category": "mug", "id": "mug_0000"}]}))
    Image.new("RGB", (8, 8)).save(view / "rgb.png")
    Image.new("L", (8, 8)).save(tmp_path / "elsewhere.png")
    (view / "mask.png").symlink_to(tmp_path / "elsewhere.png")
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "salient_finetune.py"), str(data),
                          str(tmp_path / "run"), "--weights", str(SMALL)], capture_output=True, text=True)
    assert out.returncode != 0 and "leads outside the dataset" in out.stderr, out.stderr
    (view / "mask.png").unlink()
    Image.new("L", (8, 8)).save(view / "mask.png")
    assert finetune.training_views(data) == [view]


def test_a_dataset_without_training_views_is_refused(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"shapes": []}))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "salient_finetune.py"), str(tmp_path),
                          str(tmp_path / "run"), "--weights", str(SMALL)], capture_output=True, text=True)
    assert out.returncode != 0 and "no training views" in out.stderr, out.stderr
    (tmp_path / "empty").mkdir()
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "salient_finetune.py"), str(tmp_path),
                          str(tmp_path / "run"), "--weights", str(SMALL), "--keep", str(tmp_path / "empty")],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "no photos" in out.stderr, out.stderr
