"""The simulated world: a Franka Panda tabletop in MuJoCo, batched and as Gymnasium envs."""

from slim_core.world.model import SceneSpec, build_model, scene_xml
from slim_core.world.world import PandaWorld, StepResult, WorldConfig, sample_cube_poses

__all__ = ["PandaWorld", "SceneSpec", "StepResult", "WorldConfig", "build_model", "sample_cube_poses", "scene_xml"]
