"""The object catalog: every category a scene may contain, by name.

``CATALOG`` maps a category name to its ``Category`` (language, palette, size range, split,
and a deterministic ``build(instance)``). Sources, one module each:

- ``procedural``: toy-scale primitives for the paper's ShapeNet classes;
- ``meshes``: shapes shipped in pybullet_data (duck, teddy bear, soccer ball, lego brick,
  bunny, and the mesh instances of ``mug``);
- ``ycb``: fixed twins of the paper's real YCB objects.

A rig's own objects (mesh entries of a rig file's ``objects``, ``lapp_sim.user_objects``) join
them by name while a process works on that rig (``register_user_categories``, ``all_categories``).
"""

from lapp_sim.catalog.base import HELD_OUT_INSTANCE_START, Category
from lapp_sim.catalog.registry import (
    CATALOG, SPLITS, USER_CATEGORIES, all_categories, categories_in_split, clear_user_categories, get_category,
    register_user_categories, vocabulary,
)

__all__ = ["CATALOG", "HELD_OUT_INSTANCE_START", "SPLITS", "USER_CATEGORIES", "Category", "all_categories",
           "categories_in_split", "clear_user_categories", "get_category", "register_user_categories", "vocabulary"]
