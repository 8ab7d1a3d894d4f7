"""`godeform template prepare` and `godeform deform` end to end against the PyTorch
reference: the CLI's deformed points equal the PyTorch model's on the CLI's own
prepared template and the reference preprocessing of the image."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

import godeform
from godeform.model import PreparedTemplate, preprocess, save, tiny

from test_model import small_encoder
from test_parity import close, randomised

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"


def run(*args):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    out = subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)
    return out


def png(path, image):
    from PIL import Image

    Image.fromarray(image).save(path)


def test_prepare_and_deform_match_pytorch(tmp_path):
    config = small_encoder(tiny())
    model = randomised(config, 3)
    weights, cfg = tmp_path / "model.safetensors", tmp_path / "config.json"
    save(model, weights, cfg)
    # A point-only template: an ellipsoid of N points, rendered by splatting.
    rng = np.random.default_rng(0)
    p = rng.normal(size=(config.template.num_points, 3))
    points = (0.4 * p / np.linalg.norm(p, axis=1, keepdims=True) * [1.0, 0.6, 0.8]).astype(np.float32)
    template = tmp_path / "ellipsoid.ply"
    godeform.write_ply(str(template), points)
    images = []
    for i, (h, w) in enumerate([(64, 64), (80, 120)]):
        images.append(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        png(tmp_path / f"target{i}.png", images[-1])

    out = run("template", "prepare", template, "--weights", weights, "--config", cfg, "--device", "cpu", "--format", "json")
    assert out.returncode == 0, out.stderr
    assert "untrained" in out.stderr
    report = json.loads(out.stdout)
    cache = Path(report["out"])
    assert cache == tmp_path / "ellipsoid.ply.template.safetensors"
    assert report["views"] == config.template.num_views and min(report["visible_points"]) > 0

    # Noise images, seen as they are (--mask none): not photos of an object to find.
    out = run("deform", "--template", cache, "--image", tmp_path / "target0.png", "--image", tmp_path / "target1.png", "--mask", "none",
              "--weights", weights, "--config", cfg, "--device", "cpu", "--out", tmp_path / "out",
              "--render", tmp_path / "panels", "--mcap", tmp_path / "rec", "--profile", "--format", "json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert [Path(r["out"]).name for r in report["results"]] == ["target0.ply", "target1.ply"]
    assert (tmp_path / "panels" / "target1.png").exists() and (tmp_path / "rec" / "target0.mcap").exists()
    stages = {s["stage"]: s for s in report["profile"]}
    assert {"encode targets", "view-adaptive aggregation", "propagation", "backbone"} <= set(stages)
    assert all(s["seconds"] > 0 for s in stages.values()) and stages["encode targets"]["gflop"] > 0

    # The PyTorch model on the same prepared template and images.
    t = load_file(str(cache))
    prepared = PreparedTemplate(
        points=torch.from_numpy(t["points"])[None],
        world_from_camera=torch.from_numpy(t["world_from_camera"])[None],
        global_tokens=torch.from_numpy(t["global_tokens"])[None],
        visible_index=torch.from_numpy(t["visible_index"]).long()[None],
        visible_mask=torch.from_numpy(t["visible_mask"]).bool()[None],
        visible_features=torch.from_numpy(t["visible_features"])[None],
    )
    assert np.array_equal(t["points"], godeform.read_mesh(str(template))["vertices"])
    # The cache keeps the points' geometric features (step 6): PyTorch's, on its points.
    with torch.no_grad():
        geometry = model.geometry(prepared.points)[0].numpy()
    close("cached geometric features", t["geometry"], geometry, 1e-4)
    for i, image in enumerate(images):
        with torch.no_grad():
            tokens, g = model.encode(preprocess(image, config.encoder, config.preprocess))
            want = model(prepared, tokens, g)[0].numpy()
        got = godeform.read_mesh(str(tmp_path / "out" / f"target{i}.ply"))["vertices"]
        close(f"image {i}", got - points, want - points, 1e-3)
        assert report["results"][i]["primary_view"] == int(
            torch.argmax(torch.nn.functional.normalize(prepared.global_tokens[0], dim=-1) @ torch.nn.functional.normalize(g[0], dim=-1)))


def test_deform_errors_are_clear(tmp_path):
    out = run("deform", "--template", tmp_path / "missing.ply", "--image", tmp_path / "x.png", "--weights", tmp_path / "w.safetensors")
    assert out.returncode == 2
    assert "w.safetensors: cannot read" in out.stderr
    out = run("deform", "--template", tmp_path / "t.ply")
    assert out.returncode == 2 and "no target image" in out.stderr


def test_a_template_prepared_with_other_weights_is_refused(tmp_path):
    config = small_encoder(tiny())
    for name, seed in [("a", 0), ("b", 1)]:
        save(randomised(config, seed), tmp_path / f"{name}.safetensors", tmp_path / f"{name}.json")
    rng = np.random.default_rng(1)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    png(tmp_path / "x.png", rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    out = run("template", "prepare", tmp_path / "t.ply", "--weights", tmp_path / "a.safetensors", "--config", tmp_path / "a.json", "--device", "cpu")
    assert out.returncode == 0, out.stderr
    out = run("deform", "--template", tmp_path / "t.ply.template.safetensors", "--image", tmp_path / "x.png", "--mask", "none",
              "--weights", tmp_path / "b.safetensors", "--config", tmp_path / "b.json", "--device", "cpu", "--out", tmp_path / "o.ply")
    assert out.returncode == 2 and "prepared with other weights" in out.stderr, out.stderr


def test_a_hugging_face_encoder_replaces_the_networks_own(tmp_path):
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

    config = small_encoder(tiny())
    model = randomised(config, 2)
    save(model, tmp_path / "m.safetensors", tmp_path / "m.json")
    e = config.encoder
    hf = DINOv3ViTModel(DINOv3ViTConfig(
        hidden_size=e.hidden_size, num_hidden_layers=e.num_layers, num_attention_heads=e.num_heads,
        intermediate_size=e.intermediate_size, patch_size=e.patch_size, image_size=e.image_size,
        num_register_tokens=e.num_register_tokens, layer_norm_eps=e.layer_norm_eps, rope_theta=e.rope_theta))
    missing, unexpected = hf.load_state_dict(model.encoder.state_dict(), strict=False)
    assert not unexpected and set(missing) <= {"embeddings.mask_token"}
    hf.save_pretrained(tmp_path / "hf")
    rng = np.random.default_rng(2)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    png(tmp_path / "x.png", rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    common = ["--template", tmp_path / "t.ply", "--image", tmp_path / "x.png", "--mask", "none", "--weights", tmp_path / "m.safetensors",
              "--config", tmp_path / "m.json", "--device", "cpu"]
    own = run("deform", *common, "--out", tmp_path / "own.ply")
    assert own.returncode == 0, own.stderr
    hf_run = run("deform", *common, "--backbone", "dinov3", "--backbone-weights", tmp_path / "hf", "--out", tmp_path / "hf.ply")
    assert hf_run.returncode == 0, hf_run.stderr
    a = godeform.read_mesh(str(tmp_path / "own.ply"))["vertices"]
    b = godeform.read_mesh(str(tmp_path / "hf.ply"))["vertices"]
    assert np.array_equal(a, b)
    wrong = run("deform", *common, "--backbone", "dinov2", "--backbone-weights", tmp_path / "hf", "--out", tmp_path / "w.ply")
    assert wrong.returncode == 2 and "the network was built for dinov3" in wrong.stderr
    # The same encoder saved by transformers in shards (model.safetensors.index.json).
    hf.save_pretrained(tmp_path / "sharded", max_shard_size="40KB")
    shards = sorted(p.name for p in (tmp_path / "sharded").glob("model-*.safetensors"))
    assert len(shards) > 1 and not (tmp_path / "sharded" / "model.safetensors").exists()
    sharded = run("deform", *common, "--backbone-weights", tmp_path / "sharded", "--out", tmp_path / "sharded.ply")
    assert sharded.returncode == 0, sharded.stderr
    assert np.array_equal(a, godeform.read_mesh(str(tmp_path / "sharded.ply"))["vertices"])
    # An index that puts a key in the wrong shard, and one naming a file outside the folder.
    index_path = tmp_path / "sharded" / "model.safetensors.index.json"
    index = json.loads(index_path.read_text())
    key, shard = next(iter(index["weight_map"].items()))
    for bad, says in ((next(s for s in shards if s != shard), f"{key} is not in"), ("../x.safetensors", "weight_map")):
        index_path.write_text(json.dumps({**index, "weight_map": {**index["weight_map"], key: bad}}))
        out = run("deform", *common, "--backbone-weights", tmp_path / "sharded", "--out", tmp_path / "w.ply")
        assert out.returncode == 2 and says in out.stderr and "model.safetensors.index.json" in out.stderr, out.stderr
    # A folder with only the pickle is refused with the conversion to run.
    hf.save_pretrained(tmp_path / "pickle", safe_serialization=False)
    assert (tmp_path / "pickle" / "pytorch_model.bin").exists()
    out = run("deform", *common, "--backbone-weights", tmp_path / "pickle", "--out", tmp_path / "w.ply")
    assert out.returncode == 2 and "pytorch_model.bin" in out.stderr and "safe_serialization=True" in out.stderr, out.stderr
    # An encoder of another size: the message says to train a network on it.
    other = DINOv3ViTModel(DINOv3ViTConfig(
        hidden_size=2 * e.hidden_size, num_hidden_layers=e.num_layers, num_attention_heads=e.num_heads,
        intermediate_size=e.intermediate_size, patch_size=e.patch_size, image_size=e.image_size,
        num_register_tokens=e.num_register_tokens, layer_norm_eps=e.layer_norm_eps, rope_theta=e.rope_theta))
    other.save_pretrained(tmp_path / "other")
    out = run("deform", *common, "--backbone-weights", tmp_path / "other", "--out", tmp_path / "w.ply")
    assert out.returncode == 2 and "is not the network's" in out.stderr and "docs/TRAINING.md" in out.stderr, out.stderr


def test_trained_weights_are_not_called_untrained(tmp_path):
    config = small_encoder(tiny())
    save(randomised(config, 0), tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=7)
    godeform.write_ply(str(tmp_path / "t.ply"), np.random.default_rng(3).normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    # The config is found next to the weights under the trainer's name, model.json.
    out = run("template", "prepare", tmp_path / "t.ply", "--weights", tmp_path / "model.safetensors", "--device", "cpu")
    assert out.returncode == 0, out.stderr
    assert "untrained" not in out.stderr


def cdr_image(sec, width, height, pixels, encoding="rgb8"):
    """A ROS 2 sensor_msgs/msg/Image in little-endian CDR."""
    import struct

    def string(s):
        b = s.encode() + b"\0"
        return struct.pack("<I", len(b)) + b

    body = struct.pack("<iI", sec, 0) + string("camera")
    body += b"\0" * (-len(body) % 4) + struct.pack("<II", height, width) + string(encoding)
    body += b"\0"  # is_bigendian
    body += b"\0" * (-len(body) % 4) + struct.pack("<I", width * 3) + struct.pack("<I", len(pixels)) + pixels
    return b"\x00\x01\x00\x00" + body


def test_deform_on_a_robot_recording(tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    config = small_encoder(tiny())
    save(randomised(config, 4), tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=1)
    rng = np.random.default_rng(4)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
    with open(tmp_path / "log.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("sensor_msgs/msg/Image", "ros2msg", b"# sensor_msgs/msg/Image")
        cam = w.register_channel("/camera/image_raw", "cdr", schema)
        other = w.register_channel("/other", "json", 0)
        for i, im in enumerate(frames):
            data = cdr_image(i, 64, 48, im.tobytes())
            if i == 2:
                data = data[:100]  # a damaged frame: reported and skipped
            w.add_message(cam, log_time=(i + 1) * 10**9, data=data, publish_time=(i + 1) * 10**9)
            w.add_message(other, log_time=(i + 1) * 10**9, data=b"{}", publish_time=(i + 1) * 10**9)
        w.finish()
    out = run("deform", "--template", tmp_path / "t.ply", "--mcap-in", tmp_path / "log.mcap", "--topic", "/camera/image_raw",
              "--out-mcap", tmp_path / "out.mcap", "--weights", tmp_path / "model.safetensors", "--device", "cpu", "--format", "json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert (report["frames"], report["deformed"]) == (4, 3)
    assert [s["log_time"] for s in report["skipped"]] == [3 * 10**9] and "ends early" in report["skipped"][0]["reason"]
    with open(tmp_path / "out.mcap", "rb") as f:
        messages = [(c.topic, m.log_time, s.name if s else "", m.data) for s, c, m in make_reader(f).iter_messages()]
    images = [t for topic, t, _, _ in messages if topic == "/camera/image_raw"]
    clouds = [(t, d) for topic, t, name, d in messages if topic == "/godeform/deformed" and name == "foxglove.PointCloud"]
    assert images == [10**9, 2 * 10**9, 3 * 10**9, 4 * 10**9]
    assert [t for t, _ in clouds] == [10**9, 2 * 10**9, 4 * 10**9]
    # The cloud at the first frame equals `godeform deform` on that frame as a PNG.
    png(tmp_path / "f0.png", frames[0])
    single = run("deform", "--template", tmp_path / "t.ply", "--image", tmp_path / "f0.png", "--mask", "none", "--weights", tmp_path / "model.safetensors",
                 "--device", "cpu", "--out", tmp_path / "f0.ply")
    assert single.returncode == 0, single.stderr
    import base64
    cloud = np.frombuffer(base64.b64decode(json.loads(clouds[0][1])["data"]), dtype=np.uint8).reshape(-1, 16)
    xyz = cloud[:, :12].copy().view(np.float32)
    assert np.array_equal(xyz, godeform.read_mesh(str(tmp_path / "f0.ply"))["vertices"])
    wrong = run("deform", "--template", tmp_path / "t.ply", "--mcap-in", tmp_path / "log.mcap", "--topic", "/other",
                "--out-mcap", tmp_path / "o.mcap", "--weights", tmp_path / "model.safetensors", "--device", "cpu")
    assert wrong.returncode == 2 and "not camera images" in wrong.stderr
    # A recording cut short (unchunked, so its records stand alone): the frames before
    # the cut are used and the damage is reported; cut inside its only chunk, nothing
    # is left and that is an error naming the damage.
    with open(tmp_path / "plain.mcap", "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        cam = w.register_channel("/camera/image_raw", "cdr", w.register_schema("sensor_msgs/msg/Image", "ros2msg", b""))
        for i, im in enumerate(frames):
            w.add_message(cam, log_time=(i + 1) * 10**9, data=cdr_image(i, 64, 48, im.tobytes()), publish_time=(i + 1) * 10**9)
        w.finish()
    whole = (tmp_path / "plain.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(whole[: len(whole) * 3 // 5])
    cut = run("deform", "--template", tmp_path / "t.ply", "--mcap-in", tmp_path / "cut.mcap", "--topic", "/camera/image_raw",
              "--out-mcap", tmp_path / "cut-out.mcap", "--weights", tmp_path / "model.safetensors", "--device", "cpu", "--format", "json")
    assert cut.returncode == 0, cut.stderr
    report = json.loads(cut.stdout)
    assert 1 <= report["frames"] < 4 and report["deformed"] == report["frames"]
    assert report["damage"]["byte"] <= len(whole) * 3 // 5 and "damaged at byte" in cut.stderr
    (tmp_path / "cut-chunk.mcap").write_bytes((tmp_path / "log.mcap").read_bytes()[:200])
    gone = run("deform", "--template", tmp_path / "t.ply", "--mcap-in", tmp_path / "cut-chunk.mcap", "--topic", "/camera/image_raw",
               "--out-mcap", tmp_path / "gone.mcap", "--weights", tmp_path / "model.safetensors", "--device", "cpu")
    assert gone.returncode == 2 and "before its damage at byte" in gone.stderr and "cut-chunk.mcap" in gone.stderr, gone.stderr
    assert not (tmp_path / "gone.mcap").exists()


def test_compressed_and_foxglove_frames_decode_like_the_png(tmp_path):
    import base64
    import io
    import struct

    from mcap.writer import Writer
    from PIL import Image

    config = small_encoder(tiny())
    save(randomised(config, 5), tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=1)
    rng = np.random.default_rng(5)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    im = rng.integers(0, 256, (40, 56, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(im).save(buf, format="PNG")
    header = struct.pack("<iI", 0, 0) + struct.pack("<I", 4) + b"cam\0"
    compressed = b"\x00\x01\x00\x00" + header + struct.pack("<I", 4) + b"png\0" + struct.pack("<I", len(buf.getvalue())) + buf.getvalue()
    raw = json.dumps({"width": 56, "height": 40, "encoding": "bgr8", "step": 168,
                      "data": base64.b64encode(im[:, :, ::-1].tobytes()).decode()}).encode()
    with open(tmp_path / "log.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        a = w.register_channel("/compressed", "cdr", w.register_schema("sensor_msgs/msg/CompressedImage", "ros2msg", b""))
        b = w.register_channel("/raw", "json", w.register_schema("foxglove.RawImage", "jsonschema", b"{}"))
        w.add_message(a, log_time=1, data=compressed, publish_time=1)
        w.add_message(b, log_time=1, data=raw, publish_time=1)
        w.finish()
    png(tmp_path / "x.png", im)
    common = ["--template", tmp_path / "t.ply", "--weights", tmp_path / "model.safetensors", "--device", "cpu"]
    assert run("deform", *common, "--image", tmp_path / "x.png", "--mask", "none", "--out", tmp_path / "x.ply").returncode == 0
    want = godeform.read_mesh(str(tmp_path / "x.ply"))["vertices"]
    # Foxglove's protobuf encodings, written by Foxglove's own writer and schemas.
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer as ProtobufWriter

    with open(tmp_path / "pb.mcap", "wb") as f:
        pw = ProtobufWriter(f)
        pw.write_message("/pb/raw", RawImage(frame_id="cam_optical", width=56, height=40, encoding="rgb8", step=168, data=im.tobytes()), log_time=1, publish_time=1)
        pw.write_message("/pb/compressed", CompressedImage(frame_id="cam_optical", format="png", data=buf.getvalue()), log_time=2, publish_time=2)
        pw.finish()
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    for log, topic in [("log.mcap", "/compressed"), ("log.mcap", "/raw"), ("pb.mcap", "/pb/raw"), ("pb.mcap", "/pb/compressed")]:
        out = run("deform", *common, "--mcap-in", tmp_path / log, "--topic", topic, "--out-mcap", tmp_path / "o.mcap", "--format", "json")
        assert out.returncode == 0, out.stderr
        with open(tmp_path / "o.mcap", "rb") as f:
            messages = [(c.topic, m) for _, c, m in make_reader(f).iter_messages()]
        (data,) = [m.data for t, m in messages if t == "/godeform/deformed"]
        cloud = np.frombuffer(base64.b64decode(json.loads(data)["data"]), dtype=np.uint8).reshape(-1, 16)
        assert np.array_equal(cloud[:, :12].copy().view(np.float32), want), topic
        # Every input message is copied (the other channel too), and /tf places the
        # image's frame (its frame_id; "camera" for the JSON frame, which has none) in
        # the object's at the frame's time.
        with open(tmp_path / log, "rb") as f:
            given = sum(1 for _ in make_reader(f).iter_messages())
        assert json.loads(out.stdout)["copied"] == given == 2
        assert sorted(t for t, _ in messages if not t.startswith(("/godeform", "/tf"))) == sorted({"log.mcap": ["/compressed", "/raw"], "pb.mcap": ["/pb/raw", "/pb/compressed"]}[log])
        (tf,) = [json.loads(m.data) for t, m in messages if t == "/tf"]
        assert tf["parent_frame_id"] == "object" and tf["child_frame_id"] == {"/compressed": "cam", "/raw": "camera"}.get(topic, "cam_optical")
    # The copied protobuf messages still decode with Foxglove's decoder.
    with open(tmp_path / "o.mcap", "rb") as f:
        decoded = [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/pb/raw"])]
    assert decoded[0].width == 56 and decoded[0].frame_id == "cam_optical"
    # A protobuf message cut short is reported and skipped, not read past its end.
    with open(tmp_path / "bad.mcap", "wb") as f:
        pw = ProtobufWriter(f)
        pw.write_message("/pb/raw", RawImage(width=56, height=40, encoding="rgb8", step=168, data=im.tobytes()[:100]), log_time=1, publish_time=1)
        pw.finish()
    out = run("deform", *common, "--mcap-in", tmp_path / "bad.mcap", "--topic", "/pb/raw", "--out-mcap", tmp_path / "b.mcap", "--format", "json")
    assert out.returncode == 0 and "do not hold a 56 x 40 rgb8 image" in json.loads(out.stdout)["skipped"][0]["reason"], out.stdout


def test_a_jpeg_target_deforms_like_the_png_of_its_pixels(tmp_path):
    from PIL import Image

    config = small_encoder(tiny())
    save(randomised(config, 6), tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=1)
    rng = np.random.default_rng(6)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    Image.fromarray(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)).save(tmp_path / "photo.jpg", quality=85)
    png(tmp_path / "photo.png", godeform.read_image(tmp_path / "photo.jpg"))
    common = ["--template", tmp_path / "t.ply", "--weights", tmp_path / "model.safetensors", "--device", "cpu"]
    results = []
    for name in ("photo.jpg", "photo.png"):
        out = run("deform", *common, "--image", tmp_path / name, "--mask", "none", "--out", tmp_path / f"{name}.ply")
        assert out.returncode == 0, out.stderr
        results.append(godeform.read_mesh(str(tmp_path / f"{name}.ply"))["vertices"])
    assert np.array_equal(results[0], results[1])
    (tmp_path / "fake.jpg").write_text("plain text")
    out = run("deform", *common, "--image", tmp_path / "fake.jpg", "--out", tmp_path / "f.ply")
    assert out.returncode != 0 and "fake.jpg" in out.stderr and "not a PNG, JPEG, WebP, TIFF or BMP" in out.stderr


def test_a_masked_photo_deforms_like_the_render_it_was_cut_from(tmp_path):
    config = small_encoder(tiny())
    save(randomised(config, 7), tmp_path / "model.safetensors", tmp_path / "model.json", trained_steps=1)
    rng = np.random.default_rng(7)
    godeform.write_ply(str(tmp_path / "t.ply"), rng.normal(size=(config.template.num_points, 3)).astype(np.float32) * 0.2)
    # A render-like image: a 32 x 32 object centred on 64 x 64 white, so --mask-fill 0.5
    # frames it exactly as it is.
    render = np.full((64, 64, 3), 255, np.uint8)
    render[16:48, 16:48] = rng.integers(0, 200, (32, 32, 3))
    png(tmp_path / "render.png", render)
    # The same object at (40, 12) in a 120 x 90 cluttered photo, with its mask.
    photo = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    photo[12:44, 40:72] = render[16:48, 16:48]
    mask = np.zeros((90, 120), np.uint8)
    mask[12:44, 40:72] = 255
    png(tmp_path / "photo.png", photo)
    png(tmp_path / "mask.png", mask)
    common = ["--template", tmp_path / "t.ply", "--weights", tmp_path / "model.safetensors", "--device", "cpu"]
    out = run("deform", *common, "--image", tmp_path / "render.png", "--out", tmp_path / "render.ply")
    assert out.returncode == 0, out.stderr
    out = run("deform", *common, "--image", tmp_path / "photo.png", "--mask", tmp_path / "mask.png", "--mask-fill", "0.5",
              "--out", tmp_path / "photo.ply", "--render", tmp_path / "panel.png")
    assert out.returncode == 0, out.stderr
    want = godeform.read_mesh(str(tmp_path / "render.ply"))["vertices"]
    assert np.array_equal(godeform.read_mesh(str(tmp_path / "photo.ply"))["vertices"], want)
    # A cut-out (RGBA, the object opaque) is its own mask: its alpha, not its colour.
    png(tmp_path / "cutout.png", np.dstack([photo, mask]))
    out = run("deform", *common, "--image", tmp_path / "cutout.png", "--mask", tmp_path / "cutout.png", "--mask-fill", "0.5",
              "--out", tmp_path / "cutout.ply")
    assert out.returncode == 0, out.stderr
    assert np.array_equal(godeform.read_mesh(str(tmp_path / "cutout.ply"))["vertices"], want)
    # Seen as it is (--mask none), the clutter reaches the network.
    out = run("deform", *common, "--image", tmp_path / "photo.png", "--mask", "none", "--out", tmp_path / "raw.ply")
    assert out.returncode == 0, out.stderr
    assert not np.array_equal(godeform.read_mesh(str(tmp_path / "raw.ply"))["vertices"], want)

    out = run("deform", *common, "--image", tmp_path / "photo.png", "--image", tmp_path / "render.png", "--mask", tmp_path / "mask.png")
    assert out.returncode != 0 and "1 masks for 2 target images" in out.stderr
    png(tmp_path / "small.png", mask[:50])
    out = run("deform", *common, "--image", tmp_path / "photo.png", "--mask", tmp_path / "small.png", "--out", tmp_path / "x.ply")
    assert out.returncode != 0 and "small.png" in out.stderr and "120 x 50" in out.stderr
    out = run("deform", *common, "--image", tmp_path / "photo.png", "--mask", tmp_path / "mask.png", "--mask-fill", "1.5")
    assert out.returncode != 0 and "mask fill must be in (0, 1]" in out.stderr
    # Lists for batches: the photo and the render, each with its mask (the render's own
    # object box), read relative to the list files.
    mask_render = np.zeros((64, 64), np.uint8)
    mask_render[16:48, 16:48] = 255
    png(tmp_path / "mask_render.png", mask_render)
    (tmp_path / "images.txt").write_text("photo.png\n# a comment\nrender.png\n")
    (tmp_path / "masks.txt").write_text("mask.png\n\nmask_render.png\n")
    out = run("deform", *common, "--images-from", tmp_path / "images.txt", "--masks-from", tmp_path / "masks.txt",
              "--mask-fill", "0.5", "--out", tmp_path / "batch")
    assert out.returncode == 0, out.stderr
    for name in ("photo", "render"):
        assert np.array_equal(godeform.read_mesh(str(tmp_path / "batch" / f"{name}.ply"))["vertices"], want), name
