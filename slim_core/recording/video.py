"""An MP4 of one world, rendered offscreen by MuJoCo (no display needed).

MuJoCo picks its OpenGL back-end from ``MUJOCO_GL`` when it is first imported: ``egl``
(headless, a GPU's or Mesa's software driver) or ``osmesa`` (software). ``use_offscreen_gl``
chooses EGL when nothing else was asked for and no display exists; call it before anything
imports mujoco. Frames go to ffmpeg through ``imageio-ffmpeg`` (H.264, one frame a control step).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

# Looking at the table and the cubes' start square from the front-left, a little above.
CAMERA = {"lookat": (0.45, 0.0, 0.15), "distance": 1.5, "azimuth": 145.0, "elevation": -25.0}


def use_offscreen_gl() -> str:
    """Set ``MUJOCO_GL`` to ``egl`` unless the user chose a back-end or a display exists; the back-end."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    return os.environ.get("MUJOCO_GL", "glfw")


class VideoWriter:
    """Renders world ``env`` of a ``PandaWorld`` into ``path`` at ``fps``; ``add_frame()`` after each step.

    Raises ValueError with one line on what to install when no OpenGL context can be made.
    """

    def __init__(self, world, path: str | Path, fps: float, env: int = 0, width: int = 640, height: int = 480) -> None:
        import imageio_ffmpeg
        import mujoco

        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"{self.path}: the video must be an .mp4 file")
        self.world, self.env = world, env
        self._data = mujoco.MjData(world.model)
        try:
            self._renderer = mujoco.Renderer(world.model, height=height, width=width)
        except Exception as error:  # each GL back-end raises its own kind
            reason = (str(error).splitlines() or [""])[0]
            raise ValueError(
                f"cannot render offscreen with MUJOCO_GL={os.environ.get('MUJOCO_GL', 'glfw')} "
                f"({type(error).__name__}: {reason}); install EGL (libegl1 libegl-mesa0 libgl1-mesa-dri, "
                "as scripts/setup.sh does) or OSMesa (libosmesa6, then MUJOCO_GL=osmesa)"
            ) from None
        self._camera = mujoco.MjvCamera()
        for name, value in CAMERA.items():
            setattr(self._camera, name, value)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._frames = imageio_ffmpeg.write_frames(
            str(self.path), (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24", quality=7, macro_block_size=16)
        self._frames.send(None)  # start ffmpeg
        self.frames = 0

    def add_frame(self) -> None:
        """Render the world's current state as the next frame."""
        import mujoco

        qpos, qvel, _ = self.world.physics_state()
        self._data.qpos[:], self._data.qvel[:] = qpos[self.env], qvel[self.env]
        mujoco.mj_forward(self.world.model, self._data)
        self._renderer.update_scene(self._data, camera=self._camera)
        self._frames.send(np.ascontiguousarray(self._renderer.render()))
        self.frames += 1

    def close(self) -> Path:
        self._frames.close()
        self._renderer.close()
        return self.path
