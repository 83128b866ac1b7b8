"""Finding pretrained weights on local disk only: LAPP never downloads at run time.

open_clip's own ``create_model(name, pretrained=tag)`` would call the Hugging Face hub or
a release URL when the file is not cached; on an offline machine that either hangs on a
connect timeout or fails with an unhelpful error. So the loader resolves a tag to a
local file itself, by looking (in this order) at

1. ``$LAPP_WEIGHTS_DIR/open_clip/<model>/<tag>/`` (if the variable is set),
2. ``~/.cache/lapp/weights/open_clip/<model>/<tag>/``,
3. open_clip's caches: the Hugging Face hub cache (what ``hf download`` /
   ``huggingface-cli download`` fills) and ``~/.cache/clip/`` (open_clip's URL cache),

and raises :class:`BackboneWeightsMissing` with download instructions when none holds it.
The resolved file is then given to open_clip as a *path*, never as a tag.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lapp_model.backbones.specs import BackboneConfigError, BackboneWeightsMissing

#: Checkpoint file names looked for in a weights directory, best first (safetensors needs no unpickling).
CHECKPOINT_NAMES = (
    "open_clip_model.safetensors",
    "model.safetensors",
    "open_clip_pytorch_model.bin",
    "pytorch_model.bin",
    "open_clip_pytorch_model.pth",
    "model.pth",
    "model.pt",
)
_CHECKPOINT_SUFFIXES = (".safetensors", ".bin", ".pth", ".pt", ".ckpt")
_HF_FILENAMES = ("open_clip_model.safetensors", "open_clip_pytorch_model.bin")


def lapp_weights_dirs() -> list[Path]:
    """LAPP's own weight roots, checked before open_clip's caches: ``$LAPP_WEIGHTS_DIR`` then
    ``~/.cache/lapp/weights`` (read at call time so tests and users can point elsewhere)."""
    dirs = []
    env = os.environ.get("LAPP_WEIGHTS_DIR")
    if env:
        dirs.append(Path(env).expanduser())
    dirs.append(Path.home() / ".cache" / "lapp" / "weights")
    return dirs


def hf_hub_cache_dir() -> Path:
    """The Hugging Face hub cache open_clip's downloads land in, from the environment now."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    hf_home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return Path(hf_home).expanduser() / "hub"


def open_clip_url_cache_dir() -> Path:
    return Path("~/.cache/clip").expanduser()


def find_checkpoint_in_dir(directory: Path) -> Path | None:
    """The preferred checkpoint file in ``directory`` (see :data:`CHECKPOINT_NAMES`), else the
    only file with a checkpoint suffix, else None (several unnamed candidates are ambiguous)."""
    for name in CHECKPOINT_NAMES:
        if (directory / name).is_file():
            return directory / name
    others = sorted(p for p in directory.iterdir() if p.is_file() and p.suffix in _CHECKPOINT_SUFFIXES)
    return others[0] if len(others) == 1 else None


@dataclass(frozen=True)
class ResolvedWeights:
    """A local checkpoint and, when it came from a tag, open_clip's config for that tag
    (mean/std and whether the weights were trained with QuickGELU)."""

    path: Path
    tag: str | None
    tag_cfg: dict[str, Any] | None


def _looks_like_path(value: str) -> bool:
    return (os.sep in value or "/" in value or value.startswith(("~", "."))
            or value.endswith(_CHECKPOINT_SUFFIXES))


