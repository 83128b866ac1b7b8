"""Checks a built dataset against its manifest and against the labelling rules.

Nothing is trusted. Everything ``manifest.json`` claims is recomputed from the shards: the
shard list is the set of files present (every table at every shard index, each a file inside
the dataset folder), checksums, row counts and the schema are re-read, the split of every
scene is derived again from its id and render split (``assign_split``), every count (scenes,
states, images, RGB-D images, images with segmentation, samples, per n_conditioned, per prompt
kind, collision rates) is recounted, and the episodes without a camera pose are listed again;
``allowed`` / ``y`` / ``y_l`` are recomputed from the state columns and the prompt text with
the same language rules that made them. Every sample must find its state and its image.
Each image's depth, segmentation, camera and capture configuration are checked as a model
would use them (``image_channels``), and the share of depth pixels with a reading is
summarised per split (``ValidationReport.depth_valid_fraction``).
A dataset that passes here can be trained on; every violation names the manifest field, or
the shard, the row and the field.

The per-row work is vectorised with pyarrow and numpy (a default dataset holds about a
million samples); Python loops run only per scene, per image (decoding its PNGs) and per
(scene, prompt).

``validate_dataset`` runs the checks in order, stopping where later ones would only repeat
an earlier violation: the manifest and its shard list (``manifest_checks``), each shard
file (``shard_files``), the scenes, images and states rows (``rows``), the samples and
their labels (``samples``), then the recount of the manifest's ``counts`` (``counts``);
violations collect in a ``ValidationReport`` (``report``).
"""

from __future__ import annotations

from pathlib import Path

from lapp_data.language import Vocabulary
from lapp_data.shard_schema import TABLES
from lapp_data.validation.counts import (
    COUNT_FIELDS,
    Tally,
    claimed_counts,
    compare,
    compare_episode_list,
    depth_valid_fraction,
    episodes_without_camera_pose,
)
from lapp_data.validation.manifest_checks import (
    ABSENT,
    check_shard_list,
    check_vocabulary,
    load_config,
    load_manifest,
)
from lapp_data.validation.report import MAX_REPORTED, ValidationReport
from lapp_data.validation.rows import read_images, read_scenes, read_states
from lapp_data.validation.samples import Prompts, check_samples
from lapp_data.validation.shard_files import check_file, read_checked


def validate_dataset(root: Path, vocab: Vocabulary) -> ValidationReport:
    root = Path(root)
    report = ValidationReport()
    card = load_manifest(root, report)
    if card is None:
        return report
    config = load_config(card, report)
    check_vocabulary(card, vocab, report)
    claimed = claimed_counts(card, report)
    before_files = report.n_errors
    listed = check_shard_list(root, card, report)
    if listed is None:
        return report
    for shard, entry in listed:
        check_file(shard, entry, report)
    if report.n_errors > before_files or not listed:
        return report  # the rows of a missing, foreign or changed file would only repeat the same error

    by_table = {name: sorted((s for s, _ in listed if s.table == name), key=lambda s: s.index) for name in TABLES}
    scenes = read_scenes(by_table["scenes"], config, report)
    if scenes is None:
        return report
    images = read_images(by_table["images"], scenes, report)
    if images is None:
        return report
    states = read_states(by_table["states"], scenes, report)
    if states is None:
        return report
    report.depth_valid_fraction = depth_valid_fraction(scenes, images)
    report.episodes_without_camera_pose = episodes_without_camera_pose(scenes, images)
    compare_episode_list(card.get("episodes_without_camera_pose", ABSENT), report.episodes_without_camera_pose,
                         "episodes_without_camera_pose", report)
    tally = Tally.start(scenes, images, states)
    prompts = Prompts(vocab, scenes)
    for shard in by_table["samples"]:
        table = read_checked(shard, report)
        if table is None:
            tally.complete = False
            continue
        check_samples(shard, table, scenes, images, states, prompts, report, tally)
    report.counts = tally.to_dict(scenes.split_names)
    if tally.complete and claimed is not None:
        for key in COUNT_FIELDS:
            if key in claimed:
                compare(claimed[key], report.counts[key], f"counts.{key}", report)
    return report


__all__ = ["MAX_REPORTED", "ValidationReport", "validate_dataset"]
