"""What every stage shares: config files, provenance, atomic small-file writes."""

from __future__ import annotations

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
