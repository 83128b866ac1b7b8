"""What the planners do with a name LACO was never trained on: refuse the push, leave it out of a reach.

A phrase that matches no trained name well (``lapp_model.grounding_report`` flags it: its match is
under ``UNKNOWN_NAME_THRESHOLD``) still snaps onto the model's vocabulary, and the model then
allows whatever that is: "mug" mostly becomes "bottle". Planning on that is a guess the user never
sees. So, unless the user says ``allow_unknown``:

- a **push** (contact with the named object is the goal) is refused, status :data:`UNKNOWN_NAME`,
  the message naming the phrase and its nearest trained names; nothing is planned;
- anything else (a reach that may touch the named object) is planned as if the flagged phrases
  were not in the prompt (nothing they name is allowed), and says so: the arm goes around an
  object it cannot recognise rather than through whatever the name snapped to.

An RGB model has no vocabulary to match against (its report has no match scores): nothing is
flagged and its prompts are planned as given.
"""

from __future__ import annotations

from dataclasses import dataclass

import lapp_model
from lapp_sim.catalog import vocabulary

UNKNOWN_NAME = "unknown_name"
"""The status of a plan refused because its target's name matches no trained name."""


@dataclass(frozen=True)
class NameScreen:
    """A prompt screened against one model's vocabulary on one frame."""

    prompt: str
    """What LACO is to be conditioned on: the prompt without its flagged phrases (unless allowed)."""
    flagged: tuple[str, ...] = ()
    """The phrases that match no trained name well, in prompt order."""
    nearest: tuple[str, ...] = ()
    """For each flagged phrase, its nearest trained names in words (``'bottle' 0.64, snaps to bottle 0.81``)."""
    allowed_anyway: bool = False
    """The flagged phrases were kept because the caller allowed unknown names."""

    @property
    def dropped(self) -> tuple[str, ...]:
        """The phrases left out of the conditioned prompt."""
        return () if self.allowed_anyway else self.flagged

    def describe(self) -> str:
        """``'mug' matches no trained name well (nearest 'bottle' 0.64; snaps to bottle 0.81, can 0.12)``, per phrase."""
        return "; ".join(f"{phrase!r} matches no trained name well ({near})"
                         for phrase, near in zip(self.flagged, self.nearest))

    def refusal(self) -> str:
        """The one-line reason of a refused push."""
        return (f"{self.describe()}: refusing to push what it may not recognise "
                f"(allow unknown names to plan it anyway)")

    def note(self) -> str:
        """What happened to the flagged phrases of a planned prompt ('' when none was flagged)."""
        if not self.flagged:
            return ""
        if self.allowed_anyway:
            return f"{self.describe()}: planned with it all the same (unknown names allowed)"
        return f"{self.describe()}: planned as if nothing it names were allowed"

    def to_json(self) -> dict:
        return dict(prompt=self.prompt, flagged=list(self.flagged), dropped=list(self.dropped),
                    allowed_anyway=self.allowed_anyway, note=self.note())


def catalog_phrases() -> dict[str, tuple[str, ...]]:
    """Each catalog category's synonyms and descriptions: the known phrases of a model's trained names
    (what ``lapp_model.UNKNOWN_NAME_THRESHOLD`` was measured with)."""
    return {name: (*terms.synonyms, *terms.descriptions) for name, terms in vocabulary().terms.items()}


def screen_frame_prompt(model, frame, prompt: str, allow_unknown: bool = False) -> tuple[NameScreen, object]:
    """(screen, grounding report) of ``prompt`` for a loaded ``model`` on ``frame``."""
    report = lapp_model.grounding_report(model, frame, prompt, known_phrases=catalog_phrases())
    return screen_prompt(report, allow_unknown), report


def _nearest(grounding) -> str:
    parts = []
    if grounding.match_name is not None:
        parts.append(f"nearest {grounding.match_name!r} at {grounding.match_score:.2f}")
    if grounding.snaps_to:
        parts.append("snaps to " + ", ".join(f"{name} {weight:.2f}" for name, weight in grounding.snaps_to[:3]))
    return "; ".join(parts) or "no trained name near"


def screen_prompt(report, allow_unknown: bool = False) -> NameScreen:
    """Screen ``report``'s prompt (a ``GroundingReport``): see the module docstring."""
    flagged = [p for p in report.phrases if p.unknown]
    if not flagged:
        return NameScreen(report.prompt)
    kept = report.prompt if allow_unknown else ", ".join(p.phrase for p in report.phrases if not p.unknown)
    return NameScreen(kept, tuple(p.phrase for p in flagged), tuple(_nearest(p) for p in flagged), allow_unknown)


def refuses_push(screen: NameScreen) -> bool:
    """Whether a push on this prompt is refused: it names something flagged and unknown names are not
    allowed (a push's prompt names its target, and only its target)."""
    return bool(screen.flagged) and not screen.allowed_anyway


__all__ = ["UNKNOWN_NAME", "NameScreen", "catalog_phrases", "refuses_push", "screen_frame_prompt",
           "screen_prompt"]
