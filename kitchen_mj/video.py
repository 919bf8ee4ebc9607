"""Larger cameras for videos and pictures only (the agent never sees them)."""

from __future__ import annotations

import numpy as np

from kitchen_mj.rendering import make_renderer

import mujoco


class VideoCamera:
    """A renderer of `height` x `width` over a sim's model, showing the robot's body (group 4)."""

    def __init__(self, sim, height: int = 360, width: int = 480):
        self.sim = sim
        m = sim.model
        if m.vis.global_.offwidth < width or m.vis.global_.offheight < height:
            raise ValueError(f"video size {width}x{height} exceeds the offscreen buffer "
                             f"{m.vis.global_.offwidth}x{m.vis.global_.offheight} set in mjcf/common/options.xml")
        self.renderer = make_renderer(m, height, width)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = (1, 1, 1, 0, 1, 0)

    def render(self, camera: str = "over_shoulder") -> np.ndarray:
        self.renderer.update_scene(self.sim.data, camera=camera, scene_option=self.option)
        return self.renderer.render().copy()

    def close(self):
        self.renderer.close()
