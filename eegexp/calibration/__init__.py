"""Hand-eye calibration (paper 2.1): checkerboard poses, QR24 and the solvers to compare it with."""

from .board import BoardPose, board_corners, board_pose, detect_corners
from .methods import METHODS, held_out_errors, opencv_robot_world, refine_reprojection, solve
from .qr24 import CalibrationError, check_pairs, qr24

__all__ = [
    "METHODS", "BoardPose", "CalibrationError", "board_corners", "board_pose", "check_pairs",
    "detect_corners", "held_out_errors", "opencv_robot_world", "qr24", "refine_reprojection", "solve",
]
