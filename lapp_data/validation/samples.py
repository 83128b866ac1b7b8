"""The samples rows: their joins to states and images, and their labels recomputed.

Every sample must find its scene, state and image; ``allowed`` and ``n_conditioned`` are
recomputed from the prompt text under the vocabulary (parsed once per text), and ``y`` /
``y_l`` from the state's collision flags and that allowed set, vectorised over the rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from lapp_data import columns
from lapp_data.language import PromptError, Vocabulary, allowed_objects, parse_prompt
from lapp_data.shard_schema import PROMPT_KINDS
from lapp_data.validation.counts import Tally
from lapp_data.validation.manifest_checks import Shard
from lapp_data.validation.report import ValidationReport
from lapp_data.validation.rows import Images, Scenes, States


class Prompts:
    """Each (scene, prompt text)'s allowed objects under the vocabulary, parsed once per text."""

    def __init__(self, vocab: Vocabulary, scenes: Scenes):
        self.vocab, self.scenes = vocab, scenes
        self.parsed: dict[str, tuple | str] = {}

    def allowed(self, scene: int, text: str) -> tuple[int, ...] | str:
        """The allowed object indices, or why the prompt does not parse."""
        if text not in self.parsed:
            try:
                self.parsed[text] = parse_prompt(text, self.vocab)
            except PromptError as exc:
                self.parsed[text] = str(exc)
        items = self.parsed[text]
        if isinstance(items, str):
            return items
        return allowed_objects(items, self.scenes.categories[scene], self.scenes.colours[scene])


@dataclass
class _Expected:
    """The allowed set every sample's prompt gives, as groups of (scene, prompt) rows."""

    group: np.ndarray
    """Each row's group, -1 for rows of an unknown scene."""
    error: np.ndarray
    """Per group: the prompt does not parse."""
    messages: list[str]
    lengths: np.ndarray
    starts: np.ndarray
    values: np.ndarray
    texts: list[str]


def _expected_allowed(table: pa.Table, scene: np.ndarray, prompts: Prompts) -> _Expected:
    code, texts = columns.codes(table, "prompt")
    known = np.flatnonzero(scene >= 0)
    _, first, inverse = np.unique(scene[known] * max(len(texts), 1) + code[known], return_index=True,
                                     return_inverse=True)
    group = np.full(len(scene), -1, dtype=np.int64)
    group[known] = inverse.reshape(-1)
    results = [prompts.allowed(int(scene[known[i]]), texts[code[known[i]]]) for i in first]
    error = np.array([isinstance(r, str) for r in results], dtype=bool)
    allowed = [() if isinstance(r, str) else r for r in results]
    lengths = np.array([len(a) for a in allowed], dtype=np.int64)
    return _Expected(group=group, error=error, messages=[r if isinstance(r, str) else "" for r in results],
                     lengths=lengths, starts=columns.offsets(lengths)[:-1],
                     values=np.array([v for a in allowed for v in a], dtype=np.int64),
                     texts=[texts[code[known[i]]] for i in first])


