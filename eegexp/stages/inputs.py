"""What the label stages read alike (labels, phantom, label_quality): the inputs of the label transfer (the
calibration, the reference annotation and the session it was made on), read through the artifact readers
and handed over as data. (The runtime a trained network runs under is :mod:`.runtime`'s: apart, so that
the label stages' code does not include the networks'.)"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..artifacts import capture as cap
from ..artifacts.annotations import read_reference
from ..artifacts.calibration import depth_offset_for, read_handeye
from ..calibration.depth import with_depth_offset
from ..core.data import SessionFrames
from ..labels.transfer import Reference, prepare_reference

log = logging.getLogger("eegexp.labels")


def transfer_inputs(handeye: str | Path, reference: str | Path, reference_capture_dir: str | Path, names: list[str],
                    workspace_center_R, depth_offset_mm: float | None = None
                    ) -> tuple[np.ndarray, Reference, np.ndarray, SessionFrames]:
    """``T_R_K`` (the calibration, which must see the workspace), the reference annotation in the cap's
    order carried to its reference frame, that frame's flange pose, and the reference session (its depth
    ``depth_offset_mm`` less: :func:`label_depth_offset`)."""
    T_R_K, _ = read_handeye(handeye)
    session = with_depth_offset(cap.session_frames(reference_capture_dir), depth_offset_mm)
    ref, T_R_EF_ref = prepare_reference(T_R_K, read_reference(reference, names), session, str(reference),
                                        workspace_center_R, str(handeye))
    return T_R_K, ref, T_R_EF_ref, session


def label_depth_offset(lc) -> float | None:
    """The depth offset the label stages take out (``labels.depth_offset``: the calibration's measured one,
    said in a line), else None."""
    if not lc.depth_offset:
        return None
    off = depth_offset_for(lc.handeye, "labels.depth_offset")
    log.info("depth: %+.2f mm taken out of every frame (the calibration's measured offset, labels.depth_offset)", off)
    return off
