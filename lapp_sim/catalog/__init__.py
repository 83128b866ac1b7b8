"""The object catalog: every category a scene may contain, by name.

``CATALOG`` maps a category name to its ``Category`` (language, palette, size range, split,
and a deterministic ``build(instance)``). Sources, one module each:

- ``procedural``: toy-scale primitives for the paper's ShapeNet classes;
- ``meshes``: shapes shipped in pybullet_data (duck, teddy bear, soccer ball, lego brick,
  bunny, and the mesh instances of ``mug``);
- ``ycb``: fixed twins of the paper's real YCB objects.
"""

from lapp_sim.catalog.base import HELD_OUT_INSTANCE_START, Category
from lapp_sim.catalog.registry import CATALOG, SPLITS, categories_in_split, get_category, vocabulary

__all__ = ["CATALOG", "HELD_OUT_INSTANCE_START", "SPLITS", "Category", "categories_in_split", "get_category",
           "vocabulary"]
