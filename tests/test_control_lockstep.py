"""Whole flights of the thesis courses in lock-step (simulated Tello, renderer, SLAM and controller in
one process, deterministic): the order of the markers and the landing judged from the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO
from flights import lockstep_pipeline

from control.config import load_control_config
from control.controller import Controller
from control.coursecheck import aligned_world_T_body, truth_alignments
from control.lockstep import LockstepOptions, fly_lockstep
from control.targets import load_target_table
from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.sim.drone import DroneConfig
from tellonav.sim.render import Renderer, RenderOptions

CAM = load_camera(REPO / "config/cameras/tello.yaml")
CONFIG = load_control_config(REPO / "config/control/thesis.yaml")


def fly(course_name: str, latency_s: float, seed: int):  # type: ignore[no-untyped-def]
    course = load_course(REPO / f"config/courses/{course_name}.yaml")
    table = load_target_table(REPO / "config/targets/thesis.yaml").with_course(course)
    pipeline = lockstep_pipeline(course, CAM)
    renderer = Renderer(course, CAM, RenderOptions(background_scale=4))
    rng = np.random.default_rng(seed)
    result = fly_lockstep(
        course, CAM, pipeline, Controller(CONFIG, table, CAM), lambda T: renderer.render(T, rng),
        LockstepOptions(video_latency_s=latency_s, seed=seed), DroneConfig(seed=seed),
    )  # fmt: skip
    return course, table, result


@pytest.mark.slow
def test_course_1_with_the_thesis_latency_is_flown_in_order_and_lands_at_the_end():
    course, table, r = fly("thesis1", 1.5, seed=3)
    assert r.summary.completed, r.summary.lines()
    assert r.summary.visited == course.ids
    assert abs(r.summary.latency_s - 1.5) < 0.1  # estimated in flight from yaw and height
    a = CONFIG.aligned
    order = truth_alignments(
        [T for _, T in r.truth],
        [t for t, _ in r.truth],
        course,
        table,
        CAM.body_T_cam,
        (a.x_m, a.y_m, a.z_m, a.yaw_rad),
    )
    assert [i for _, i in order] == list(course.ids)  # truly aligned to each, in course order
    # landed on the floor where the end marker's alignment puts the drone
    end = course.marker(course.ids[-1])
    spot = aligned_world_T_body(end.world_T_marker, table.target_for(end.marker_id), CAM.body_T_cam)
    assert r.landed_at is not None and r.landed_at.t[2] < 0.02
    assert np.linalg.norm(r.landed_at.t[:2] - spot.t[:2]) < 0.25
