"""``godeform.Model``: the network called in this process (no subprocess) gives exactly
the points ``godeform deform`` writes, for every kind of template and image input, and
bad input raises errors that name the argument or file."""

from pathlib import Path

import numpy as np
import pytest

import godeform

from test_deform_cli import png, run

ROOT = Path(__file__).resolve().parents[2]
CHAIR = ROOT / "assets" / "templates" / "chair" / "chair_0000"
IMAGE = ROOT / "assets" / "examples" / "chair" / "rgb.png"
TABLE = ROOT / "assets" / "examples" / "table" / "rgb.png"


@pytest.fixture(scope="module")
def model():
    return godeform.Model(device="cpu")


def cli_points(tmp_path, *args):
    out = tmp_path / "cli.ply"
    r = run("deform", "--device", "cpu", *args, "--out", out)
    assert r.returncode == 0, r.stderr
    return godeform.read_mesh(str(out))["vertices"]


def test_the_embedded_model_deforms_like_the_cli(model, tmp_path):
    assert model.trained_steps > 0 and model.num_points == 1024 and model.device.startswith("CPU")
    prepared = model.prepare(CHAIR)
    # Paths and arrays of the same pixels give the same result; one batch of two equals
    # two calls of one (the batch does not mix images).
    by_path = model.deform(prepared, [IMAGE, TABLE])
    by_array = model.deform(prepared, [godeform.read_image(str(IMAGE))])
    assert len(by_path) == 2
    np.testing.assert_array_equal(by_path[0].points, by_array[0].points)
    alone = model.deform(prepared, [TABLE])[0]
    np.testing.assert_allclose(by_path[1].points, alone.points, atol=1e-6)
    d = by_path[0]
    assert d.points.shape == (1024, 3) and d.points.dtype == np.float32
    np.testing.assert_array_equal(d.correspondence, np.arange(1024))
    np.testing.assert_array_equal(d.points, cli_points(tmp_path, "--template", CHAIR, "--image", IMAGE))
    assert not np.allclose(d.points, prepared.points), "the network moved nothing"
    # Two Euler steps are what --steps 2 gives.
    two = model.deform(prepared, [IMAGE], steps=2)[0]
    np.testing.assert_array_equal(two.points, cli_points(tmp_path, "--template", CHAIR, "--image", IMAGE, "--steps", 2))


def test_point_templates_and_prepared_caches_match_the_cli(model, tmp_path):
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-0.3, 0.3, size=(1500, 3)).astype(np.float32)  # in the canonical frame (diagonal about 1)
    path = tmp_path / "cloud.ply"
    godeform.write_ply(str(path), cloud)
    from_array = model.deform(model.prepare(cloud), [IMAGE])[0]
    from_file = model.deform(model.prepare(path), [IMAGE])[0]
    np.testing.assert_array_equal(from_array.points, from_file.points)
    np.testing.assert_array_equal(from_file.points, cli_points(tmp_path, "--template", path, "--image", IMAGE))
    # 1024 of the 1500 points are kept; the correspondence names them, as the CLI's template_index does.
    kept = from_file.correspondence
    assert len(set(kept.tolist())) == 1024 and kept.max() >= 1024
    np.testing.assert_array_equal(cloud[kept], model.prepare(path).points)
    np.testing.assert_array_equal(kept, godeform.read_mesh(str(tmp_path / "cli.ply"))["properties"]["template_index"])
    cache = tmp_path / "chair.template.safetensors"
    assert run("template", "prepare", CHAIR, "--out", cache, "--device", "cpu").returncode == 0
    np.testing.assert_array_equal(
        model.deform(model.prepare(cache), [IMAGE])[0].points,
        model.deform(model.prepare(CHAIR), [IMAGE])[0].points,
    )


