"""Language-conditioned path planning: collision functions, LAPP-TrajOpt, a sampling planner,
the reach/push tasks with their ground-truth success checks, Rerun logging and a CLI.

``python -m planning.run --help`` runs the tasks; see ``planning/README.md``. ``planning.plan(frame,
prompt, goal, model)`` plans on one frame of your own scene (``python -m planning.plan``, ``planning.scene_plan``).
"""

from planning.collision import (
                                CollisionFunction,
                                ConstraintValues,
                                GroundTruthCollision,
                                GroundTruthConfig,
                                LacoCollision,
                                allowed_for_prompt,
)

_SCENE_PLAN = ("JointGoal", "Plan", "PlanSettings", "PositionGoal")


def __getattr__(name: str):
    # on first use: planning.plan (the command's module, callable as the API) and its types pull in
    # TrajOpt, OMPL and TOPP-RA, which ``python -m planning.run`` does not need
    if name == "plan":
        import importlib  # lazy: planning.plan (TrajOpt, OMPL, TOPP-RA) only when asked for

        return importlib.import_module("planning.plan")
    if name in _SCENE_PLAN:
        from planning import scene_plan  # lazy: TrajOpt, OMPL, TOPP-RA only when asked for

        return getattr(scene_plan, name)
    raise AttributeError(f"module 'planning' has no attribute {name!r}")


__all__ = ["CollisionFunction", "ConstraintValues", "GroundTruthCollision", "GroundTruthConfig", "JointGoal",
           "LacoCollision", "Plan", "PlanSettings", "PositionGoal", "allowed_for_prompt", "plan"]
