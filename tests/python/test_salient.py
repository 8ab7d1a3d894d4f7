"""The salient-object network behind ``godeform deform --mask auto`` (U-2-Net run by the
project's own interpreter of its ONNX file) against onnxruntime, and the masks it gives
against rembg's steps (Pillow + onnxruntime) and against the stored masks of renders;
the CLI's ``--mask auto``, ``--box`` and ``--mask-out``."""

import json
import subprocess
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
from PIL import Image

import godeform
from godeform import _native

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"
SMALL = ROOT / "assets" / "salient" / "u2netp.onnx"
TUNED = ROOT / "assets" / "salient" / "u2netp-godeform.onnx"
LARGE = ROOT / "assets" / "salient" / "u2net.onnx"
PHOTO = ROOT / "assets" / "photos" / "coffee.png"
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def weights(path=SMALL):
    assert path.exists(), f"{path} is missing: scripts/setup.sh fetches it"
    return path


def session(path):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), options)


def rembg_input(image):
    """rembg's ``BaseSession.normalize``: (320, 320, 3) float32."""
    im = image.convert("RGB").resize((320, 320), Image.LANCZOS)
    a = np.array(im) / np.max(np.array(im))
    return np.stack([(a[:, :, c] - MEAN[c]) / STD[c] for c in range(3)], axis=-1).astype(np.float32)


def rembg_soft_mask(sess, image):
    """rembg's ``SimpleSession.predict``: the (H, W) uint8 soft mask."""
    x = rembg_input(image).transpose(2, 0, 1)[None]
    pred = sess.run(None, {sess.get_inputs()[0].name: x})[0][:, 0]
    pred = np.squeeze((pred - pred.min()) / (pred.max() - pred.min()))
    return np.array(Image.fromarray((pred * 255).astype("uint8"), mode="L").resize(image.size, Image.LANCZOS))


def run(*args):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    return subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)


@pytest.mark.parametrize("path", [SMALL, TUNED, LARGE], ids=["u2netp", "u2netp-godeform", "u2net"])
def test_the_network_matches_onnxruntime_on_a_photo_and_on_noise(path):
    if path == LARGE and not LARGE.exists():
        pytest.skip("the large network is fetched only by scripts/setup.sh --large-mask")
    net = _native.SalientNet(str(weights(path)), "cpu")
    sess = session(path)
    rng = np.random.default_rng(0)
    photo = rembg_input(Image.open(PHOTO))
    for x in (photo, rng.standard_normal((320, 320, 3)).astype(np.float32)):
        ours = net.run(x)
        ref = sess.run(None, {sess.get_inputs()[0].name: x.transpose(2, 0, 1)[None]})[0][0, 0]
        # The outputs are probabilities; float32 sums in another order differ by ~1e-5.
        assert np.abs(ours - ref).max() < 1e-4, np.abs(ours - ref).max()
    assert ref.max() >= 0 and np.ptp(net.run(photo)) > 0.5, "the photo shows an object"


