# Replay: sessions recorded earlier (by eegexp or any tool writing the artifact layout:
# frames/*.png, frames.csv, camera.json) enter the pipeline as if captured now.
#   snakemake --cores 2 --config rig=replay replay_dir=/data/old/capture
# replay_dir holds calib/, train/ and test/ (or is one session folder itself).
backend: replay
camera:
  preset: kinect_v2
  filter_occlusions: true
  device: replay
  replay_dir: ${replay_dir}   # the top-level replay_dir (a camera.device=replay)
limits:                      # replayed poses are checked against the envelope too
  workspace:
    center: [250.0, 0.0, 150.0]
    size: [520.0, 520.0, 320.0]
  orientation:
    nominal_rotvec: [0.0, 0.0, 0.0]
    limits_deg: [30.0, 30.0, 40.0]
