"""The image encoders and preprocessing against Hugging Face ``transformers`` itself: random
tiny configs saved with ``save_pretrained``, loaded into our modules from the safetensors
file, outputs compared (float32)."""

import copy
import dataclasses
import json

import numpy as np
import pytest
import torch
import transformers
from PIL import Image
from safetensors.torch import load_file

from godeform.model import config as C
from godeform.model.export import load_weights
from godeform.model.preprocessing import _resize_u8, preprocess
from godeform.model.vit import ViT

HF_CONFIGS = {
    "dinov3": lambda: transformers.DINOv3ViTConfig(
        hidden_size=64, intermediate_size=96, num_hidden_layers=2, num_attention_heads=4, patch_size=8, image_size=32, num_register_tokens=4, layer_norm_eps=1e-5
    ),
    "dinov2": lambda: transformers.Dinov2Config(
        hidden_size=64, num_hidden_layers=2, num_attention_heads=4, mlp_ratio=3, patch_size=8, image_size=32, layer_norm_eps=1e-6
    ),
}
HF_MODELS = {"dinov3": "DINOv3ViTModel", "dinov2": "Dinov2Model"}


def saved_hf_model(kind, tmp_path):
    torch.manual_seed(7)
    hf = getattr(transformers, HF_MODELS[kind])(HF_CONFIGS[kind]())
    with torch.no_grad():  # move every parameter off its initial value (LN weights, layer scales, ...)
        for p in hf.parameters():
            p.add_(0.1 * torch.randn_like(p))
    hf.save_pretrained(tmp_path)
    return hf.eval(), json.loads((tmp_path / "config.json").read_text())