def resolve_open_clip_weights(model_name: str, pretrained: str) -> ResolvedWeights:
    """Map ``pretrained`` (a tag, a file or a directory) to a local checkpoint, or raise.

    Raises:
        BackboneWeightsMissing: a path that does not exist, or a tag with no local copy.
        BackboneConfigError: ``pretrained`` is neither an existing path nor a tag open_clip
            knows for ``model_name``, or asks for the hub (``hf-hub:``).
    """
    import open_clip  # heavy: open_clip, only when open_clip weights are resolved

    if pretrained.startswith("hf-hub:"):
        raise BackboneConfigError(
            f"pretrained={pretrained!r}: hub references are not resolved at run time (no network). Download the "
            f"repository's open_clip_model.safetensors and pass its local path as `pretrained`.")
    candidate = Path(pretrained).expanduser()
    if candidate.is_file():
        return ResolvedWeights(candidate, None, None)
    if candidate.is_dir():
        found = find_checkpoint_in_dir(candidate)
        if found is None:
            raise BackboneWeightsMissing(
                f"pretrained={pretrained!r} is a directory without a checkpoint: put one of {list(CHECKPOINT_NAMES)} "
                f"in it, or pass the checkpoint file itself.")
        return ResolvedWeights(found, None, None)
    tag_cfg = open_clip.get_pretrained_cfg(model_name, pretrained)
    if not tag_cfg:
        if _looks_like_path(pretrained):
            raise BackboneWeightsMissing(f"pretrained={pretrained!r}: no such file or directory.")
        tags = open_clip.list_pretrained_tags_by_model(model_name)
        raise BackboneConfigError(
            f"pretrained={pretrained!r} is neither an existing path nor an open_clip tag for model {model_name!r}; "
            f"known tags: {tags or 'none'}.")

    looked: list[str] = []
    for root in lapp_weights_dirs():
        directory = root / "open_clip" / model_name / pretrained
        looked.append(str(directory))
        if directory.is_dir():
            found = find_checkpoint_in_dir(directory)
            if found is not None:
                return ResolvedWeights(found, pretrained, dict(tag_cfg))
    hub = _hf_repo_and_file(tag_cfg)
    if hub is not None:
        repo_id, filenames = hub
        cached = _hf_cached_file(repo_id, filenames)
        looked.append(f"{hf_hub_cache_dir()} (Hugging Face cache, repo {repo_id})")
        if cached is not None:
            return ResolvedWeights(cached, pretrained, dict(tag_cfg))
    url = tag_cfg.get("url") or ""
    if url:
        target = open_clip_url_cache_dir() / os.path.basename(url)
        looked.append(str(target))
        if target.is_file():
            return ResolvedWeights(target, pretrained, dict(tag_cfg))
    raise BackboneWeightsMissing(missing_weights_message(model_name, pretrained, tag_cfg, looked))


def _hf_repo_and_file(tag_cfg: dict[str, Any]) -> tuple[str, tuple[str, ...]] | None:
    hub = tag_cfg.get("hf_hub") or ""
    if not hub:
        return None
    if hub.endswith("/"):  # open_clip's convention: 'org/repo/' = the repo's default weight files
        return hub.rstrip("/"), _HF_FILENAMES
    repo_id, filename = os.path.split(hub)
    return repo_id, (filename,)


def _hf_cached_file(repo_id: str, filenames: tuple[str, ...]) -> Path | None:
    """A file of ``repo_id`` already in the hub cache: a pure filesystem lookup, no request."""
    try:
        from huggingface_hub import try_to_load_from_cache  # optional: huggingface_hub, only for its cache
    except ImportError:  # huggingface_hub absent: nothing can be in its cache
        return None
    for filename in filenames:
        found = try_to_load_from_cache(repo_id, filename, cache_dir=str(hf_hub_cache_dir()))
        if isinstance(found, str) and os.path.isfile(found):
            return Path(found)
    return None


def missing_weights_message(model_name: str, tag: str, tag_cfg: dict[str, Any], looked: list[str]) -> str:
    """What to download, where to put it, and how to pass a path instead."""
    lines = [f"No local weights for open_clip model {model_name!r} pretrained={tag!r}, and LAPP does not download "
             f"at run time (nothing was requested from the network).", "Download, on a machine with internet:"]
    hub = _hf_repo_and_file(tag_cfg)
    first_name = _HF_FILENAMES[0]
    if hub is not None:
        repo_id, filenames = hub
        first_name = filenames[0]
        lines.append(f"  - https://huggingface.co/{repo_id}/resolve/main/{filenames[0]}   "
                     f"(Hugging Face repo {repo_id!r}; e.g. `hf download {repo_id} {filenames[0]} --local-dir DIR`)")
    url = tag_cfg.get("url") or ""
    if url:
        lines.append(f"  - or {url}")
        if hub is None:
            first_name = os.path.basename(url)
    target = lapp_weights_dirs()[0] / "open_clip" / model_name / tag / first_name
    lines += [
        "and put it at:",
        f"  - {target}   (LAPP's weights dir: $LAPP_WEIGHTS_DIR, default ~/.cache/lapp/weights, is checked first)",
        f"  - or in open_clip's caches: the Hugging Face hub cache {hf_hub_cache_dir()} (what `hf download {hub[0]}` "
        f"fills without --local-dir)" if hub is not None else
        f"  - or in open_clip's URL cache {open_clip_url_cache_dir()}",
        f"Or pass the file itself: pretrained='/path/to/{first_name}' (and quick_gelu="
        f"{bool(tag_cfg.get('quick_gelu', False))} to match these weights).",
        "Looked in: " + "; ".join(looked),
    ]
    return "\n".join(lines)
