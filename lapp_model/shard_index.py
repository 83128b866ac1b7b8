"""The training view of a dataset: the shards' rows as flat numpy arrays.

Training and evaluation both need, per sample, which state, which image and which prompt
it pairs, and its labels. Reading those once into contiguous arrays (a few bytes a
sample) makes every later step an index operation; the encoded image bytes stay encoded
until a worker decodes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lapp_data.cli import UserInputError
from lapp_data.shard_schema import check_schema


class DatasetError(UserInputError, ValueError):
    """The shard directory is missing, incomplete or not a LAPP dataset."""


@dataclass
class ShardIndex:
    root: Path
    manifest: dict
    # per image
    image_scene: list[str]
    image_bytes: list[bytes]
    image_digest: list[str]
    # per state
    joints: np.ndarray  # S x 7 float32
    # per unique prompt text
    prompts: list[str]
    # per sample
    sample_state: np.ndarray  # int64 row into joints
    sample_image: np.ndarray  # int64 row into image lists
    sample_prompt: np.ndarray  # int64 row into prompts
    y: np.ndarray
    y_l: np.ndarray
    n_conditioned: np.ndarray
    prompt_kind: np.ndarray  # object array of str
    split: np.ndarray  # object array of str
    scene: np.ndarray  # object array of scene ids
    scene_json: dict[str, str]  # the SceneSpec JSON of every loaded scene

    def __len__(self) -> int:
        return len(self.y)

    def select(self, splits: Sequence[str] | None = None, kinds: Sequence[str] | None = None) -> np.ndarray:
        """Sample rows in the given splits (and prompt kinds)."""
        keep = np.ones(len(self), dtype=bool)
        if splits is not None:
            keep &= np.isin(self.split, list(splits))
        if kinds is not None:
            keep &= np.isin(self.prompt_kind, list(kinds))
        return np.flatnonzero(keep)

    @property
    def manifest_sha256(self) -> str:
        import hashlib

        return hashlib.sha256((self.root / "manifest.json").read_bytes()).hexdigest()


def _shard_entries(root: Path, manifest) -> list[dict]:
    """The manifest's ``shards`` list, each entry with a ``table`` and a ``path`` (else one clear error)."""
    where = root / "manifest.json"
    if not isinstance(manifest, dict):
        raise DatasetError(f"{where}: expected a JSON object, got {type(manifest).__name__}")
    entries = manifest.get("shards")
    if not isinstance(entries, list):
        raise DatasetError(f"{where}: field 'shards' must be a list of shard entries, got {type(entries).__name__}")
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not all(isinstance(entry.get(k), str) for k in ("table", "path")):
            raise DatasetError(f"{where}: shards[{i}] needs string fields 'table' and 'path'")
    return entries


def _tables(root: Path, manifest: dict, name: str):
    for entry in _shard_entries(root, manifest):
        if entry["table"] == name:
            path = root / entry["path"]
            if not path.exists():
                raise DatasetError(f"{path}: listed in the manifest but missing (run `dvc repro` or build_shards)")
            try:
                table = pq.read_table(path)
            except (OSError, pa.ArrowException) as exc:
                raise DatasetError(f"{path}: unreadable Parquet shard ({exc})") from exc
            check_schema(name, table.schema, path)
            yield table


def load_shard_index(root: Path | str, splits: Sequence[str] | None = None) -> ShardIndex:
    """Read a dataset's shards (optionally only some splits) into a ``ShardIndex``."""
    import hashlib

    root = Path(root)
    try:
        manifest = json.loads((root / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{root}/manifest.json: cannot read the dataset manifest ({exc})") from exc

    scene_split: dict[str, str] = {}
    scene_json: dict[str, str] = {}
    for table in _tables(root, manifest, "scenes"):
        ids = table.column("scene_id").to_pylist()
        scene_split.update(zip(ids, table.column("split").to_pylist()))
        scene_json.update(zip(ids, table.column("scene_json").to_pylist()))
    wanted = set(scene_split.values()) if splits is None else set(splits)
    scene_json = {k: v for k, v in scene_json.items() if scene_split[k] in wanted}

    image_row: dict[tuple[str, int], int] = {}
    image_scene, image_bytes, image_digest = [], [], []
    for table in _tables(root, manifest, "images"):
        for sid, iid, data in zip(table.column("scene_id").to_pylist(), table.column("image_id").to_pylist(),
                                  table.column("data").to_pylist()):
            if scene_split.get(sid) in wanted:
                image_row[(sid, iid)] = len(image_bytes)
                image_scene.append(sid)
                image_bytes.append(data)
                image_digest.append(hashlib.sha256(data).hexdigest())

    state_row: dict[tuple[str, int], int] = {}
    joints = []
    for table in _tables(root, manifest, "states"):
        sids = table.column("scene_id").to_pylist()
        keep = np.array([scene_split.get(s) in wanted for s in sids], dtype=bool)
        values = table.column("joints").combine_chunks().flatten().to_numpy().reshape(-1, 7)[keep]
        for sid, st in zip(np.asarray(sids, dtype=object)[keep], table.column("state_id").to_numpy()[keep]):
            state_row[(sid, int(st))] = len(state_row)
        joints.append(values.astype(np.float32))

    prompt_index: dict[str, int] = {}
    cols: dict[str, list] = {k: [] for k in ("state", "image", "prompt", "y", "y_l", "n", "kind", "split", "scene")}
    for table in _tables(root, manifest, "samples"):
        data = table.to_pydict()
        for sid, st, iid, prompt, kind, n, y, y_l in zip(data["scene_id"], data["state_id"], data["image_id"],
                                                         data["prompt"], data["prompt_kind"], data["n_conditioned"],
                                                         data["y"], data["y_l"]):
            split = scene_split.get(sid)
            if split not in wanted:
                continue
            try:
                cols["state"].append(state_row[(sid, st)])
                cols["image"].append(image_row[(sid, iid)])
            except KeyError as exc:
                raise DatasetError(f"{root}: sample of scene {sid} refers to missing state/image {exc}") from None
            cols["prompt"].append(prompt_index.setdefault(prompt, len(prompt_index)))
            cols["y"].append(y)
            cols["y_l"].append(y_l)
            cols["n"].append(n)
            cols["kind"].append(kind)
            cols["split"].append(split)
            cols["scene"].append(sid)
    if not cols["y"]:
        raise DatasetError(f"{root}: no samples in splits {sorted(wanted)}")
    return ShardIndex(
        root=root, manifest=manifest, image_scene=image_scene, image_bytes=image_bytes, image_digest=image_digest,
        joints=np.concatenate(joints) if joints else np.zeros((0, 7), np.float32), prompts=list(prompt_index),
        sample_state=np.asarray(cols["state"], dtype=np.int64), sample_image=np.asarray(cols["image"], dtype=np.int64),
        sample_prompt=np.asarray(cols["prompt"], dtype=np.int64), y=np.asarray(cols["y"], dtype=bool),
        y_l=np.asarray(cols["y_l"], dtype=bool), n_conditioned=np.asarray(cols["n"], dtype=np.int8),
        prompt_kind=np.asarray(cols["kind"], dtype=object), split=np.asarray(cols["split"], dtype=object),
        scene=np.asarray(cols["scene"], dtype=object), scene_json=scene_json)


def decode_image(data: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
