"""kitchen_mj: a MuJoCo kitchen for language-instructed, compositional embodied tasks.

``import kitchen_mj`` chooses a headless GL backend (MUJOCO_GL=egl unless set; osmesa when
only libOSMesa exists) and registers the gymnasium id ``kitchen_mj/Kitchen-v0``.
"""

from kitchen_mj import rendering  # noqa: F401  (must run before mujoco is imported)
from kitchen_mj.core import ENV_VERSION, KitchenCore, RewardConfig, check_action
from kitchen_mj.envs import make_vector_env
from kitchen_mj.sim import KitchenSim
from kitchen_mj.tasks import TASKS, TaskType, get_task
from kitchen_mj.world import (INTERACTIONS, MAX_VISIBLE, NAV_ACTIONS, NUM_ACTIONS, NUM_NAV, NUM_OBJECTS,
                              OBJECTS, ObjectSpec, action_index, describe_action, object_by_name)

import gymnasium

ENV_ID = "kitchen_mj/Kitchen-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="kitchen_mj.envs:KitchenEnv")

__all__ = [
    "ENV_ID", "ENV_VERSION", "INTERACTIONS", "MAX_VISIBLE", "NAV_ACTIONS", "NUM_ACTIONS", "NUM_NAV", "NUM_OBJECTS", "OBJECTS",
    "TASKS", "KitchenCore", "KitchenSim", "ObjectSpec", "RewardConfig", "TaskType", "action_index",
    "check_action", "describe_action", "get_task", "make_vector_env", "object_by_name",
]
