"""The simulated world: a Franka Panda tabletop in MuJoCo, batched and as Gymnasium envs.

Names are loaded on first use (PEP 562), so that ``slim_core.safety`` can import the
Panda's limits from ``slim_core.world.model`` without importing the world itself.
"""

from importlib import import_module

_EXPORTS = {
    "SceneSpec": "model",
    "build_model": "model",
    "scene_xml": "model",
    "PandaWorld": "world",
    "StepResult": "world",
    "WorldConfig": "world",
    "sample_cube_poses": "world",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'slim_core.world' has no attribute {name!r}")
    return getattr(import_module(f"slim_core.world.{_EXPORTS[name]}"), name)
