"""open_clip towers as token encoders: pretrained (tag or local checkpoint), random, or small scratch.

Image tokens are the vision transformer's output tokens *including CLS*, after ``ln_post``
and before the projection to the joint embedding space: ``(S/patch)^2 + 1`` tokens of the
transformer width (197 x 768 for ViT-B/16 at 224), what LACO attends over. Text tokens are
the text transformer's per-position outputs after ``ln_final`` (before the projection),
with a mask that is True from the start token through the end-of-text token; positions
after EOT are padding (the causal mask keeps them from influencing real tokens, but their
values are meaningless, hence the mask).

Only open_clip's native towers (``VisionTransformer``, ``TextTransformer``) are supported:
their token outputs are well defined, and their tokenizer ships inside the package (HF text
towers would need a hub tokenizer). Nothing here ever asks open_clip to download.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from lapp_data.files import sha256_file
from lapp_model.backbones.base import ImageEncoder, TextEncoder
from lapp_model.backbones.specs import (
    _SCRATCH_IMAGE_DEFAULTS,
    _SCRATCH_TEXT_DEFAULTS,
    BackboneConfigError,
    BackboneLoadError,
    ImageEncoderSpec,
    TextEncoderSpec,
)
from lapp_model.backbones.weights import ResolvedWeights, resolve_open_clip_weights

log = logging.getLogger(__name__)

_OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
_OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)


@contextlib.contextmanager
def _seeded(seed: int):
    """Seed torch's CPU generator for a build without disturbing the caller's RNG stream."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextlib.contextmanager
def _quiet_open_clip_factory(enabled: bool):
    """open_clip warns "initialized randomly" when built without a checkpoint, which is how we
    build before loading the (already local) checkpoint ourselves; hide that false alarm."""
    factory_log = logging.getLogger("open_clip.factory")
    previous = factory_log.level
    if enabled:
        factory_log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        factory_log.setLevel(previous)


def _register_model_name(model: str) -> str:
    """``model`` is an open_clip name or a path to a model-config JSON; returns the name to use.
    A JSON path is registered with open_clip (its file stem becomes the name), which lets an
    exported spec rebuild a custom architecture without code."""
    import open_clip  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    if model.endswith(".json"):
        path = Path(model).expanduser()
        if not path.is_file():
            raise BackboneConfigError(f"model={model!r}: model-config JSON not found.")
        open_clip.add_model_config(path)
        return path.stem
    name = model.replace("/", "-")
    if name not in open_clip.list_models():
        raise BackboneConfigError(
            f"model={model!r} is not an open_clip model config (see open_clip.list_models()); register a custom "
            f"config with open_clip.add_model_config(path) or pass the JSON path as `model`.")
    return name


def _check_native(model_name: str, cfg: dict[str, Any], want: str) -> None:
    vision, text = cfg.get("vision_cfg", {}), cfg.get("text_cfg", {})
    if want == "image" and ("timm_model_name" in vision or isinstance(vision.get("layers"), (list, tuple))):
        raise BackboneConfigError(f"model={model_name!r}: only open_clip's native ViT vision towers give token "
                                  f"outputs here (this one is a timm or ResNet tower).")
    if want == "text" and ("hf_model_name" in text or "hf_tokenizer_name" in text
                           or text.get("text_arch") == "modern" or text.get("embed_cls")):
        raise BackboneConfigError(f"model={model_name!r}: only open_clip's native CLIP text transformer is "
                                  f"supported (HF/modern/CoCa text towers need a hub tokenizer or differ in outputs).")
    if "audio_cfg" in cfg:
        raise BackboneConfigError(f"model={model_name!r} is an audio model.")


def _create_open_clip(model: str, pretrained: str | None, quick_gelu: bool | None, seed: int,
                      want: str, image_size: int | None = None, context_length: int | None = None):
    """Build the full open_clip model from local files only. Returns (model, name, weights, cfg)."""
    import open_clip  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    name = _register_model_name(model)
    cfg = open_clip.get_model_config(name)
    _check_native(name, cfg, want)
    weights: ResolvedWeights | None = None
    if pretrained is not None:
        weights = resolve_open_clip_weights(name, pretrained)
    if quick_gelu is None:
        quick_gelu = bool(weights is not None and weights.tag_cfg and weights.tag_cfg.get("quick_gelu", False))
    kwargs: dict[str, Any] = {}
    if image_size is not None:
        kwargs["force_image_size"] = image_size
    if context_length is not None:
        kwargs["force_context_length"] = context_length
    with _seeded(seed), _quiet_open_clip_factory(weights is not None):
        try:
            # pretrained=None + pretrained_text/image=False: open_clip builds the architecture and
            # fetches nothing; the checkpoint (already local) is loaded below, strictly.
            clip = open_clip.create_model(name, pretrained=None, force_quick_gelu=quick_gelu, force_custom_text=True,
                                          pretrained_text=False, pretrained_image=False, **kwargs)
        except Exception as exc:
            raise BackboneConfigError(f"open_clip could not build model {name!r}: {exc}") from exc
    if weights is not None:
        try:
            open_clip.load_checkpoint(clip, str(weights.path), strict=True, weights_only=True)
        except Exception as exc:
            raise BackboneLoadError(
                f"could not load {weights.path} into open_clip model {name!r}: {exc}\n"
                f"Check that the checkpoint belongs to this architecture (an open_clip state_dict in .safetensors "
                f"or a torch.save'd dict; OpenAI's original TorchScript .pt files are not supported, use the Hugging "
                f"Face open_clip_model.safetensors instead).") from exc
    else:
        log.info("open_clip %s: random initialisation (seed %d), no pretrained weights", name, seed)
    final_cfg = open_clip.get_model_config(name) or cfg
    return clip, name, weights, final_cfg, quick_gelu


