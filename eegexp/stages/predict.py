"""Predict: a trained ``model.pt`` on new frames -> electrode positions (mm in K and pixels).

``eegexp predict predict.model=results/tiny/runs/densenet121-rgbd-3d/model.pt predict.input=results/tiny/capture/test``
``eegexp predict predict.model=... predict.input=frames/000000_color.png``  (the depth PNG and camera.json beside it)
``eegexp predict predict.model=... predict.input=camera rig=ur_kinect``  (frames from the rig's camera)

Each frame goes through exactly what the training data went through (color registered into
the depth frame K, the model's crop and input size, its normalization). A 3D model's
positions are projected to pixels with the depth camera's intrinsics; a 2D model's pixels get
their 3D point from the depth there (NaN where there is no depth). Writes a CSV (frame,
electrode, u, v in px, x, y, z in mm in K) and prints the model's latency (batch 1, median
after a warm-up). ``predict.onnx=PATH`` also exports the network to ONNX and checks ONNX
Runtime against PyTorch on these frames.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts import runs
from ..artifacts.annotations import POINT_COLUMNS, write_points
from ..artifacts.layout import CaptureDir, predictions_csv
from ..capture.rig.hardware import make_camera
from ..core.camera import RGBDCamera
from ..core.errors import ArtifactError, ConfigError
from ..labels.transfer import points_at_pixels
from ..learn.data import crop_frame, model_window
from ..learn.inference import example_input, latency_ms, make_runner, predict_arrays
from ..learn.inputs import make_inputs
from ..learn.models import model_from_checkpoint, resolve_device
from ..learn.onnx import export_onnx, onnx_outputs
from . import CONF_PATH, run_app, run_stage
from .runtime import network_runtime

log = logging.getLogger("eegexp.predict")

def frames_from(pc: DictConfig, cfg: DictConfig) -> tuple[RGBDCamera, list[tuple[int, np.ndarray, np.ndarray]]]:
    """(camera model, [(frame id, color, depth), ...]) from ``predict.input``."""
    src = str(pc.input)
    if src == "camera":
        if cfg.rig.camera.device == "sim":
            raise ConfigError("predict.input=camera: the simulator's camera needs its robot; predict on a captured "
                              "session folder instead, or use rig=ur_kinect / rig=replay")
        cam = make_camera(cfg, cfg.session, time.monotonic())
        try:
            grabbed = [cam.grab() for _ in range(int(pc.n_frames))]
        finally:
            cam.close()
        return cam.model, [(i, f.color, f.depth) for i, f in enumerate(grabbed)]
    path = Path(src)
    if path.is_dir():
        if not CaptureDir(path).frames_csv.exists():
            raise ArtifactError(f"predict.input: {path} is not a capture session folder (no frames.csv)")
        ids = cap.frame_ids(path)
        if pc.frames is not None:
            missing = sorted(set(pc.frames) - set(ids))
            if missing:
                raise ConfigError(f"predict.frames: {missing} are not frames of {path}")
            ids = [int(i) for i in pc.frames]
        camera = cap.read_camera(path)
        return camera, [(i, cap.read_color(path, i, camera), cap.read_depth(path, i, camera)) for i in ids]
    if path.suffix.lower() == ".png":
        depth_path = Path(pc.depth) if pc.depth else path.with_name(path.name.replace("_color", "_depth"))
        cam_path = Path(pc.camera) if pc.camera else CaptureDir(path.parent.parent).camera_json
        for p, key in ((path, "predict.input"), (depth_path, "predict.depth"), (cam_path, "predict.camera")):
            if not p.exists():
                raise ArtifactError(f"{key}: {p} does not exist")
        try:
            fid = int(path.name.split("_")[0])
        except ValueError:
            fid = 0
        camera = cap.read_camera(cam_path)
        return camera, [(fid, cap.read_image(path, True, camera), cap.read_image(depth_path, False, camera))]
    raise ConfigError(f"predict.input: {src!r} is neither a session folder, a color PNG nor 'camera'")


def predict(cfg: DictConfig, progress: bool = True) -> Path:
    pc = cfg.predict
    if not pc.model:
        raise ConfigError("predict.model: the model.pt of a trained run is needed (results/E/runs/<run>/model.pt)")
    device = resolve_device(cfg.train.device)
    ck = runs.read_model(pc.model)
    model = model_from_checkpoint(ck, device)
    camera, frames = frames_from(pc, cfg)
    window = model_window(ck, camera.depth, "predict.input")
    size = tuple(ck["input_size"])
    norm, modality, target = ck["norm"], ck["modality"], ck["target"]
    names = ck["electrodes"]
    crops = [crop_frame(c, d, camera, window.box, size) for _, c, d in frames]
    rgb = np.stack([c for c, _ in crops])
    dep = np.stack([d for _, d in crops])
    ds = {"rgb": rgb, "depth": dep}
    runtime, why, calib = network_runtime(pc.runtime, model, ck, pc.model, "predict.runtime", pc.calibration_dataset_dir,
                                          int(pc.calibration_frames), len(rgb)) if device.type == "cpu" \
        else ("torch" if pc.runtime == "auto" else pc.runtime, f"on {device}", None)
    runner = make_runner(model, runtime, device, example_input(ck), calib)
    t0 = time.perf_counter()
    pred = predict_arrays(runner, ck, ds, device)  # evaluate's own inference and de-standardization, in batches
    fps = len(frames) / max(time.perf_counter() - t0, 1e-9)
    ms = latency_ms(runner, ck, ds, device, int(cfg.evaluate.latency_runs))
    rows = []
    for (fid, _, depth), p in zip(frames, pred):
        if target == "2d":
            uv = window.from_crop(p)
            xyz = points_at_pixels(depth, camera.depth, uv, int(cfg.labels.depth_search_px))
        else:
            xyz, uv = p, camera.depth.project(p)
        rows += [{"frame": fid, "electrode": n, "u": uv[i, 0], "v": uv[i, 1], "x": xyz[i, 0], "y": xyz[i, 1],
                  "z": xyz[i, 2]} for i, n in enumerate(names)]
    df = pd.DataFrame(rows, columns=POINT_COLUMNS)
    out = Path(pc.out) if pc.out else predictions_csv(Path(cfg.out_dir))
    write_points(out, df)
    print(f"eegexp predict: {len(frames)} frame(s), {len(names)} electrodes, {Path(pc.model).parent.name} "
          f"({ck['arch']}, {modality}, {target}): {fps:.1f} frames/s in batches, {ms:.1f} ms/frame at batch 1 with "
          f"{runtime} ({why}) on "
          f"{runner.input_device} (batch 1, median) -> {out}")
    with pd.option_context("display.float_format", "{:.1f}".format, "display.width", 120):
        print(df[df["frame"] == df["frame"].iloc[0]].to_string(index=False))
    if pc.onnx:
        x = make_inputs(rgb[:1], dep[:1], modality, norm["input_mean"], norm["input_std"], torch.device("cpu"))
        path = export_onnx(model, x, Path(pc.onnx))
        xs = make_inputs(rgb, dep, modality, norm["input_mean"], norm["input_std"], torch.device("cpu")).numpy()
        with torch.no_grad():
            ref = model.cpu()(torch.from_numpy(xs)).numpy()
        diff = float(np.abs(onnx_outputs(path, xs) - ref).max())
        print(f"eegexp predict: ONNX model -> {path}; ONNX Runtime vs PyTorch: max |difference| {diff:.2e} "
              "(standardized outputs)")
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("predict", predict, cfg)


def main() -> None:
    run_app("predict", app)


if __name__ == "__main__":
    main()
