"""The rig's camera model under a moved mount (issue 13's camera translation): no rig needed."""

from __future__ import annotations

import numpy as np
import pytest

from simrig.camera_model import CameraModel
from simrig.scene import Scene


def test_a_moved_camera_sees_the_world_shifted_the_other_way_and_keeps_its_orientation():
    cam = CameraModel(Scene().cameras, "left")
    pose = (300.0, -20.0, 0.3)  # the platform anywhere: the move is in its own frame
    point = np.array([1500.0, 300.0, 650.0])
    rotation = cam.pose_world(pose)[1]
    cam.perturbation.moved_mm = (0.0, 40.0, 0.0)
    moved = cam.project(point, pose)
    assert np.allclose(cam.pose_world(pose)[1], rotation)
    cam.perturbation.moved_mm = (0.0, 0.0, 0.0)
    heading = pose[2]
    shifted = point - 40.0 * np.array([-np.sin(heading), np.cos(heading), 0.0])  # the platform's +y in the world
    assert moved == pytest.approx(cam.project(shifted, pose), abs=1e-9)
    assert moved != pytest.approx(cam.project(point, pose), abs=1.0)