@functools.lru_cache(maxsize=1)
def _simple_tokenizer():
    """CLIP's BPE tokenizer (vocabulary shipped inside open_clip); built once, it is stateless
    apart from a memo of encoded words, and takes the context length per call."""
    from open_clip.tokenizer import SimpleTokenizer  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    return SimpleTokenizer()


@functools.lru_cache(maxsize=1)
def _bpe_sha256() -> str:
    from open_clip.tokenizer import default_bpe  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    return sha256_file(Path(default_bpe()))


class OpenClipImageEncoder(ImageEncoder):
    """An open_clip ``VisionTransformer`` returning all its output tokens (see module doc)."""

    def __init__(self, tower: nn.Module, *, kind: str, name: str, identity: dict[str, Any], trainable: bool,
                 mean, std, resize_mode: str):
        super().__init__()
        from open_clip.transformer import VisionTransformer  # heavy: open_clip, only where a CLIP tower or tokenizer is made

        if not isinstance(tower, VisionTransformer):
            raise BackboneConfigError(f"{name}: expected an open_clip VisionTransformer, got {type(tower).__name__}.")
        if tower.attn_pool is not None:
            raise BackboneConfigError(f"{name}: attention-pooled vision towers are not supported for token outputs.")
        self.tower = tower
        self.kind, self.name = kind, name
        self.image_size = int(tower.image_size[0])
        if tower.image_size[0] != tower.image_size[1]:
            raise BackboneConfigError(f"{name}: non-square input {tower.image_size} is not supported.")
        self.num_tokens = int(tower.grid_size[0] * tower.grid_size[1] + 1)
        self.token_dim = int(tower.conv1.out_channels)
        self.mean, self.std = tuple(float(v) for v in mean), tuple(float(v) for v in std)
        self.resize_mode = resize_mode
        self.identity = {**identity, "image_size": self.image_size, "num_tokens": self.num_tokens,
                         "token_dim": self.token_dim, "mean": self.mean, "std": self.std, "resize_mode": resize_mode,
                         "tokens": "ln_post(all output tokens incl. CLS), before proj"}
        self._finish_build(trainable)

    def _tokens(self, pixels: torch.Tensor) -> torch.Tensor:
        t = self.tower
        # Same steps as VisionTransformer.forward up to (but excluding) pooling/projection; ln_post
        # is applied to every token so CLS and patch tokens share the normalisation CLIP's head saw.
        x = t._embeds(pixels.to(next(t.parameters()).dtype))
        x = t.transformer(x)
        return t.ln_post(x)


