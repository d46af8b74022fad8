"""The renderer's output is byte-identical for the same seed: checksums of a few frames of two courses,
taken from the renderer as it was before its textures and sensor degradations became modules of their
own (tellonav/sim/textures.py, tellonav/sim/sensor.py). A change that alters one pixel fails here."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from conftest import REPO

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.sim.render import Renderer, RenderOptions

CAMERA = load_camera(REPO / "config/cameras/tello.yaml")

# Body poses (x, y, z, yaw in degrees) inside each course's room, with markers in view.
POSES = {
    "rect13": [(0.0, -1.0, 1.0, 90.0), (0.3, 0.2, 0.5, 60.0), (-0.4, 1.5, 0.8, -120.0)],
    "walls": [(0.0, -2.0, 0.0, 90.0), (0.0, -1.6, 0.0, 0.0), (0.5, -1.0, -0.5, 200.0)],
}
# Every degradation on (and the geometry's defaults), and a plain sharp picture at another texture seed.
DEGRADED = RenderOptions(
    noise_sigma=3.0,
    blur_sigma_px=0.8,
    motion_blur_px=5.5,
    motion_blur_angle_deg=30.0,
    exposure_gain=1.3,
    exposure_offset=-6.0,
    vignetting=True,
    vignetting_strength=0.4,
)
PLAIN = RenderOptions(noise_sigma=0.0, supersample=3, background_scale=1, texture_seed=7)
EXPECTED = {
    ("rect13", "degraded"): ["5d8a87a4f3dd6685", "dafdc2a80eca676d", "aee0530699f2916a"],
    ("rect13", "plain"): ["dce55898d71dd934", "5dca6a84bae5f3e7", "252195b7e8f95053"],
    ("walls", "degraded"): ["c470dbf9ef0875fd", "254c21f2c23c98b2", "2f9a043f9e37b2d3"],
    ("walls", "plain"): ["852c36ab191272b7", "8f63090b82e46549", "15935f9f797bf58b"],
}


def _digests(course_name: str, options: RenderOptions, base: RenderOptions | None = None) -> list[str]:
    """Checksums of the course's frames rendered with ``options`` (by a renderer made with ``base`` and
    given ``options`` through ``with_options``, if ``base``)."""
    course = load_course(REPO / f"config/courses/{course_name}.yaml")
    renderer = Renderer(course, CAMERA, base or options)
    if base is not None:
        renderer = renderer.with_options(options)
    out = []
    for i, (x, y, z, yaw_deg) in enumerate(POSES[course_name]):
        world_T_body = Transform.from_rpy(0.02, -0.03, math.radians(yaw_deg), [x, y, z])
        image = renderer.render(world_T_body * CAMERA.body_T_cam, np.random.default_rng([11, i]))
        assert image.shape == (CAMERA.height, CAMERA.width, 3) and image.dtype == np.uint8
        out.append(hashlib.sha256(image.tobytes()).hexdigest()[:16])
    return out


@pytest.mark.parametrize("course_name,kind", sorted(EXPECTED))
def test_frames_are_byte_identical_to_the_recorded_checksums(course_name: str, kind: str) -> None:
    options = DEGRADED if kind == "degraded" else PLAIN
    assert _digests(course_name, options) == EXPECTED[(course_name, kind)]


def test_a_renderer_given_other_degradations_renders_what_a_new_one_would() -> None:
    # same geometry as DEGRADED: the textures and rays are shared, only the sensor is made again
    assert _digests("walls", DEGRADED, base=RenderOptions(noise_sigma=0.0)) == EXPECTED[("walls", "degraded")]