def test_masked_photos_deform_like_the_cli_with_mask(model, tmp_path):
    rng = np.random.default_rng(1)
    photo = rng.integers(0, 255, size=(90, 120, 3), dtype=np.uint8)
    photo[12:44, 40:72] = 200
    mask = np.zeros((90, 120), np.uint8)
    mask[12:44, 40:72] = 255
    png(tmp_path / "photo.png", photo)
    png(tmp_path / "mask.png", mask)
    prepared = model.prepare(CHAIR)
    by_path = model.deform(prepared, [tmp_path / "photo.png"], masks=[tmp_path / "mask.png"], mask_fill=0.5)[0]
    by_array = model.deform(prepared, [photo], masks=[mask > 127], mask_fill=0.5)[0]
    np.testing.assert_array_equal(by_path.points, by_array.points)
    cli = cli_points(tmp_path, "--template", CHAIR, "--image", tmp_path / "photo.png",
                     "--mask", tmp_path / "mask.png", "--mask-fill", 0.5)
    np.testing.assert_array_equal(by_path.points, cli)
    # The clutter outside the mask does not reach the network.
    photo[0:10] = 0
    np.testing.assert_array_equal(model.deform(prepared, [photo], masks=[mask > 127], mask_fill=0.5)[0].points, cli)


def test_bad_input_names_what_is_wrong(model, tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        godeform.Model(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a file")
    (tmp_path / "model.json").write_text("{}")
    with pytest.raises(ValueError, match="junk.safetensors: not a safetensors file"):
        godeform.Model(tmp_path / "junk.safetensors")
    with pytest.raises(ValueError, match="expected auto, cpu or gpu"):
        godeform.Model(device="tpu")
    prepared = model.prepare(CHAIR)
    with pytest.raises(FileNotFoundError, match="nowhere.png"):
        model.deform(prepared, [tmp_path / "nowhere.png"])
    with pytest.raises(TypeError, match=r"images\[0\] must have dtype uint8"):
        model.deform(prepared, [np.zeros((8, 8, 3), np.float32)])
    with pytest.raises(ValueError, match=r"images\[0\]: an empty image"):
        model.deform(prepared, [np.zeros((0, 8, 3), np.uint8)])
    with pytest.raises(TypeError, match="a list of images"):
        model.deform(prepared, IMAGE)
    with pytest.raises(ValueError, match="1 masks for 2 images"):
        model.deform(prepared, [IMAGE, IMAGE], masks=[np.ones((4, 4), bool)])
    with pytest.raises(ValueError, match=r"images\[0\]: masked image: the mask is 4 x 4 pixels"):
        model.deform(prepared, [IMAGE], masks=[np.ones((4, 4), bool)])
    with pytest.raises(ValueError, match="mask fill must be in"):
        model.deform(prepared, [IMAGE], masks=[np.ones((128, 128), bool)], mask_fill=1.5)
    with pytest.raises(ValueError, match="steps must be at least 1"):
        model.deform(prepared, [IMAGE], steps=0)
    with pytest.raises(ValueError, match="10 template points, the network needs 1024"):
        model.prepare(np.zeros((10, 3), np.float32))
    with pytest.raises(ValueError, match="3 colours for 2000 points"):
        model.prepare(np.zeros((2000, 3), np.float32), colors=np.zeros((3, 3), np.uint8))
    assert model.deform(prepared, []) == []


def test_image_arrays_are_held_to_the_pixel_limit_of_image_files(model, monkeypatch):
    # A (1, 1e8, 3) array would be 300 MB of pixels copied and resized: the limit image
    # files are held to applies, before any copy (lowered here to keep the test small).
    monkeypatch.setenv("GODEFORM_MAX_IMAGE_PIXELS", "1000")
    prepared = model.prepare(CHAIR)
    big = np.zeros((40, 40, 3), np.uint8)
    with pytest.raises(ValueError, match=r"images\[0\]: image array: declares 40 x 40 pixels, more than the limit of 1000"):
        model.deform(prepared, [big])
    with pytest.raises(ValueError, match=r"masks\[0\]: .*more than the limit"):
        model.deform(prepared, [np.zeros((20, 20, 3), np.uint8)], masks=[np.ones((40, 40), bool)])
    with pytest.raises(ValueError, match="image: .*more than the limit"):
        model.find_mask(big)
