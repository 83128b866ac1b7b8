"""``dvc exp run`` flags for a parameter preset: a YAML of ``params.yaml`` keys with other values.

    dvc exp run -n paper $(python -m pipelines.exp_preset params_paper.yaml)

DVC sets parameters one ``-S key=value`` at a time; a preset names a whole profile (the paper's
scale, a GPU) in one reviewed file instead. This prints one ``-S`` per leaf of the preset whose
value differs from ``params.yaml``, in the preset's order. Every key must already be a parameter
of ``params.yaml`` (a typo would otherwise become a new, unused parameter): an unknown key is an
error naming the preset file and the key.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import yaml

from lapp_data.cli import UserInputError, command_parser, user_errors
from lapp_data.specs import read_yaml, shown_name


def _leaves(tree: dict, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_leaves(value, f"{path}."))
        else:
            out[path] = value
    return out


def _load(path: Path) -> dict:
    data = read_yaml(path, "parameters file")
    if not isinstance(data, dict):
        raise UserInputError(f"{path}: expected a mapping of parameters")
    return data


def _literal(value: object) -> str:
    """A value as ``-S`` reads it (YAML scalars; lists and mappings in flow style)."""
    if isinstance(value, str):
        return value
    return json.dumps(value) if isinstance(value, (list, dict)) else yaml.safe_dump(value).split("\n")[0]


def preset_flags(preset: Path, base: Path = Path("params.yaml")) -> list[str]:
    known = _leaves(_load(base))
    flags = []
    for key, value in _leaves(_load(preset)).items():
        if key not in known:
            raise UserInputError(f"{preset}: {shown_name(key)}: not a parameter of {base}")
        if value != known[key]:
            flags += ["-S", f"{key}={_literal(value)}"]
    return flags


@user_errors
def main(argv: list[str] | None = None) -> int:
    parser = command_parser("pipelines.exp_preset", __doc__)
    parser.add_argument("preset", type=Path, help="a YAML of params.yaml keys, e.g. params_paper.yaml")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"), help="the pipeline's parameters")
    args = parser.parse_args(argv)
    sys.stdout.write(" ".join(shlex.quote(f) for f in preset_flags(args.preset, args.params)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
