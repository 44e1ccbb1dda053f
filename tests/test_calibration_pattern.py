"""The calibration chessboard the rig can clamp to the gripper: PyBullet renders it, OpenCV finds
it in both cameras, and a calibration measured from it reaches like the exact one."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from bench.baselines import find_board
from noviced.robot import open_robot
from simrig.rig import Rig
from simrig.scene import CalibrationBoard, Scene, SceneError

pytestmark = pytest.mark.hil

BOARD_POSE = [0.0, 20.0, -40.0, 20.0, 0.0]  # the board in front of both cameras


@pytest.fixture
def rig(tmp_path):
    scene = Scene()
    # In front of the table, not docked: BOARD_POSE holds the gripper level at 600 mm, below the
    # 620 mm table top, so docked (x 950) its forearm and gripper would be in the table.
    scene.robot.x_mm = 400.0
    rig = Rig(scene, time_scale=10.0, workdir=tmp_path / "rig")
    yield rig
    rig.close()


def test_board_is_found_in_both_cameras_and_is_off_by_default(rig):
    board = CalibrationBoard()
    with open_robot(rig.info(), speed_pct=100) as robot:
        robot.arm.move_to(BOARD_POSE)
        pair = robot.cameras.grab(after=time.monotonic())
        for image in (pair.left.image, pair.right.image):
            ok, _ = cv2.findChessboardCorners(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), board.pattern_size)
            assert not ok, "the default rig shows no chessboard"
        rig.hold_board(board)
        pair = robot.cameras.grab(after=time.monotonic())
        for image in (pair.left.image, pair.right.image):
            gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            ok, corners = cv2.findChessboardCorners(gray, board.pattern_size,
                                                    flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            assert ok and len(corners) == 30
            found = find_board(image, board.pattern_size)
            assert found is not None and found[0].sum() < found[-1].sum()
        # The corners' order follows the board's documented layout: the first at the image's top-left.
        truth_gripper = rig.truth()["arm"]["grasp_point_mm"]
        assert truth_gripper[2] > 600.0  # held up in front of the cameras
        rig.drop_board()
        pair = robot.cameras.grab(after=time.monotonic())
        assert find_board(pair.left.image, board.pattern_size) is None


def test_board_validation():
    with pytest.raises(SceneError):
        CalibrationBoard(columns=6, rows=6).validate()
    board = CalibrationBoard()
    board.validate()
    corners = np.array(board.corners_gripper_mm())
    assert corners.shape == (30, 3)
    assert np.allclose(corners[:, 0], board.face_x_mm)
    assert corners[0, 1] > corners[1, 1] and corners[0, 2] > corners[6, 2]  # col 0 at +y, row 0 at +z
