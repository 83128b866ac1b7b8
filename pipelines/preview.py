"""A contact sheet of sampled, rendered scenes, to eyeball the sampler and the renderer.

    python -m pipelines.preview --seed 0 --scenes 6 --out preview.png [--split train] [--columns 3]

Scene ``i`` is sampled with seed ``SeedSequence([seed, i]).generate_state(1)[0]``. Each
tile is captioned with its scene seed and its objects in scene order ("0 red mug"). Next
to the PNG, ``<out>.json`` holds the arguments, the sampler config, every ``SceneSpec``
and each object's visible pixel count, so the sheet can be reproduced from it.

The stage overwrites only its own files: ``<out>.json`` must be absent or a sidecar this stage
wrote (a JSON object of exactly ``args``, ``sampler_config`` and ``scenes``), and an existing
``<out>`` must have such a sidecar beside it (the sidecar is written first, so a PNG of this
stage always has one). Anything else is refused in one line before a scene is rendered.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lapp_data.bounds import MAX_PREVIEW_SCENES
from lapp_data.cli import UserInputError, setup_logging, user_errors
from lapp_data.files import write_bytes_atomic, write_json_atomic
from lapp_data.splits import CATEGORY_RENDER_SPLIT, CATEGORY_SPLITS
from lapp_sim.depth_noise import DEPTH_NOISE_PRESETS, DepthNoiseConfig
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from pipelines.common import int_at_least

log = logging.getLogger("pipelines.preview")


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a preview made with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


SIDECAR_KEYS = frozenset({"args", "sampler_config", "scenes"})
"""The top-level keys of the sidecar ``main`` writes: what tells a sidecar of this stage from a user's JSON."""


def sidecar_path(out: Path) -> Path:
    """The JSON written beside the PNG ``out``."""
    return out.with_suffix(".json")


def is_preview_sidecar(path: Path) -> bool:
    """Whether ``path`` holds a sidecar as this stage writes it (recognised by its content, not its name)."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return (isinstance(record, dict) and set(record) == SIDECAR_KEYS and isinstance(record["args"], dict)
            and isinstance(record["scenes"], list))


def check_outputs_are_ours(out: Path) -> None:
    """Refuse before rendering when writing ``out`` or its sidecar would overwrite a file this stage did not write.

    ``x.json`` beside ``--out x.png`` is often the user's own file; it is replaced only when its
    content is a preview sidecar. An existing ``x.png`` is replaced only when such a sidecar is
    beside it, since the PNG itself carries no mark of its writer.
    """
    sidecar = sidecar_path(out)
    if sidecar == out:
        raise UserInputError(f"--out {out}: must not end in .json: the preview's sidecar {sidecar.name} is "
                             "written beside the PNG under that name")
    ours = sidecar.is_file() and is_preview_sidecar(sidecar)
    if (sidecar.exists() or sidecar.is_symlink()) and not ours:
        raise UserInputError(f"--out {out}: {sidecar} is not a preview sidecar written by pipelines.preview (a JSON "
                             f"object of {', '.join(sorted(SIDECAR_KEYS))}); refusing to overwrite it (move it away "
                             "or choose another --out)")
    if (out.exists() or out.is_symlink()) and not ours:
        raise UserInputError(f"--out {out}: exists without the sidecar {sidecar.name} pipelines.preview writes beside "
                             "it, so this stage did not write it; refusing to overwrite it (move it away or choose "
                             "another --out)")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pipelines.preview", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="base seed, >= 0 (default 0)")
    parser.add_argument("--scenes", type=int_at_least(1, MAX_PREVIEW_SCENES), default=6,
                        help="number of scenes (default 6)")
    parser.add_argument("--out", type=Path, default=Path("preview.png"), help="PNG to write (default preview.png)")
    parser.add_argument("--split", choices=CATEGORY_SPLITS, default="train",
                        help="object category split to sample from (default train)")
    parser.add_argument("--held-out-instances", action="store_true", help="draw held-out instance ids")
    parser.add_argument("--columns", type=int_at_least(1, MAX_PREVIEW_SCENES), default=2,
                        help="tiles per row (default 2; a tile is colour, depth, mask)")
    parser.add_argument("--depth-noise", choices=DEPTH_NOISE_PRESETS, default="d435",
                        help="noise model of the depth shown, as sim_render stores it (default d435)")
    parser.add_argument("-v", "--verbose", action="store_true")
    return parser.parse_args(argv)


@user_errors
def main(argv=None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    check_outputs_are_ours(args.out)
    # pybullet (world, render, episodes): imported on use, so --help and argument errors print no build time
    from lapp_sim.episodes import stored_depth
    from lapp_sim.preview_images import contact_sheet, object_labels, preview_tile
    from lapp_sim.render import episode_segmentation, render
    from lapp_sim.world import World

    config = SamplerConfig(category_split=args.split, split_name=CATEGORY_RENDER_SPLIT[args.split],
                           held_out_instances=args.held_out_instances)
    sampler = SceneSampler(config)
    noise = DepthNoiseConfig.preset(args.depth_noise)
    specs, renderings, depths, masks = [], [], [], []
    for index in tqdm(range(args.scenes), desc="preview", unit="scene"):
        spec = sampler.sample(scene_seed(args.seed, index))
        with World(spec) as world:
            rendering = render(world)
            masks.append(episode_segmentation(rendering.segmentation, rendering.object_ids, world.robot))
        depths.append(stored_depth(rendering.depth, spec.camera.far, noise, np.random.default_rng(spec.seed)))
        specs.append(spec)
        renderings.append(rendering)

    most = max(len(s.objects) for s in specs)
    tiles = [preview_tile(s, r, most, depth_mm=d, mask=m) for s, r, d, m in zip(specs, renderings, depths, masks)]
    sheet = contact_sheet(tiles, columns=args.columns)
    out = args.out
    sidecar = sidecar_path(out)
    record = {
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "sampler_config": dataclasses.asdict(config),
        "scenes": [{"index": i, "seed": s.seed, "objects": object_labels(s),
                    "object_pixel_counts": r.object_pixel_counts(), "spec": s.to_dict()}
                   for i, (s, r) in enumerate(zip(specs, renderings))],
    }
    check_outputs_are_ours(out)  # again: rendering took a while, and someone may have put a file there meanwhile
    write_json_atomic(sidecar, record, indent=1)  # first: a PNG of this stage always has its sidecar beside it
    png = io.BytesIO()
    sheet.save(png, format="PNG")
    write_bytes_atomic(out, png.getvalue())

    hidden = [(s.seed, label) for s, r in zip(specs, renderings)
              for label, n in zip(object_labels(s), r.object_pixel_counts()) if n == 0]
    if hidden:
        log.warning("%d objects not visible in their rendering: %s", len(hidden), hidden)
    log.info("wrote %s and %s (%d scenes)", out, sidecar, len(specs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
