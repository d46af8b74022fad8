"""A short flight past the wall course rendered, H.264-encoded and logged as a live link would log it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from conftest import REPO

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.log.writer import FlightLogWriter
from tellonav.messages import AccessUnit
from tellonav.sim.encode import H264Encoder, is_keyframe
from tellonav.sim.render import Renderer, RenderOptions

FIRST_STAMP_NS = 1_000_000_000
FRAME_NS = 33_333_333  # 30 fps


FAST = RenderOptions(noise_sigma=2.0, supersample=1, background_scale=4, antialias_seams=False)  # ~2.5x faster


def render_walls_log(
    path: Path,
    frames: int = 45,
    frame_ns: int = FRAME_NS,
    seed: int = 5,
    options: RenderOptions = RenderOptions(noise_sigma=2.0),  # noqa: B008 - frozen
) -> list[Transform]:
    """Write ``frames`` pictures ``frame_ns`` apart to ``path`` (stamps from FIRST_STAMP_NS); the truths.

    The drone looks along +y at the wall markers 1, 2 and 3 (walls.yaml) while drifting sideways."""
    course = load_course(REPO / "config/courses/walls.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    renderer = Renderer(course, camera, options)
    encoder = H264Encoder(camera.width, camera.height, fps=30, keyframe_interval=15)
    rng = np.random.default_rng(seed)
    truths = []
    with FlightLogWriter.open(path) as log:
        for i in range(frames):
            world_T_body = Transform.from_rpy(0, 0, math.pi / 2, [0.3 * math.sin(i / 15), -2.2 + 0.01 * i, -0.1])
            truths.append(world_T_body)
            img = renderer.render(world_T_body * camera.body_T_cam, rng)
            stamp = FIRST_STAMP_NS + i * frame_ns
            for unit in encoder.encode(img):
                log.on_access_unit(AccessUnit(stamp, unit, is_keyframe(unit)))
    return truths
