"""Language-conditioned path planning: collision functions, LAPP-TrajOpt, a sampling planner,
the reach/push tasks with their ground-truth success checks, Rerun logging and a CLI.

``python -m planning.run --help`` runs the tasks; see ``planning/README.md``.
"""

from planning.collision import (
                                CollisionFunction,
                                ConstraintValues,
                                GroundTruthCollision,
                                GroundTruthConfig,
                                LacoCollision,
                                allowed_for_prompt,
)

__all__ = ["CollisionFunction", "ConstraintValues", "GroundTruthCollision", "GroundTruthConfig", "LacoCollision",
           "allowed_for_prompt"]
