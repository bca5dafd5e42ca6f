"""The settings of ``localize``, declared once: the schema of conf/ takes :class:`LocalizeSettings` as
``localize.method``'s section, so its defaults here are the config's and the stage app hands the
algorithm an instance of it."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.settings import setting

SEEDS = ("predictions", "flange")
VIEW_TESTS = ("surface", "all")


@dataclass
class LocalizeSettings:
    """``localize.method``: frames registered to each other from their depth and colour, each frame's
    electrodes brought into the reference frame and fused."""

    # a network's electrodes put on the domes each frame shows: its light blobs within crop_margin_mm of the
    # predictions, the predicted constellation fitted rigidly and matched one to one, at most snap_mm apart
    # once fitted (3D: a network's 17-35 mm become the blobs' 3 mm); a view without a match is none
    snap: bool = setting(True)
    snap_mm: float = setting(25.0, gt=0)
    blob_whiteness: float = setting(0.85, ge=0, le=1)  # min over max colour channel (light electrodes, blue cap)
    blob_pixels: list[int] = setting([3, 400], len=2)  # a blob's area (px), least and most
    seed: str = setting("predictions", choices=SEEDS)  # predictions: each frame's electrodes fitted rigidly to
    #                                                  the reference frame's; flange: the robot's poses (a rig's)
    voxel_mm: float = setting(2.5, gt=0)  # each frame's cloud, voxel-averaged
    crop_margin_mm: float = setting(25.0, ge=0)  # the head's crop: a sphere this far beyond the farthest electrode
    max_correspondence_mm: float = setting(8.0, gt=0)
    robust_k_mm: float = setting(1.5, gt=0)  # Tukey's k
    max_iterations: int = setting(40, ge=1)
    colored: bool = setting(False)  # then colored ICP (the cap's texture); off: the colour's registration into
    #                                 the depth (the factory T_K_C) shifts it, 1.4 against 1.0 mm on the simulator
    colored_max_correspondence_mm: float = setting(5.0, gt=0)
    lambda_geometric: float = setting(0.9, ge=0, le=1)
    rounds: int = setting(2, ge=1)  # 1: register to the reference frame's cloud; 2+: then to a TSDF fusion
    fuse_voxel_mm: float = setting(1.5, gt=0)  # the fusion's grid
    sdf_trunc_mm: float = setting(5.0, gt=0)
    min_points: int = setting(300, ge=3)  # a frame's crop with fewer points: no_depth
    # a registration is accepted with this share of the frame's points matched, this share of the model's
    # camera-facing points matched, an inlier RMSE at most this, and within this of its seed
    min_fitness: float = setting(0.5, ge=0, le=1)
    min_coverage: float = setting(0.3, ge=0, le=1)
    max_rmse_mm: float = setting(3.0, gt=0)
    max_correction_mm: float = setting(40.0, gt=0)
    max_correction_deg: float = setting(25.0, gt=0)
    min_frames: int = setting(3, ge=1)  # fewer registered frames: an error
    # the fusion: a view of an electrode counts where the depth under it agrees with it (surface; all: every
    # prediction; a fiducial's always);
    # per electrode the median of its views, those within inlier_k robust standard deviations (at least
    # inlier_min_mm) of it kept, their mean
    views: str = setting("surface", choices=VIEW_TESTS)
    surface_mm: float = setting(12.0, gt=0)
    inlier_k: float = setting(3.0, gt=0)
    inlier_min_mm: float = setting(3.0, gt=0)
    min_views: int = setting(3, ge=1)  # fewer: an error naming the electrode
    depth_search_px: int = setting(3, ge=0)  # a 2D model's pixel: the depth within this many pixels
