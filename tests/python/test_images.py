"""`godeform.read_image` (the reader behind `godeform deform --image`) against Pillow's
decoding of the same files: every PNG colour type and depth exactly, lossless WebP, TIFF
and BMP exactly, JPEG (colour, grey, CMYK) within the differences of two conforming
decoders, EXIF orientation as Pillow applies it, and clear errors for what it cannot
read."""

import numpy as np
import pytest
from PIL import Image

import godeform


def smooth_image(rng, h, w):
    """A photo-like image: smooth colour gradients plus mild noise."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    base = np.stack([np.sin(3 * x + c) * np.cos(2 * y - c) for c in (0.0, 1.0, 2.0)], axis=-1)
    noisy = 127.5 + 100 * base + rng.normal(0, 6, (h, w, 3))
    return np.clip(noisy, 0, 255).astype(np.uint8)


def test_png_of_every_colour_type_reads_as_pillow_decodes_it(rng, tmp_path):
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    grey = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    cases = {
        "rgb": Image.fromarray(rgb),
        "rgba": Image.fromarray(np.dstack([rgb, alpha])),
        "grey": Image.fromarray(grey),
        "grey_alpha": Image.fromarray(np.dstack([grey, alpha]), mode="LA"),
        "palette": Image.fromarray(rgb).quantize(colors=50),
        "bilevel": Image.fromarray(grey).convert("1"),
    }
    for name, image in cases.items():
        path = tmp_path / f"{name}.png"
        image.save(path)
        with Image.open(path) as stored:
            want = np.asarray(stored.convert("RGB"))
        got = godeform.read_image(path)
        assert got.dtype == np.uint8 and got.shape == (37, 53, 3), name
        np.testing.assert_array_equal(got, want, err_msg=name)


def test_sixteen_bit_png_reads_as_its_high_byte(rng, tmp_path):
    deep = rng.integers(0, 65536, (21, 30), dtype=np.uint16)
    Image.fromarray(deep).save(tmp_path / "deep.png")
    with Image.open(tmp_path / "deep.png") as stored:
        assert stored.mode.startswith("I"), stored.mode
        values = np.asarray(stored).astype(np.uint16)
    np.testing.assert_array_equal(values, deep)
    want = np.repeat((deep >> 8).astype(np.uint8)[..., None], 3, axis=-1)
    np.testing.assert_array_equal(godeform.read_image(tmp_path / "deep.png"), want)


@pytest.mark.parametrize("progressive", [False, True])
@pytest.mark.parametrize("subsampling", [0, 2])
def test_jpeg_reads_within_decoder_differences_of_pillow(rng, tmp_path, progressive, subsampling):
    # Two conforming decoders may differ in rounding of the inverse DCT and in chroma
    # upsampling; on a smooth image that is a level or two, almost never more.
    image = smooth_image(rng, 96, 128)
    path = tmp_path / "photo.jpg"
    Image.fromarray(image).save(path, quality=90, progressive=progressive, subsampling=subsampling)
    with Image.open(path) as stored:
        want = np.asarray(stored.convert("RGB")).astype(int)
    got = godeform.read_image(path).astype(int)
    assert got.shape == want.shape == (96, 128, 3)
    diff = np.abs(got - want)
    assert diff.mean() < 1.0, diff.mean()
    assert np.quantile(diff, 0.999) <= 4, np.quantile(diff, 0.999)
    # And it is the image that was saved, not some other picture.
    assert np.abs(got - image.astype(int)).mean() < 6


def test_grey_jpeg_reads_as_grey_rgb(rng, tmp_path):
    grey = smooth_image(rng, 40, 60)[..., 0]
    Image.fromarray(grey).save(tmp_path / "grey.jpg", quality=95)
    with Image.open(tmp_path / "grey.jpg") as stored:
        assert stored.mode == "L"
        want = np.asarray(stored).astype(int)
    got = godeform.read_image(tmp_path / "grey.jpg").astype(int)
    assert (got[..., 0] == got[..., 1]).all() and (got[..., 1] == got[..., 2]).all()
    assert np.abs(got[..., 0] - want).max() <= 2


def test_unreadable_images_are_named_and_explained(rng, tmp_path):
    (tmp_path / "notes.png").write_text("not an image")
    with pytest.raises(ValueError, match=r"notes\.png.*not a PNG, JPEG, WebP, TIFF or BMP"):
        godeform.read_image(tmp_path / "notes.png")
    good = tmp_path / "good.jpg"
    Image.fromarray(smooth_image(rng, 32, 32)).save(good)
    (tmp_path / "cut.jpg").write_bytes(good.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"cut\.jpg.*JPEG"):
        godeform.read_image(tmp_path / "cut.jpg")
    (tmp_path / "cut.webp").write_bytes(b"RIFF\x10\x00\x00\x00WEBPVP8L\x00")
    with pytest.raises(ValueError, match=r"cut\.webp.*WebP"):
        godeform.read_image(tmp_path / "cut.webp")
    with pytest.raises((ValueError, OSError), match="missing"):
        godeform.read_image(tmp_path / "missing.png")


# (Pillow writes BMP without alpha.)
@pytest.mark.parametrize("fmt, alpha", [("webp", False), ("webp", True), ("tiff", False), ("tiff", True), ("bmp", False)])
def test_lossless_webp_tiff_and_bmp_read_as_pillow_decodes_them(rng, tmp_path, fmt, alpha):
    rgb = rng.integers(0, 256, (29, 41, 3), dtype=np.uint8)
    image = Image.fromarray(np.dstack([rgb, rng.integers(0, 256, (29, 41), dtype=np.uint8)]) if alpha else rgb)
    path = tmp_path / f"x.{fmt}"
    image.save(path, **({"lossless": True, "exact": True} if fmt == "webp" else {}))
    with Image.open(path) as stored:
        want = np.asarray(stored.convert("RGB"))
        assert stored.mode == ("RGBA" if alpha else "RGB"), stored.mode
    np.testing.assert_array_equal(godeform.read_image(path), want)
    np.testing.assert_array_equal(want, rgb)
    if alpha:
        # A cut-out's alpha is its mask, in these formats as in PNG.
        path_png = tmp_path / "x.png"
        image.save(path_png)
        np.testing.assert_array_equal(godeform.read_mask(path), godeform.read_mask(path_png))


def test_cmyk_jpeg_reads_as_pillow_converts_it(rng, tmp_path):
    image = smooth_image(rng, 48, 64)
    path = tmp_path / "print.jpg"
    Image.fromarray(image).convert("CMYK").save(path, quality=95)
    with Image.open(path) as stored:
        assert stored.mode == "CMYK"
        want = np.asarray(stored.convert("RGB")).astype(int)
    got = godeform.read_image(path).astype(int)
    assert got.shape == want.shape == (48, 64, 3)
    diff = np.abs(got - want)
    assert diff.mean() < 1.5 and np.quantile(diff, 0.999) <= 6, (diff.mean(), np.quantile(diff, 0.999))


@pytest.mark.parametrize("orientation", range(1, 9))
def test_jpeg_is_turned_upright_by_its_exif_orientation_as_pillow_does(rng, tmp_path, orientation):
    from PIL import ImageOps

    stored = smooth_image(rng, 48, 80)
    stored[:6, :10] = [250, 20, 20]  # a corner marker, so every turn and mirror differs
    exif = Image.Exif()
    exif[0x0112] = orientation
    path = tmp_path / "phone.jpg"
    Image.fromarray(stored).save(path, quality=95, exif=exif.tobytes())
    with Image.open(path) as image:
        assert image.getexif()[0x0112] == orientation
        want = np.asarray(ImageOps.exif_transpose(image).convert("RGB")).astype(int)
    got = godeform.read_image(path).astype(int)
    assert got.shape == want.shape == ((48, 80, 3) if orientation < 5 else (80, 48, 3))
    assert np.abs(got - want).mean() < 1.0
    # The same orientation on a lossless WebP, exactly.
    webp = tmp_path / "phone.webp"
    Image.fromarray(stored).save(webp, lossless=True, exif=exif.tobytes())
    with Image.open(webp) as image:
        assert image.getexif()[0x0112] == orientation
        want = np.asarray(ImageOps.exif_transpose(image).convert("RGB"))
    np.testing.assert_array_equal(godeform.read_image(webp), want)


def test_a_decompression_bomb_is_a_value_error_not_an_abort(tmp_path):
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(b"\0" * 10)) + chunk(b"IEND", b""))
    with pytest.raises(ValueError, match=r"bomb.png.*declares 100000 x 100000 pixels"):
        godeform.read_image(str(bomb))