class OpenClipTextEncoder(TextEncoder):
    """An open_clip ``TextTransformer`` with its bundled BPE tokenizer (see module doc)."""

    def __init__(self, tower: nn.Module, *, kind: str, name: str, identity: dict[str, Any], trainable: bool):
        super().__init__()
        from open_clip.transformer import TextTransformer  # heavy: open_clip, only where a CLIP tower or tokenizer is made

        if not isinstance(tower, TextTransformer) or tower.cls_emb is not None:
            raise BackboneConfigError(
                f"{name}: expected a native open_clip TextTransformer, got {type(tower).__name__}.")
        self.tower = tower
        self.kind, self.name = kind, name
        self.max_tokens = int(tower.context_length)
        self.token_dim = int(tower.width)
        self.tokenizer = _simple_tokenizer()
        if self.tokenizer.vocab_size > tower.vocab_size:
            raise BackboneConfigError(f"{name}: tokenizer vocabulary ({self.tokenizer.vocab_size}) exceeds the "
                                      f"tower's vocab_size ({tower.vocab_size}).")
        self.identity = {**identity, "max_tokens": self.max_tokens, "token_dim": self.token_dim,
                         "tokenizer": "open_clip.SimpleTokenizer", "bpe_sha256": _bpe_sha256(),
                         "tokens": "ln_final(per-position outputs), before projection; mask = SOT..EOT"}
        self._finish_build(trainable)

    def tokenize(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Token ids ``B x T`` (long) and mask ``B x T`` (True for SOT..EOT)."""
        ids, mask = self.tokenizer(prompts, context_length=self.max_tokens, output_mask=True)
        truncated = [p for p, m in zip(prompts, mask[:, -1].tolist()) if m]
        if truncated:
            log.warning("%s: %d prompt(s) reach the %d-token limit and may be truncated, e.g. %r",
                        self.name, len(truncated), self.max_tokens, truncated[0][:80])
        return ids, mask

    def _tokens(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        ids, mask = self.tokenize(prompts)
        device = self._device()
        ids, mask = ids.to(device), mask.to(device)
        t = self.tower
        x, attn_mask = t._embeds(ids)
        x = t.transformer(x, attn_mask=attn_mask)
        return t.ln_final(x), mask


def build_open_clip_image(spec: ImageEncoderSpec) -> OpenClipImageEncoder:
    clip, name, weights, cfg, quick_gelu = _create_open_clip(
        spec.model, spec.pretrained, spec.quick_gelu, spec.seed, "image", image_size=spec.image_size)
    mean, std = _OPENAI_MEAN, _OPENAI_STD
    if weights is not None and weights.tag_cfg:
        mean, std = weights.tag_cfg.get("mean", mean), weights.tag_cfg.get("std", std)
    else:
        import open_clip  # heavy: open_clip, only where a CLIP tower or tokenizer is made

        pp = open_clip.get_model_preprocess_cfg(clip)
        mean, std = pp.get("mean", mean), pp.get("std", std)
    if spec.pretrained is None and not spec.trainable:
        log.warning("%s: a frozen, randomly initialised image encoder (pretrained=None, trainable=False)", name)
    identity = {"model": name, "arch": cfg.get("vision_cfg", {}), "quick_gelu": quick_gelu}
    return OpenClipImageEncoder(clip.visual, kind="open_clip", name=_display(name, spec.pretrained, weights),
                                identity=identity, trainable=spec.trainable, mean=mean, std=std,
                                resize_mode=spec.resize_mode)


def build_open_clip_text(spec: TextEncoderSpec) -> OpenClipTextEncoder:
    clip, name, weights, cfg, quick_gelu = _create_open_clip(
        spec.model, spec.pretrained, spec.quick_gelu, spec.seed, "text", context_length=spec.context_length)
    identity = {"model": name, "arch": cfg.get("text_cfg", {}), "quick_gelu": quick_gelu}
    return OpenClipTextEncoder(clip.text, kind="open_clip", name=_display(name, spec.pretrained, weights),
                               identity=identity, trainable=spec.trainable)


def _display(name: str, pretrained: str | None, weights: ResolvedWeights | None) -> str:
    if weights is None:
        return f"open_clip:{name}:random"
    return f"open_clip:{name}:{weights.tag or weights.path.name}"


def build_scratch_image(spec: ImageEncoderSpec) -> OpenClipImageEncoder:
    from open_clip.transformer import VisionTransformer  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    size = spec.image_size or _SCRATCH_IMAGE_DEFAULTS["image_size"]
    arch = dict(image_size=size, patch_size=spec.patch_size, width=spec.width, layers=spec.layers,
                heads=spec.heads, mlp_ratio=spec.mlp_ratio)
    with _seeded(spec.seed):
        # output_dim only sizes the (unused) projection; keep it small.
        tower = VisionTransformer(**arch, output_dim=spec.width)
    return OpenClipImageEncoder(tower, kind="scratch", name=f"scratch:vit-{size}-p{spec.patch_size}-w{spec.width}"
                                f"-l{spec.layers}", identity={"arch": arch, "seed": spec.seed},
                                trainable=spec.trainable, mean=_OPENAI_MEAN, std=_OPENAI_STD,
                                resize_mode=spec.resize_mode)


def build_scratch_text(spec: TextEncoderSpec) -> OpenClipTextEncoder:
    from open_clip.transformer import TextTransformer  # heavy: open_clip, only where a CLIP tower or tokenizer is made

    context = spec.context_length or _SCRATCH_TEXT_DEFAULTS["context_length"]
    vocab = _simple_tokenizer().vocab_size
    arch = dict(context_length=context, vocab_size=vocab, width=spec.width, heads=spec.heads, layers=spec.layers,
                mlp_ratio=spec.mlp_ratio)
    with _seeded(spec.seed):
        tower = TextTransformer(**arch, output_dim=spec.width)
    return OpenClipTextEncoder(tower, kind="scratch", name=f"scratch:text-c{context}-w{spec.width}-l{spec.layers}",
                               identity={"arch": arch, "seed": spec.seed}, trainable=spec.trainable)
