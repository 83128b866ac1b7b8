"""Every package is pinned in constraints.txt, and the environment the tests run in is the pinned one.

A dataset's bytes depend on more than the project's code: zstandard's libzstd compresses the
episodes, Pillow and numpy encode and draw the images. Unpinned, a fresh clone installs whatever the
registry has that day, and the same commit and seed made other bytes than the committed dvc.lock
(issue 25: found when a new machine's install picked up newer versions). So every requirement of
pyproject.toml, and everything they pull in, is pinned with ``==``, and a drifted environment fails here
before it can record a lock.
"""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MARKER = "# --- below: pinned by make constraints ---"


def _name(requirement: str) -> str:
    """The normalised distribution name of a requirement string (``"jsonargparse[signatures]>=4.30"``)."""
    return re.sub(r"[-_.]+", "-", re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement).group(1)).lower()


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"constraints.txt: {line!r} is not pinned with =="
            pins[_name(name)] = version.strip()
    return pins


def _requirements() -> list[str]:
    """Every requirement of the project and of its extras, the project's own (``lapp[...]``) left out."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = [r for group in project.get("optional-dependencies", {}).values() for r in group]
    return [r for r in [*project["dependencies"], *extras] if _name(r) != _name(project["name"])]


def test_every_requirement_of_the_project_is_pinned():
    pins = _pins()
    unpinned = sorted({_name(r) for r in _requirements()} - set(pins))
    assert not unpinned, f"constraints.txt pins none of {unpinned}: run `make constraints`"
    assert MARKER in (ROOT / "constraints.txt").read_text(), "make constraints keeps the lines above this marker"


def test_the_installed_packages_are_the_pinned_versions():
    drifted = []
    for name, version in _pins().items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue  # a platform's marker left it out (pyrealsense2 off Linux x86_64 and Windows)
        if installed.split("+", 1)[0] != version.split("+", 1)[0]:
            drifted.append(f"{name} {installed} (pinned {version})")
    assert not drifted, "installed versions differ from constraints.txt: " + ", ".join(drifted)
