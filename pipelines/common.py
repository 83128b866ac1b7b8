"""What every stage shares: config files, provenance, atomic small-file writes, argument types."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import yaml

from lapp_data.files import write_json_atomic  # noqa: F401  (re-exported: the stages import it from here)
from lapp_data.specs import SpecError


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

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
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SpecError(f"--config {path}: cannot read YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise SpecError(f"--config {path}: expected a mapping at the top level")
    return data


def int_at_least(minimum: int):
    """An argparse type: an integer >= ``minimum`` (argparse prints the one-line error and exits 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse
