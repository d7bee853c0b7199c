"""Headless rendering for inspection: a Warp ray-cast chase camera and an animated-USD recorder."""

from sim.render.chase_camera import ChaseCamera, ChaseCameraCfg, depth_panel

__all__ = ["ChaseCamera", "ChaseCameraCfg", "depth_panel"]
