"""What every stage shares: config files, provenance, atomic small-file writes, argument types."""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
from collections.abc import Iterable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from lapp_data.bounds import Bound
from lapp_data.files import remove_dead_leftovers
from lapp_data.files import write_json_atomic  # noqa: F401  (re-exported: the stages import it from here)
from lapp_data.specs import SpecError, read_yaml


def package_version() -> str:
    try:
        return version("lapp")
    except PackageNotFoundError:
        return "0.0.0+local"


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def producer_info(stage: str, config_sha: str, **extra: str) -> dict[str, str]:
    """Provenance written beside every output: which code and which config made it."""
    return {"package": "lapp", "version": package_version(), "stage": stage, "config_hash": config_sha,
            **{k: str(v) for k, v in extra.items()}}


def load_yaml_config(path: Path) -> dict:
    data = read_yaml(path, "YAML", name=f"--config {path}") or {}
    if not isinstance(data, dict):
        raise SpecError(f"--config {path}: expected a mapping at the top level")
    return data


def remove_leftovers(out: Path, patterns: Iterable[str], log: logging.Logger) -> None:
    """Delete what killed runs of a stage left in ``out``: the names matching ``patterns`` whose
    writer process is gone (``lapp_data.files.remove_dead_leftovers``; a live run's files, this
    one's included, are never touched), each logged to ``log``."""
    for pattern in patterns:
        for leftover in remove_dead_leftovers(out, pattern):
            log.info("removed %s, left by a killed run", leftover.name)


def int_at_least(minimum: int, at_most: Bound | None = None):
    """An argparse type: an integer >= ``minimum`` and, given ``at_most`` (a ``lapp_data.bounds`` bound:
    every count a flag sets has one), no larger than its limit; argparse prints the one-line error
    (``argument --scenes: 2000000 scenes is over the bound of ...``) and exits 2."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        if at_most is not None and value > at_most.limit:
            raise argparse.ArgumentTypeError(at_most.describe(value))
        return value

    return parse