def check_samples(shard: Shard, table: pa.Table, scenes: Scenes, images: Images, states: States,
                   prompts: Prompts, report: ValidationReport, tally: Tally) -> None:
    name = shard.name
    scene = scenes.index_of(table, shard, report)
    scene_ids = columns.combined(table, "scene_id")
    state_id = columns.as_numpy(table, "state_id").astype(np.int64)
    image_id = columns.as_numpy(table, "image_id").astype(np.int64)
    state = states.index.rows(scene, state_id)
    report.error_rows(np.flatnonzero((scene >= 0) & (state < 0)), lambda r: f"{name} row {r}: state "
                      f"({scene_ids[r].as_py()}, {state_id[r]}) not in the states table")
    image = images.index.rows(scene, image_id)
    report.error_rows(np.flatnonzero((scene >= 0) & (image < 0)), lambda r: f"{name} row {r}: image "
                      f"({scene_ids[r].as_py()}, {image_id[r]}) not in the images table")

    expected = _expected_allowed(table, scene, prompts)
    group = expected.group
    parsed = (group >= 0) & ~expected.error[np.maximum(group, 0)]
    report.error_rows(np.flatnonzero((group >= 0) & ~parsed),
                      lambda r: f"{name} row {r}: prompt: {expected.messages[group[r]]}")
    _check_allowed(name, table, group, parsed, expected, report)

    # y / y_l from the state's flags and the prompt's allowed set, where the state matches its scene
    usable = np.flatnonzero(parsed & (state >= 0))
    usable = usable[(states.n_flags[state[usable]] == scenes.n_objects[scene[usable]])
                    & scenes.lists_agree[scene[usable]]]
    owner, position = columns.expand(expected.lengths[group[usable]], expected.starts[group[usable]])
    flag_at = states.offsets[state[usable[owner]]] + expected.values[position]
    allowed_hits = np.bincount(owner, weights=states.flags[flag_at], minlength=len(usable)).astype(np.int64)
    table_hit = states.table_collision[state[usable]]
    recomputed = {"y": (states.hits[state[usable]] > 0) | table_hit,
                  "y_l": (states.hits[state[usable]] - allowed_hits > 0) | table_hit}
    stored = {key: columns.as_numpy(table, key).astype(bool) for key in recomputed}
    for key, values in recomputed.items():
        _report_labels(name, key, usable[stored[key][usable] != values], stored[key], report)

    kind, kind_names = columns.codes(table, "prompt_kind")
    unknown_kind = np.array([k not in PROMPT_KINDS for k in kind_names], dtype=bool)
    report.error_rows(np.flatnonzero(unknown_kind[kind]),
                      lambda r: f"{name} row {r}: prompt_kind {kind_names[kind[r]]!r} is not one of "
                                f"{', '.join(PROMPT_KINDS)}")
    known = scene >= 0
    n_conditioned = columns.as_numpy(table, "n_conditioned").astype(np.int64)
    tally.add(scenes.split_code[scene[known]], n_conditioned[known], kind[known], kind_names, stored["y"][known],
              stored["y_l"][known])


def _report_labels(name: str, key: str, wrong: np.ndarray, stored: np.ndarray, report: ValidationReport) -> None:
    report.error_rows(wrong, lambda r: f"{name} row {r}: {key} = {stored[r]}, recomputed {not stored[r]}")


def _check_allowed(name: str, table: pa.Table, group: np.ndarray, parsed: np.ndarray, expected: _Expected,
                   report: ValidationReport) -> None:
    """``allowed`` is what the prompt allows in its scene, and ``n_conditioned`` is its size."""
    lengths, values = columns.list_column(table, "allowed")
    n_conditioned = columns.as_numpy(table, "n_conditioned").astype(np.int64)
    report.error_rows(np.flatnonzero(n_conditioned != lengths),
                      lambda r: f"{name} row {r}: n_conditioned {n_conditioned[r]} != len(allowed) {lengths[r]}")
    rows = np.flatnonzero(parsed)
    same_length = rows[lengths[rows] == expected.lengths[group[rows]]]
    owner, want = columns.expand(lengths[same_length], expected.starts[group[same_length]])
    _, have = columns.expand(lengths[same_length], columns.offsets(lengths)[same_length])
    differ = np.zeros(len(lengths), dtype=bool)
    differ[rows[lengths[rows] != expected.lengths[group[rows]]]] = True
    differ[same_length[owner[values[have] != expected.values[want]]]] = True
    starts = columns.offsets(lengths)

    def message(r: int) -> str:
        g = group[r]
        allows = expected.values[expected.starts[g]:expected.starts[g] + expected.lengths[g]].tolist()
        return (f"{name} row {r}: allowed {values[starts[r]:starts[r + 1]].tolist()} but prompt "
                f"{expected.texts[g]!r} allows {allows}")

    report.error_rows(np.flatnonzero(differ), message)