@pytest.mark.parametrize("kind", ["dinov3", "dinov2"])
def test_vit_matches_transformers(kind, tmp_path):
    hf, hf_config = saved_hf_model(kind, tmp_path)
    config = C.EncoderConfig.from_hf(hf_config, image_size=32)
    ours = ViT(config)
    ours.load_state_dict(load_file(tmp_path / "model.safetensors"), strict=True)
    ours.eval()
    prefix = 1 + config.num_register_tokens
    # Square at the stored size, non-square (DINOv2 interpolates its positions), larger square.
    for h, w in [(32, 32), (40, 56), (48, 48)]:
        x = torch.randn(2, 3, h, w)
        with torch.no_grad():
            ref = hf(pixel_values=x)
            patches, global_token = ours(x)
        assert patches.shape == (2, (h // 8) * (w // 8), 64)
        want = ref.last_hidden_state[:, prefix:]
        assert (patches - want).abs().max() <= 1e-5 * want.abs().max()
        assert (global_token - ref.pooler_output).abs().max() <= 1e-5 * ref.pooler_output.abs().max()


def test_hf_weights_load_into_the_network_encoder(tmp_path):
    _, hf_config = saved_hf_model("dinov3", tmp_path)
    vit = ViT(C.EncoderConfig.from_hf(hf_config, image_size=32))
    load_weights(vit, tmp_path / "model.safetensors")
    assert torch.equal(vit.embeddings.register_tokens, load_file(tmp_path / "model.safetensors")["embeddings.register_tokens"])


def test_unsupported_hf_configs_are_refused():
    gated = HF_CONFIGS["dinov3"]().to_dict() | {"use_gated_mlp": True}
    with pytest.raises(ValueError, match="use_gated_mlp"):
        C.EncoderConfig.from_hf(gated, 32)
    with pytest.raises(ValueError, match="model_type"):
        C.EncoderConfig.from_hf({"model_type": "vit"}, 32)


def images(rng):
    shapes = [(32, 32), (50, 70), (90, 41), (41, 90), (27, 39), (37, 300)]
    return [rng.integers(0, 256, (*s, 3), dtype=np.uint8) for s in shapes]


def test_dinov3_preprocessing_matches_the_hf_processor(rng):
    encoder = dataclasses.replace(C.tiny().encoder, image_size=32)
    processor = transformers.DINOv3ViTImageProcessorFast(size={"height": 32, "width": 32})
    for image in images(rng):
        want = processor(images=[image], return_tensors="pt")["pixel_values"]
        got = preprocess(image, encoder, C.tiny().preprocess)
        assert got.shape == (1, 3, 32, 32) and got.dtype == torch.float32
        np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=0, atol=5e-6)


def test_dinov2_preprocessing_matches_the_hf_processor(rng):
    encoder = dataclasses.replace(C.tiny().encoder, image_size=32)
    config = C.PreprocessConfig("dinov2", 37, 1 / 255, C.IMAGENET_MEAN, C.IMAGENET_STD)
    # facebook/dinov2-*'s preprocessor_config.json, at our sizes.
    processor = transformers.BitImageProcessor(
        size={"shortest_edge": 37}, crop_size={"height": 32, "width": 32}, resample=3, image_mean=list(C.IMAGENET_MEAN), image_std=list(C.IMAGENET_STD)
    )
    for image in images(rng):
        want = processor(images=[image], return_tensors="np")["pixel_values"]
        np.testing.assert_allclose(preprocess(image, encoder, config).numpy(), want, rtol=0, atol=1e-6)


def test_bicubic_resize_equals_pillow_on_random_sizes(rng):
    for _ in range(20):
        h, w, oh, ow = (int(v) for v in rng.integers(5, 60, 4))
        image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        want = np.asarray(Image.fromarray(image).resize((ow, oh), Image.BICUBIC))
        np.testing.assert_array_equal(_resize_u8(image, (oh, ow)), want)


def test_preprocess_rejects_non_uint8_images():
    with pytest.raises(ValueError, match="uint8"):
        preprocess(np.zeros((8, 8, 3), np.float32), C.tiny().encoder, C.tiny().preprocess)


def test_hf_checkpoint_folders_load_as_the_cli_reads_them(tmp_path):
    """Sharded safetensors with their index, bfloat16 and float16 weights (converted to
    float32), and a pickle-only folder refused with the conversion hint."""
    from godeform.model.export import WeightsError

    hf, hf_config = saved_hf_model("dinov3", tmp_path / "f32")
    config = C.EncoderConfig.from_hf(hf_config, image_size=32)
    for dtype, shard in [(torch.bfloat16, "30KB"), (torch.float16, "10GB")]:
        folder = tmp_path / str(dtype)
        copy.deepcopy(hf).to(dtype).save_pretrained(folder, max_shard_size=shard)
        sharded = (folder / "model.safetensors.index.json").exists()
        assert sharded == (dtype == torch.bfloat16), list(folder.iterdir())
        vit = ViT(config)
        load_weights(vit, folder)
        want = {k: v.to(dtype).float() for k, v in hf.state_dict().items()}
        got = vit.state_dict()
        assert all(torch.equal(got[k], want[k]) for k in got), dtype
    # An index that puts a key in the wrong shard.
    folder = tmp_path / str(torch.bfloat16)
    index = json.loads((folder / "model.safetensors.index.json").read_text())
    key, shard = next(iter(index["weight_map"].items()))
    other = next(s for s in set(index["weight_map"].values()) if s != shard)
    index["weight_map"][key] = other
    (folder / "model.safetensors.index.json").write_text(json.dumps(index))
    with pytest.raises(WeightsError, match="against the index"):
        load_weights(ViT(config), folder)
    # A pickle checkpoint: refused, saying how to convert it.
    pickled = tmp_path / "pickle"
    hf.save_pretrained(pickled, safe_serialization=False)
    assert (pickled / "pytorch_model.bin").exists()
    for path in [pickled, pickled / "pytorch_model.bin"]:
        with pytest.raises(WeightsError, match="pickle.*save_pretrained"):
            load_weights(ViT(config), path)
