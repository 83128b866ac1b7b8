"""Checks a dataset directory against its manifest and the labelling rules.

    python -m pipelines.validate datasets/shards

Exits 0 when the dataset is sound, 1 with every violation (the manifest field, or the shard,
row and field) otherwise. ``--report`` also records, per split, the min / mean share of depth
pixels with a reading and the episodes without a camera pose. Everything the manifest claims is recomputed from the shards
(``lapp_data.validation``); a malformed manifest is a violation, never a traceback (``-v``
shows one for an unexpected error).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from lapp_data.cli import command_parser, setup_logging, user_errors
from lapp_data.files import write_json_atomic
from lapp_data.validation import validate_dataset
from lapp_sim.catalog import vocabulary
from lapp_sim.rig import read_rigs

log = logging.getLogger("pipelines.validate")


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = command_parser("pipelines.validate", __doc__)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--report", type=Path, help="also write the counts and violations as JSON (a DVC metric)")
    parser.add_argument("--rig", type=Path, action="append", default=[], metavar="RIG.yaml",
                        help="a rig file (configs/rigs/*.yaml) whose own objects (mesh entries, lapp_sim.user_objects) the dataset's build_shards was given: the same vocabulary; repeat for several (catalog-only rigs change nothing)")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of an error")
    args = parser.parse_args(argv)
    setup_logging(args.verbose, timestamps=False)
    read_rigs(args.rig)
    report = validate_dataset(args.dataset, vocabulary())
    for split, n in sorted(report.counts.get("scenes", {}).items()):
        by_n = report.counts["samples_by_n_conditioned"].get(split, {})
        log.info("%-22s %6d scenes %9d samples  by n_conditioned: %s", split, n, report.counts["samples"].get(split, 0),
                 ", ".join(f"{k}: {v}" for k, v in sorted(by_n.items(), key=lambda kv: int(kv[0]))))
        depth = report.depth_valid_fraction.get(split, {})
        if depth.get("images"):
            log.info("%-22s %6d of %d images RGB-D, %d with segmentation; depth pixels with a reading: min %.1f %%, "
                     "mean %.1f %%", "", report.counts["rgbd_images"].get(split, 0),
                     report.counts["images"].get(split, 0), report.counts["images_with_segmentation"].get(split, 0),
                     100 * depth["min"], 100 * depth["mean"])
    if args.report:
        write_json_atomic(args.report, {"valid": report.ok, "violations": report.n_errors, "errors": report.errors,
                                        "counts": report.counts, "depth_valid_fraction": report.depth_valid_fraction,
                                        "episodes_without_camera_pose": report.episodes_without_camera_pose})
    if not report.ok:
        for message in report.errors:
            log.error("%s", message)
        log.error("%s: %d violation(s)%s", args.dataset, report.n_errors,
                  "" if report.n_errors <= len(report.errors) else f" ({len(report.errors)} listed)")
        return 1
    log.info("%s: valid", args.dataset)
    return 0


if __name__ == "__main__":
    sys.exit(main())
