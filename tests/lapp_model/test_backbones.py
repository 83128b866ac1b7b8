"""Token encoders (lapp_model.backbones): scratch towers, open_clip from a local checkpoint the
test writes itself, refusal to download, sentence-transformers from the bundled MiniLM, specs."""

from __future__ import annotations

import json
import os
import socket

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from lapp_model.backbones import (  # noqa: E402
    BackboneConfigError,
    BackboneWeightsMissing,
    ImageEncoderSpec,
    TextEncoderSpec,
    build_image_encoder,
    build_text_encoder,
    hash_state_dict,
    resolve_open_clip_weights,
    spec_from_dict,
    spec_to_dict,
)

torch.set_num_threads(min(2, torch.get_num_threads()))

TINY_IMAGE = dict(image_size=32, patch_size=8, width=64, layers=1, heads=2)
TINY_TEXT = dict(context_length=16, width=64, layers=1, heads=2)

# A tiny open_clip architecture (native ViT + CLIP text transformer), registered from JSON.
TINY_CLIP_CFG = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 64, "head_width": 32, "patch_size": 8},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 1},
}


@pytest.fixture()
def no_network(monkeypatch):
    """Any attempt to resolve or connect fails loudly (and is recorded)."""
    attempts = []

    def refuse(*args, **kwargs):
        attempts.append(args)
        raise OSError("network access attempted in a test")

    monkeypatch.setattr(socket, "getaddrinfo", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    return attempts


@pytest.fixture()
def empty_caches(tmp_path, monkeypatch):
    """HOME and every weights/cache dir point into tmp_path, so nothing real is found."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for var in ("LAPP_WEIGHTS_DIR", "HF_HUB_CACHE", "HF_HOME", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    return home


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    """A tiny open_clip model config JSON and its randomly initialised checkpoint (.safetensors and .pt)."""
    import open_clip
    from safetensors.torch import save_file

    root = tmp_path_factory.mktemp("tiny-clip")
    cfg_path = root / "lapp-test-tiny-clip.json"
    cfg_path.write_text(json.dumps(TINY_CLIP_CFG))
    open_clip.add_model_config(cfg_path)
    torch.manual_seed(123)
    model = open_clip.create_model("lapp-test-tiny-clip", pretrained=None, pretrained_text=False)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    st_path = root / "tiny.safetensors"
    save_file(state, str(st_path))
    pt_path = root / "tiny.pt"
    torch.save(state, pt_path)
    ckpt_dir = root / "ckpt_dir"
    ckpt_dir.mkdir()
    save_file(state, str(ckpt_dir / "open_clip_model.safetensors"))
    model.eval()
    return {"cfg": cfg_path, "safetensors": st_path, "pt": pt_path, "dir": ckpt_dir, "model": model}


def _images(n: int, h: int = 40, w: int = 48, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)


# ---------------------------------------------------------------- scratch towers

def test_scratch_image_shapes_determinism_and_fingerprint():
    spec = ImageEncoderSpec(kind="scratch", trainable=True, **TINY_IMAGE)
    a, b = build_image_encoder(spec), build_image_encoder(spec)
    assert (a.num_tokens, a.token_dim, a.image_size) == ((32 // 8) ** 2 + 1, 64, 32)
    pixels = a.preprocess(_images(3))
    assert pixels.shape == (3, 3, 32, 32) and pixels.dtype == torch.float32
    tokens = a(pixels)
    assert tokens.shape == (3, 17, 64)
    assert torch.equal(tokens, b(pixels)), "same seed => same weights => same tokens"
    assert a.fingerprint == b.fingerprint and len(a.fingerprint) == 64
    other = build_image_encoder(ImageEncoderSpec(kind="scratch", trainable=True, seed=1, **TINY_IMAGE))
    assert other.fingerprint != a.fingerprint

    before = a.fingerprint
    saved = a.tower.conv1.weight[0, 0, 0, 0].item()
    with torch.no_grad():
        a.tower.conv1.weight[0, 0, 0, 0] = saved + 1.0  # an in-place edit (as an optimizer step makes)
    assert a.fingerprint != before
    with torch.no_grad():
        a.tower.conv1.weight[0, 0, 0, 0] = saved
    assert a.fingerprint == before, "the fingerprint is a function of the weights"
    a.tower.ln_post.bias.data.add_(0.5)  # bypasses version counters: an explicit refresh sees it
    assert a.refresh_fingerprint() != before


def test_scratch_build_leaves_global_rng_alone():
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    build_image_encoder(ImageEncoderSpec(kind="scratch", **TINY_IMAGE))
    assert torch.equal(torch.rand(3), expected)


def test_scratch_trainable_grads_flow():
    image = build_image_encoder(ImageEncoderSpec(kind="scratch", trainable=True, **TINY_IMAGE))
    text = build_text_encoder(TextEncoderSpec(kind="scratch", trainable=True, **TINY_TEXT))
    assert image.training and text.training
    tokens = image(image.preprocess(_images(2)))
    words, mask = text(["a red mug", ""])
    assert words.shape == (2, 16, 64) and mask.shape == (2, 16) and mask.dtype == torch.bool
    assert mask.sum(1).tolist()[1] == 2, "'' is start + end of text"
    loss = tokens.square().mean() + (words * mask[..., None]).square().mean()
    loss.backward()
    assert image.tower.conv1.weight.grad is not None and image.tower.conv1.weight.grad.abs().sum() > 0
    assert text.tower.token_embedding.weight.grad.abs().sum() > 0


def test_scratch_text_determinism():
    spec = TextEncoderSpec(kind="scratch", **TINY_TEXT)
    a, b = build_text_encoder(spec), build_text_encoder(spec)
    ta, ma = a(["the bowl and the cube", ""])
    tb, mb = b(["the bowl and the cube", ""])
    assert torch.equal(ta, tb) and torch.equal(ma, mb) and a.fingerprint == b.fingerprint
    assert a.max_tokens == 16 and a.token_dim == 64
    assert build_text_encoder(TextEncoderSpec(kind="scratch", seed=3, **TINY_TEXT)).fingerprint != a.fingerprint


def test_frozen_encoder_stays_frozen_and_feeds_a_trainable_head():
    image = build_image_encoder(ImageEncoderSpec(kind="scratch", **TINY_IMAGE))  # trainable=False
    assert not any(p.requires_grad for p in image.parameters())
    image.train()
    assert not image.training and not image.tower.training, "frozen encoders stay in eval mode"
    tokens = image(image.preprocess(_images(2)))
    assert not tokens.requires_grad and not tokens.is_inference()
    head = torch.nn.Linear(image.token_dim, 1)
    head(tokens).mean().backward()  # would fail on inference-mode tensors
    assert head.weight.grad is not None


def test_preprocess_inputs():
    image = build_image_encoder(ImageEncoderSpec(kind="scratch", **TINY_IMAGE))
    mean = np.round(np.array(image.mean) * 255).astype(np.uint8)
    flat = np.broadcast_to(mean, (50, 70, 3)).copy()
    x = image.preprocess(flat)  # single H x W x 3 image
    assert x.shape == (1, 3, 32, 32) and x.abs().max() < 0.02
    x_float = image.preprocess(torch.from_numpy(flat).float() / 255.0)
    assert torch.allclose(x, x_float, atol=1e-5)
    crop = build_image_encoder(ImageEncoderSpec(kind="scratch", resize_mode="center_crop", **TINY_IMAGE))
    assert crop.preprocess(_images(2, 40, 90)).shape == (2, 3, 32, 32)
    with pytest.raises(ValueError, match="H x W x 3"):
        image.preprocess(np.zeros((3, 32, 32), np.uint8))
    with pytest.raises(ValueError, match="B x 3 x 32 x 32"):
        image(torch.zeros(1, 3, 64, 64))


# ---------------------------------------------------------------- open_clip, real loading path

def test_open_clip_loads_local_checkpoint(tiny_clip, no_network):
    spec = ImageEncoderSpec(kind="open_clip", model=str(tiny_clip["cfg"]), pretrained=str(tiny_clip["safetensors"]))
    image = build_image_encoder(spec)
    again = build_image_encoder(spec)
    from_pt = build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip",
                                                   pretrained=str(tiny_clip["pt"])))
    from_dir = build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip",
                                                    pretrained=str(tiny_clip["dir"])))
    reference = tiny_clip["model"]
    assert image.weights_sha256 == hash_state_dict(reference.visual), "the checkpoint's weights were loaded"
    assert image.fingerprint == again.fingerprint == from_pt.fingerprint == from_dir.fingerprint
    assert (image.num_tokens, image.token_dim, image.image_size) == ((32 // 8) ** 2 + 1, 64, 32)
    assert not any(p.requires_grad for p in image.parameters()) and not image.training

    pixels = image.preprocess(_images(2))
    tokens = image(pixels)
    assert tokens.shape == (2, 17, 64) and not tokens.requires_grad
    # Tokens are before the projection: CLS token @ proj is open_clip's own image embedding.
    with torch.no_grad():
        assert torch.allclose(tokens[:, 0] @ reference.visual.proj, reference.encode_image(pixels), atol=1e-5)

    text = build_text_encoder(TextEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip",
                                              pretrained=str(tiny_clip["safetensors"])))
    assert text.fingerprint == build_text_encoder(TextEncoderSpec(
        kind="open_clip", model="lapp-test-tiny-clip", pretrained=str(tiny_clip["pt"]))).fingerprint
    words, mask = text(["a red mug on the table", ""])
    assert words.shape == (2, 16, 64) and mask.tolist()[1][:3] == [True, True, False]
    eot = mask.sum(1) - 1  # the mask runs from SOT through EOT
    with torch.no_grad():
        ids = text.tokenize(["a red mug on the table", ""])[0]
        pooled = words[torch.arange(2), eot] @ reference.text_projection  # a plain open_clip CLIP
        assert torch.allclose(pooled, reference.encode_text(ids), atol=1e-5)
    assert not no_network


def test_open_clip_random_init_and_bad_checkpoint(tiny_clip, tmp_path):
    random_a = build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip", pretrained=None,
                                                    trainable=True))
    random_b = build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip", pretrained=None,
                                                    trainable=True, seed=1))
    assert random_a.fingerprint != random_b.fingerprint
    assert all(p.requires_grad for p in random_a.parameters())
    with pytest.raises(BackboneWeightsMissing, match="no such file"):
        build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip",
                                             pretrained=str(tmp_path / "absent.safetensors")))
    with pytest.raises(BackboneConfigError, match="known tags"):
        build_image_encoder(ImageEncoderSpec(kind="open_clip", model="lapp-test-tiny-clip", pretrained="openai"))


def test_open_clip_openai_without_weights_refuses_without_network(no_network, empty_caches):
    for build, spec in ((build_image_encoder, ImageEncoderSpec(kind="open_clip", model="ViT-B-16",
                                                               pretrained="openai")),
                        (build_text_encoder, TextEncoderSpec(kind="open_clip", model="ViT-B-16",
                                                             pretrained="openai"))):
        with pytest.raises(BackboneWeightsMissing) as info:
            build(spec)
        message = str(info.value)
        assert "timm/vit_base_patch16_clip_224.openai" in message  # what to download
        assert "open_clip_model.safetensors" in message
        assert str(empty_caches / ".cache" / "lapp" / "weights" / "open_clip" / "ViT-B-16" / "openai") in message
        assert "LAPP_WEIGHTS_DIR" in message and "huggingface" in message  # where to put it
        assert "pretrained='/path/to/" in message  # how to pass a path instead
    assert not no_network, "no network call may be attempted"


def test_open_clip_tag_resolves_from_local_dirs(no_network, empty_caches, tmp_path, monkeypatch):
    weights = tmp_path / "weights"
    target = weights / "open_clip" / "ViT-B-16" / "openai" / "open_clip_model.safetensors"
    target.parent.mkdir(parents=True)
    target.write_bytes(b"placeholder")
    monkeypatch.setenv("LAPP_WEIGHTS_DIR", str(weights))
    resolved = resolve_open_clip_weights("ViT-B-16", "openai")
    assert resolved.path == target and resolved.tag_cfg["quick_gelu"] is True

    # open_clip's Hugging Face cache layout is found too (a filesystem lookup, no request).
    monkeypatch.delenv("LAPP_WEIGHTS_DIR")
    hub = tmp_path / "hub"
    repo = hub / "models--timm--vit_base_patch16_clip_224.openai"
    snapshot = repo / "snapshots" / "abc123"
    snapshot.mkdir(parents=True)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("abc123")
    (snapshot / "open_clip_model.safetensors").write_bytes(b"placeholder")
    monkeypatch.setenv("HF_HUB_CACHE", str(hub))
    assert resolve_open_clip_weights("ViT-B-16", "openai").path == snapshot / "open_clip_model.safetensors"
    assert not no_network


# ---------------------------------------------------------------- sentence-transformers

def test_sentence_transformers_minilm_tokens(no_network):
    text = build_text_encoder(TextEncoderSpec(kind="sentence_transformers"))
    assert text.token_dim == 384 and text.max_tokens == 77
    assert not text.training and not any(p.requires_grad for p in text.parameters())
    prompts = ["mug", "cup", "airplane", ""]
    tokens, mask = text(prompts)
    assert tokens.shape == (4, 77, 384) and mask.shape == (4, 77) and mask.dtype == torch.bool
    assert mask[3].sum() == 2, "'' is [CLS] [SEP]"
    assert torch.isfinite(tokens).all()
    weights = mask[..., None].float()
    pooled = torch.nn.functional.normalize((tokens * weights).sum(1) / weights.sum(1), dim=-1)
    cos = pooled @ pooled.T
    assert cos[0, 1] > cos[0, 2] + 0.2, f"mug~cup {cos[0, 1]:.3f} vs mug~airplane {cos[0, 2]:.3f}"
    again = build_text_encoder(TextEncoderSpec(kind="sentence_transformers", context_length=16))
    assert again.max_tokens == 16 and again.fingerprint != text.fingerprint  # T is part of the identity
    short, short_mask = again(["mug"])
    assert torch.allclose(short[0, :3], tokens[0, :3], atol=1e-4), "padding does not change real tokens"
    assert not no_network


def test_sentence_transformers_missing_dir(tmp_path):
    with pytest.raises(BackboneWeightsMissing, match="does not exist"):
        build_text_encoder(TextEncoderSpec(kind="sentence_transformers", path=str(tmp_path / "nope")))


# ---------------------------------------------------------------- specs

@pytest.mark.parametrize("spec", [
    ImageEncoderSpec(kind="open_clip"),
    ImageEncoderSpec(kind="open_clip", model="ViT-B-16", pretrained="/w/clip.safetensors", image_size=256,
                     trainable=True, quick_gelu=True),
    ImageEncoderSpec(kind="scratch", image_size=96, patch_size=16, width=256, layers=4, heads=8, seed=5),
    TextEncoderSpec(kind="open_clip", context_length=32),
    TextEncoderSpec(kind="sentence_transformers", path="/models/minilm"),
    TextEncoderSpec(kind="scratch", width=256, layers=2, heads=4, context_length=32, trainable=True),
])
def test_spec_dict_round_trip(spec):
    data = json.loads(json.dumps(spec_to_dict(spec)))
    assert spec_from_dict(data) == spec
    assert spec_from_dict({k: v for k, v in data.items() if k != "spec"}, type(spec)) == spec


def test_spec_errors_name_the_field():
    good = spec_to_dict(ImageEncoderSpec(kind="scratch"))
    with pytest.raises(BackboneConfigError, match="imagesize"):
        spec_from_dict({**good, "imagesize": 64})
    with pytest.raises(BackboneConfigError, match="image_size"):
        spec_from_dict({**good, "image_size": "64"})
    with pytest.raises(BackboneConfigError, match="trainable"):
        spec_from_dict({**good, "trainable": 1})
    with pytest.raises(BackboneConfigError, match="kind"):
        spec_from_dict({**good, "kind": "resnet"})
    with pytest.raises(BackboneConfigError, match="layers"):
        ImageEncoderSpec(kind="open_clip", layers=3)
    with pytest.raises(BackboneConfigError, match="pretrained"):
        TextEncoderSpec(kind="scratch", pretrained="/w/clip.pt")
    with pytest.raises(BackboneConfigError, match="patch_size"):
        ImageEncoderSpec(kind="scratch", image_size=70, patch_size=8)
    with pytest.raises(BackboneConfigError, match="TextEncoderSpec"):
        spec_from_dict(good, TextEncoderSpec)
    with pytest.raises(BackboneConfigError, match="kind"):
        spec_from_dict({"spec": "TextEncoderSpec"})
