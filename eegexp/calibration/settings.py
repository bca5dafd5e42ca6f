"""The settings of the hand-eye calibration, declared once: the schema of conf/ takes
:class:`CalibrationSettings` as the ``calibration`` section (with the capture it reads), so these
defaults, the paper's (40 solving pairs, 10 held out), are the config's, and the calibrate stage hands
:func:`eegexp.calibration.session.calibrate_session` an instance of it."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..core.settings import setting

METHODS = ("qr24", "qr24_refine", "shah", "li")  # eegexp.calibration.methods; qr24_refine: QR24, then the
#                                                   corners' reprojection refined


@dataclass
class CheckerboardSettings:
    """``calibration.checkerboard``: the board on the flange (the simulator draws this one)."""

    inner_corners: list[int] = setting([8, 5], len=2, ge=2)  # one odd, one even: the board has a defined
    #                                                          origin (no 180 deg ambiguity; checked)
    square_mm: float = setting(40.0, gt=0)


@dataclass
class CalibrationSettings:
    """``calibration``: which board frames solve, which are held out, the methods and the one kept."""

    checkerboard: CheckerboardSettings = field(default_factory=CheckerboardSettings)
    n_solve: int = setting(40, ge=3)  # pairs that solve (paper 3: 40)
    n_eval: int = setting(10, ge=1)  # pairs held out to measure each method (paper 3: 10)
    max_reprojection_px: float = setting(1.0, gt=0)  # a frame whose PnP RMS is above this is dropped
    methods: list[str] = setting(list(METHODS), minlen=1, choices=METHODS)
    select: str = setting("best", choices=("best", *METHODS))  # the labels use this method's result: best
    #                                                             (lowest held-out error) or a method
