"""LACO's token encoders behind one interface: images -> tokens, prompts -> tokens + mask.

Usage::

    from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec, build_image_encoder, build_text_encoder

    image = build_image_encoder(ImageEncoderSpec(kind="open_clip", model="ViT-B-16", pretrained="openai"))
    tokens = image(image.preprocess(rgb))                 # B x 197 x 768
    text = build_text_encoder(TextEncoderSpec(kind="open_clip"))
    t, mask = text(["the red mug", ""])                  # B x 77 x 512, B x 77 bool

Every encoder has ``fingerprint`` (sha256 of kind, config and weight bytes) to key feature
caches, and specs round-trip through plain dicts (:func:`spec_to_dict` / :func:`spec_from_dict`)
for exported model configs. Nothing downloads: missing pretrained weights raise
:class:`BackboneWeightsMissing` saying what to fetch and where to put it.

Heavy libraries (open_clip, sentence-transformers) are imported only when an encoder of
that family is built.
"""

from __future__ import annotations

from lapp_model.backbones import clip_towers
from lapp_model.backbones.base import ImageEncoder, TextEncoder, hash_state_dict
from lapp_model.backbones.specs import (
    BackboneConfigError,
    BackboneError,
    BackboneLoadError,
    BackboneWeightsMissing,
    ImageEncoderSpec,
    TextEncoderSpec,
    spec_from_dict,
    spec_to_dict,
)
from lapp_model.backbones.st_text import build_sentence_transformers_text
from lapp_model.backbones.weights import lapp_weights_dirs, resolve_open_clip_weights

__all__ = [
    "BackboneConfigError", "BackboneError", "BackboneLoadError", "BackboneWeightsMissing", "ImageEncoder",
    "ImageEncoderSpec", "TextEncoder", "TextEncoderSpec", "build_image_encoder", "build_text_encoder",
    "hash_state_dict", "lapp_weights_dirs", "resolve_open_clip_weights", "spec_from_dict", "spec_to_dict",
]


def build_image_encoder(spec: ImageEncoderSpec) -> ImageEncoder:
    """Build the image token encoder ``spec`` describes (local files only; see module doc)."""
    if not isinstance(spec, ImageEncoderSpec):
        raise BackboneConfigError(f"build_image_encoder expects an ImageEncoderSpec, got {type(spec).__name__} "
                                  f"(use spec_from_dict for a dict).")
    if spec.kind == "open_clip":
        return clip_towers.build_open_clip_image(spec)
    return clip_towers.build_scratch_image(spec)


def build_text_encoder(spec: TextEncoderSpec) -> TextEncoder:
    """Build the text token encoder ``spec`` describes (local files only; see module doc)."""
    if not isinstance(spec, TextEncoderSpec):
        raise BackboneConfigError(f"build_text_encoder expects a TextEncoderSpec, got {type(spec).__name__} "
                                  f"(use spec_from_dict for a dict).")
    if spec.kind == "sentence_transformers":
        return build_sentence_transformers_text(spec)
    if spec.kind == "open_clip":
        return clip_towers.build_open_clip_text(spec)
    return clip_towers.build_scratch_text(spec)
