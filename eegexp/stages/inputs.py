"""What the label stages read alike (labels, phantom, label_quality): the inputs of the label transfer (the
calibration, the reference annotation and the session it was made on), read through the artifact readers
and handed over as data. (The runtime a trained network runs under is :mod:`.runtime`'s: apart, so that
the label stages' code does not include the networks'.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifacts import capture as cap
from ..artifacts.annotations import read_reference
from ..artifacts.calibration import read_handeye
from ..core.data import SessionFrames
from ..labels.transfer import Reference, prepare_reference


def transfer_inputs(handeye: str | Path, reference: str | Path, reference_capture_dir: str | Path, names: list[str],
                    workspace_center_R) -> tuple[np.ndarray, Reference, np.ndarray, SessionFrames]:
    """``T_R_K`` (the calibration, which must see the workspace), the reference annotation in the cap's
    order carried to its reference frame, that frame's flange pose, and the reference session."""
    T_R_K, _ = read_handeye(handeye)
    session = cap.session_frames(reference_capture_dir)
    ref, T_R_EF_ref = prepare_reference(T_R_K, read_reference(reference, names), session, str(reference),
                                        workspace_center_R, str(handeye))
    return T_R_K, ref, T_R_EF_ref, session
