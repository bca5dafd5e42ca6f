"""The settings of the label algorithms, each declared once: the schema of conf/ takes these dataclasses
as ``labels.refine``, ``labels.fused`` and ``labels.views``, so their defaults here are the config's and
the stage apps hand the algorithms instances of them. The paper's choices are the defaults (no
registration, the click, the nearest point's pixel); ``experiment=refined`` takes the best."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..core.settings import setting

REFINE_METHODS = ("none", "icp", "colored")
PHANTOM_MODELS = ("reference", "fused")


@dataclass
class RefineSettings:
    """``labels.refine``: each frame's cloud registered to a model of the phantom, starting from eq. (2)."""

    method: str = setting("none", choices=REFINE_METHODS)  # none: eq. (2) as in the paper; icp: point-to-plane
    #                                                         ICP, Tukey kernel; colored: then colored ICP
    model: str = setting("fused", choices=PHANTOM_MODELS)  # reference: the reference frame's cloud; fused: a TSDF
    #                                                         of many training frames (labels.fused)
    voxel_mm: float = setting(3.0, gt=0)  # the frame's cloud, voxel-averaged
    crop_margin_mm: float = setting(30.0, ge=0)  # the crop: a sphere this far beyond the farthest electrode
    max_correspondence_mm: float = setting(8.0, gt=0)
    robust_k_mm: float = setting(2.0, gt=0)  # Tukey's k
    max_iterations: int = setting(30, ge=1)
    colored_max_correspondence_mm: float = setting(4.0, gt=0)
    lambda_geometric: float = setting(0.9, ge=0, le=1)  # colored ICP's weight of geometry against color
    min_points: int = setting(300, ge=3)  # fewer cropped points: flagged no_depth
    # a fit is accepted only with this share of the frame's points matched, this share of the model's
    # camera-facing points matched (half out of view: flagged), an inlier RMSE at most this, and no
    # electrode moved farther or turned more than this from eq. (2)
    min_fitness: float = setting(0.6, ge=0, le=1)
    min_coverage: float = setting(0.6, ge=0, le=1)
    max_rmse_mm: float = setting(3.0, gt=0)
    max_correction_mm: float = setting(10.0, gt=0)
    max_correction_deg: float = setting(5.0, gt=0)


@dataclass
class FuseSettings:
    """``labels.fused`` (where ``labels.refine.model`` is fused): a TSDF fusion of training frames."""

    frames: int = setting(60, ge=1)  # training frames fused, evenly spaced
    voxel_mm: float = setting(1.5, gt=0)
    sdf_trunc_mm: float = setting(5.0, gt=0)
    rounds: int = setting(2, ge=1)  # fuse, register the frames to the fusion, fuse again at the registered poses
    model_voxel_mm: float = setting(2.0, gt=0)
    min_cos: float = setting(0.0, ge=0, le=1)  # a pixel is fused only where its surface faces the camera this
    #                                            well (0: every pixel; experiment=refined takes 0.5)


@dataclass
class ViewSettings:
    """``labels.views`` (where ``labels.electrodes`` is views): each electrode found in many frames."""

    per_electrode: int = setting(25, ge=1)  # each electrode's most face-on training frames
    min_cos: float = setting(0.8, ge=0, le=1)
    # an electrode fewer than min_views frames face at min_cos: its least grazing views, down to this
    # cosine (views.view_min_cos); null: such an electrode keeps its click
    fallback_min_cos: Optional[float] = setting(None, ge=0, le=1)
    search_mm: float = setting(9.0, gt=0)  # its blob: within this of the current estimate
    min_pixels: int = setting(4, ge=1)
    min_whiteness: float = setting(0.85, ge=0, le=1)  # min over max color channel (light electrodes, blue cap)
    inlier_mm: float = setting(2.0, gt=0)
    min_views: int = setting(3, ge=1)
    rounds: int = setting(2, ge=1)
    snap: bool = setting(True)  # then to the dome's apex on the fused surface (labels.refine.model fused)