def test_soft_masks_match_rembg_within_one_level(tmp_path):
    net = _native.SalientNet(str(weights()), "cpu")
    sess = session(SMALL)
    render = np.array(Image.open(ROOT / "assets" / "examples" / "chair" / "rgb.png").convert("RGB"))
    rng = np.random.default_rng(1)
    # A photo, a render, and a render pasted off-centre into noise at an odd size.
    noisy = rng.integers(0, 256, (211, 157, 3), dtype=np.uint8)
    noisy[40:40 + render.shape[0] // 2, 20:20 + render.shape[1] // 2] = render[::2, ::2][: 211 - 40, : 157 - 20]
    for image in (np.array(Image.open(PHOTO).convert("RGB")), render, noisy):
        ours = net.soft_mask(image)
        ref = rembg_soft_mask(sess, Image.fromarray(image))
        d = np.abs(ours.astype(int) - ref.astype(int))
        assert ours.shape == image.shape[:2] and d.max() <= 1 and (d == 0).mean() > 0.99, (d.max(), (d == 0).mean())


def test_automatic_masks_of_random_renders_overlap_their_stored_masks(tmp_path):
    data = tmp_path / "data"
    out = run("dataset", "generate", data, "--shapes-per-category", "2", "--templates", "1", "--resolution", "128",
              "--views", "1", "--points", "256", "--seed", "11", "--appearance", "random", "-q")
    assert out.returncode == 0, out.stderr
    model = godeform.Model(device="cpu")
    ious = []
    targets = [e for e in json.loads((data / "manifest.json").read_text())["shapes"] if e["role"] == "test"]
    for entry in targets[::2]:
        view = data / "shapes" / entry["category"] / entry["id"] / "views" / "00"
        stored = _native.read_mask(str(view / "mask.png"))
        auto = model.find_mask(view / "rgb.png")
        ious.append((auto & stored).sum() / (auto | stored).sum())
    # docs/RESULTS.md "Automatic masks": over the 227 targets of the seed-200 test set the
    # default (fine-tuned) network's mean IoU is 0.87 on seen categories and 0.92 on
    # unseen ones, the median 0.96 / 0.97 (the original's: 0.83 / 0.89, 0.93 / 0.95).
    assert len(ious) >= 10 and np.mean(ious) > 0.75 and np.median(ious) > 0.85, ious


def composed(tmp_path):
    """Two renders side by side on white (a mug left, a chair right) and the chair's box."""
    left = np.array(Image.open(ROOT / "assets" / "examples" / "mug" / "rgb.png").convert("RGB"))
    right = np.array(Image.open(ROOT / "assets" / "examples" / "chair" / "rgb.png").convert("RGB"))
    h, w = left.shape[:2]
    both = np.concatenate([left, right[:h, :w]], axis=1)
    Image.fromarray(both).save(tmp_path / "both.png")
    return tmp_path / "both.png", (w, 0, 2 * w, h), right[:h, :w]


def test_a_box_picks_the_right_one_of_two_objects(tmp_path):
    image, box, right = composed(tmp_path)
    common = ["deform", "--template", ROOT / "assets" / "templates" / "chair" / "chair_0000", "--device", "cpu"]
    out = run(*common, "--image", image, "--box", ",".join(map(str, box)), "--mask-out", tmp_path / "mask.png",
              "--out", tmp_path / "chair.ply", "--render", tmp_path / "panel.png")
    assert out.returncode == 0, out.stderr
    mask = _native.read_mask(str(tmp_path / "mask.png"))
    w = box[0]
    assert mask[:, :w].sum() == 0 and mask[:, w:].sum() > 0
    # The chair's own pixels: unlike the render's background colour.
    background = np.median(np.concatenate([right[0], right[-1]]), axis=0)
    chair = np.abs(right.astype(int) - background).max(axis=-1) > 24
    iou = (mask[:, w:] & chair).sum() / (mask[:, w:] | chair).sum()
    assert iou > 0.7, iou
    assert (tmp_path / "panel.png").exists()
    # Without the box the image is a render (one background colour), seen as it is: no
    # automatic mask, and the mask written is its pixels unlike the border.
    out = run(*common, "--image", image, "--mask-out", tmp_path / "plain.png", "--out", tmp_path / "plain.ply")
    assert out.returncode == 0 and "finding the object's mask" not in out.stderr, out.stderr
    plain = _native.read_mask(str(tmp_path / "plain.png"))
    assert plain[:, :w].sum() > 0 and plain[:, w:].sum() > 0


def test_bad_boxes_and_missing_weights_are_refused_by_name(tmp_path):
    image, _, _ = composed(tmp_path)
    width, height = Image.open(image).size
    common = ["deform", "--template", ROOT / "assets" / "templates" / "chair" / "chair_0000", "--device", "cpu", "--image", image,
              "--out", tmp_path / "x.ply"]
    for box, want in ((f"0,0,{width + 1},{height}", "reaches outside the"), ("5,5,5,9", "empty or inverted"),
                      ("9,0,5,9", "empty or inverted"), ("1,2,3", "x0,y0,x1,y1"), ("1,2,3,x", "x0,y0,x1,y1")):
        out = run(*common, "--box", box)
        assert out.returncode != 0 and "box" in out.stderr and want in out.stderr, (box, out.stderr)
    out = run(*common, "--mask", "auto", "--mask-model", tmp_path / "none.onnx")
    assert out.returncode != 0 and "none.onnx" in out.stderr and "scripts/setup.sh" in out.stderr, out.stderr
    (tmp_path / "bad.onnx").write_bytes(b"\x08\x07garbage that is not protobuf \xff\xff")
    out = run(*common, "--mask", "auto", "--mask-model", tmp_path / "bad.onnx")
    assert out.returncode != 0 and "bad.onnx" in out.stderr and "not an ONNX model" in out.stderr, out.stderr
    with pytest.raises(FileNotFoundError, match="scripts/setup.sh"):
        _native.SalientNet(str(tmp_path / "none.onnx"), "cpu")


def test_the_python_model_finds_masks_as_the_cli_does(tmp_path):
    image = np.array(Image.open(PHOTO).convert("RGB"))
    model = godeform.Model(device="cpu")
    mask = model.find_mask(image)
    out = run("deform", "--template", ROOT / "assets" / "templates" / "mug" / "mug_0000", "--device", "cpu",
              "--image", PHOTO, "--mask-out", tmp_path / "mask.png", "--out", tmp_path / "mug.ply")
    assert out.returncode == 0 and "finding the object's mask" in out.stderr, out.stderr
    assert np.array_equal(_native.read_mask(str(tmp_path / "mask.png")), mask)
    prepared = model.prepare(ROOT / "assets" / "templates" / "mug" / "mug_0000")
    auto = model.deform(prepared, [image], masks="auto")[0].points
    given = model.deform(prepared, [image], masks=[mask])[0].points
    assert np.array_equal(auto, given)
    assert np.allclose(godeform.read_mesh(str(tmp_path / "mug.ply"))["vertices"], auto, atol=1e-5)
    # A flat image holds no object: refused, not deformed into garbage. (rembg's min-max
    # scaling alone would stretch the fine-tuned network's response of 0.003 on the light
    # one into a mask of a fifth of the image.)
    for level in (60, 128, 200):
        flat = np.full((64, 64, 3), level, np.uint8) + np.random.default_rng(0).integers(0, 2, (64, 64, 3), dtype=np.uint8)
        with pytest.raises(ValueError, match="no object was found"):
            model.find_mask(flat)
