"""The one registry of object categories, and the checks that keep it usable for language.

Prompts name objects by category name, synonym or description and are matched by whole
phrase, so a phrase that belonged to two categories would make a prompt ambiguous and its
label wrong. The registry therefore refuses to build unless every name and synonym
(lower-cased, stripped) is unique across all categories, and every description too.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Iterable

from lapp_data.language import CategoryTerms, Vocabulary
from lapp_data.splits import CATEGORY_SPLITS, CategorySplit
from lapp_sim.catalog.base import Category
from lapp_sim.catalog.meshes import mesh_categories, mug_variant
from lapp_sim.catalog.procedural import procedural_categories
from lapp_sim.catalog.ycb import ycb_categories

SPLITS: tuple[CategorySplit, ...] = CATEGORY_SPLITS

MIN_PHRASES = 2
"""Each category needs at least this many synonyms and this many descriptions."""


def _normalise(phrase: str) -> str:
    return phrase.strip().lower()


def check_categories(categories: Iterable[Category]) -> None:
    """Raise ``ValueError`` if names or phrases collide, or a category lacks phrases or a split."""
    owner: dict[str, str] = {}
    described: dict[str, str] = {}
    for cat in categories:
        if cat.split not in SPLITS:
            raise ValueError(f"Category {cat.name!r}.split: {cat.split!r} is not one of {SPLITS}")
        if len(cat.synonyms) < MIN_PHRASES or len(cat.descriptions) < MIN_PHRASES:
            raise ValueError(f"Category {cat.name!r}: needs >= {MIN_PHRASES} synonyms and descriptions")
        checks = ((owner, cat.all_names, "name/synonym"), (described, cat.descriptions, "description"))
        for table, phrases, what in checks:
            for phrase in phrases:
                key = _normalise(phrase)
                if not key:
                    raise ValueError(f"Category {cat.name!r}: empty {what}")
                if key in table:
                    raise ValueError(f"Category {cat.name!r}: {what} {phrase!r} already used by {table[key]!r}")
                table[key] = cat.name


def _with_mesh_mug(categories: list[Category]) -> list[Category]:
    """Give the procedural mug its pybullet_data mesh instances (see ``meshes.mug_variant``)."""
    out = []
    for cat in categories:
        if cat.name == "mug":
            cat = dataclasses.replace(cat, variant_for=partial(mug_variant, cat.build_fn, cat.size_range),
                                      source=f"{cat.source} + pybullet_data/objects/mug_col.obj (instance % 10 == 7)")
        out.append(cat)
    return out


def build_catalog() -> dict[str, Category]:
    categories = [*_with_mesh_mug(procedural_categories()), *mesh_categories(), *ycb_categories()]
    check_categories(categories)
    return {cat.name: cat for cat in categories}


CATALOG: dict[str, Category] = build_catalog()
"""Every category by name, in a fixed order: procedural, pybullet_data meshes, YCB twins."""


USER_CATEGORIES: dict[str, Category] = {}
"""A rig's own objects (``lapp_sim.user_objects``), registered when the rig file is read
(``lapp_sim.rig.load_rig``) so that the process that rendered, ingests, builds or plans a rig's
scenes knows their names and geometry. Empty unless a rig with mesh entries was read, so every
process without one sees exactly ``CATALOG`` (the same labels, vocabulary and bytes as before)."""


def register_user_categories(categories: Iterable[Category]) -> None:
    """Add a rig's own objects; one of the same name replaces the earlier (the rig read last wins).
    A name the catalog holds is refused by the rig before it gets here; checked again, as a bug."""
    for cat in categories:
        if cat.name in CATALOG:
            raise ValueError(f"user category {cat.name!r}: the catalog already holds a category of that name")
        USER_CATEGORIES[cat.name] = cat


def clear_user_categories() -> None:
    """Forget every registered rig object (tests that read several rigs in one process)."""
    USER_CATEGORIES.clear()


def all_categories() -> dict[str, Category]:
    """The catalog, then the registered rig objects, by name."""
    return {**CATALOG, **USER_CATEGORIES} if USER_CATEGORIES else CATALOG


def get_category(name: str) -> Category:
    try:
        return CATALOG[name] if name in CATALOG else USER_CATEGORIES[name]
    except KeyError:
        raise ValueError(f"unknown category {name!r}; known: {', '.join(all_categories())}") from None


def categories_in_split(split: str) -> tuple[Category, ...]:
    """The catalog's categories of ``split`` (a rig's own objects are drawn from the rig, never by split)."""
    if split not in SPLITS:
        raise ValueError(f"unknown category split {split!r}; expected one of {', '.join(SPLITS)}")
    return tuple(cat for cat in CATALOG.values() if cat.split == split)


def vocabulary():
    """The catalog's language, and the registered rig objects', as a ``lapp_data.language.Vocabulary``
    (for labels and prompts)."""
    return Vocabulary.build(CategoryTerms(c.name, tuple(c.synonyms), tuple(c.descriptions), c.split)
                            for c in all_categories().values())
