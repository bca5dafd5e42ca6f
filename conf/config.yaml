# eegexp configuration root. Every stage is a Hydra app composing this tree:
#   python -m eegexp.<stage> key=value ...
# Lengths are mm, rotations on disk are rotation vectors (rad), transforms map b -> a (T_a_b).
defaults:
  - eegexp_schema          # structured schema (eegexp/config.py): types and ranges
  - _self_
  - rig: sim
  - domains: null          # the simulator's appearance shifts (domains=subject: conf/domains/)
  - capture: default
  - calibration: default
  - labels: default
  - eeg_cap: sim_8ch       # the cap on the phantom: sim_8ch (the paper's 8) or biosemi32 (conf/eeg_cap/)
  - model: densenet121
  - modality: rgbd
  - target: 3d
  - train: paper
  - experiment: tiny       # tiny (laptop/CI) or paper (the paper's full study, GPU)
  - override hydra/job_logging: eegexp

experiment_name: default
seed: 0
session: train             # capture session a stage works on: calib, train, test (or one more of capture.sessions)
out_dir: ${eegexp_out_dir:${hydra:job.name}}   # the stage's output folder (Snakemake passes it)
run_name: ${model.arch}-${modality.name}-${target.name}   # a training run of the grid
weights_dir: null          # folder of local ImageNet weights, {timm name}.pth (README: Pretrained weights)
replay_dir: null           # rig=replay: the recorded sessions ({calib,train,test}/ in the artifact layout)

# the paper's grid: 2 architectures x 3 modalities x 2 targets = 12 runs
grid:
  archs: [densenet121, seresnext50]
  modalities: [rgb, rgbd, d]   # Table 1's row order
  targets: [2d, 3d]
  threads: 2               # CPU threads of each training and evaluation job (Snakemake's threads, torch's);
  #                          1 runs two of them side by side on 2 cores (experiment=tiny: its Python start
  #                          overlaps the other's work). On a GPU it only sets the CPU's share.

dataset:
  capture_dir: ${layout:capture,${session}}
  labels: ${layout:labels,${session}}
  train_labels: ${layout:labels,train}   # fixes the crop for every session
  split: null              # build a split of `splits` instead (Snakemake does): its sessions, the train split's crop
  splits:                  # the grid's data: train (the networks learn on it) and the splits they are tested on
    train: {sessions: [train]}
    test: {sessions: [test]}   # Table 1; experiment=heads adds splits of other phantoms (unseen: true)
  margin_px: 20            # around the training labels' extent (the paper gets 270 x 254)
  scale: 1.0               # input resolution relative to the crop (small experiments: < 1)

evaluate:
  model: null              # default: model.pt of the run folder (out_dir)
  dataset_dir: ${layout:dataset,test}
  manual: ${layout:manual}
  captures: ${layout:captures}  # on the simulator, the test frames' truth too: capture/{session}/truth/
  latency_runs: 20         # batch-1 inferences timed after a warm-up (median)
  runtimes: [torch, torch_bf16, onnxruntime, onnxruntime_int8, openvino, openvino_int8]  # on the CPU, at the paper's crop: latency, MAE change
  calibration_dataset_dir: ${layout:dataset,train}  # the int8 runtimes' quantization ranges: training frames
  calibration_frames: 64   # training frames the int8 ranges are calibrated on: with 16, a learn-scale network lost 3-13 % in int8
  split: test              # the test split evaluated (dataset.splits): test writes metrics.json, another metrics.{split}.json

report:
  runs_dir: ${layout:runs_dir}
  calibration: ${layout:calibration_report}
  label_quality: ${layout:label_quality}
  allow_missing: false     # true: a run of the grid without metrics.json is an empty row (with a warning)
  workers: 2               # processes drawing the figures while the tables are written (Snakemake: the rule's threads)

# experiment tracking (the track rule, after the report): every run of the grid logged once, with its config
# values, per-epoch losses, Table 1's metrics, latency and files (docs/workflow.md "Tracking")
tracking:
  mlflow: true             # an MLflow store: mlflow ui --backend-store-uri sqlite:///results/E/tracking/mlflow.db
  tensorboard: true        # event files of the losses: tensorboard --logdir results/E/tracking/tensorboard
  uri: null                # another MLflow tracking server (http://host:5000); null: results/E/tracking/mlflow.db
  experiment: null         # the MLflow experiment; null: experiment_name

# the annotation tool (eegexp annotate-ui results/E/capture/test): a page on 127.0.0.1
annotate_ui:
  capture_dir: null        # the session to annotate; null: labels.manual_capture_dir or reference_capture_dir
  mode: auto               # manual (labels of every frame), reference (one frame, all electrodes); auto: test -> manual;
  #                          fiducials: NAS, LPA, RPA, each where it is seen (a head frame for localize.fiducials_file)
  port: 0                  # 0: a free port (printed)
  open_browser: false      # open the page in the default browser
  hints: null              # generated labels shown on request; null: labels/{session}.parquet of the experiment
  request_timeout_s: 10.0  # a request must arrive in full within this (a stalled client frees its thread)
  fiducial_views: 1        # the fiducials mode asks for each fiducial in this many frames (the montage takes
  #                          the median of its marks: each frame's registration error averaged out)

# prediction on new frames (eegexp predict): a trained model.pt -> electrode positions
predict:
  model: null              # results/E/runs/<run>/model.pt
  input: null              # a capture session folder, a color PNG (depth PNG and camera.json beside), or camera
  depth: null              # the depth PNG of a color PNG input (null: *_depth.png beside it)
  camera: null             # camera.json of a PNG input (null: ../camera.json)
  frames: null             # frames of a session folder (null: all)
  n_frames: 1              # input=camera: frames to grab
  out: null                # the CSV written (null: out_dir/predictions.csv)
  onnx: null               # also export the network to this .onnx file and check ONNX Runtime against PyTorch
  runtime: auto            # auto: the fastest on this machine within 2 % of fp32's MAE (evaluate's measurement, else
  #                          the fp32 runtimes timed); torch, torch_bf16 (bf16 autocast), onnxruntime, openvino, or
  #                          int8: onnxruntime_int8, openvino_int8 (calibrated on the run's training frames, as evaluate)
  calibration_dataset_dir: ${evaluate.calibration_dataset_dir}
  calibration_frames: ${evaluate.calibration_frames}

# electrode positions for EEG software (eegexp export): BIDS electrodes.tsv, ASA .elc, MNE -dig.fif
export:
  source: null             # annotations/reference.json, labels/{session}.parquet, runs/<run>/predictions.parquet, predict CSV
  frame: null              # the frame of a table (null: its first)
  frame_of_reference: K    # K (depth camera) or head (MNE/CapTrak head frame from NAS, LPA, RPA)
  formats: [bids, elc, fif]
  reference: ${labels.reference}                        # its fiducials define the head frame
  reference_capture_dir: ${labels.reference_capture_dir}
  handeye: ${labels.handeye}                            # carries the fiducials to other frames
  capture_dir: null        # the session of a table (null: from its name; predictions: the test session)

# a subject's montage (eegexp localize): a trained network on every frame of a session, the frames registered
# to each other from their depth and colour, each electrode fused with its uncertainty, in the head frame;
# BIDS, .elc, .sfp and -dig.fif. The fusion's settings: localize.method (eegexp/localize/settings.py)
localize:
  sessions: [test]         # the DAG's montages, localize/{session}/ each
  run: densenet121-rgbd-3d # the run of the grid whose model.pt localizes
  model: null              # a model.pt instead (null: runs/${localize.run}/model.pt)
  input: ${layout:capture,${session}}   # an RGB-D session folder: frames.csv, frames/, camera.json
  frames: null             # its frames (null: all)
  source: network          # network; labels: the session's generated labels (the floor the fusion allows)
  labels: null             # source=labels: a labels parquet (null: labels/{session}.parquet of the study)
  runtime: auto            # what runs the network: auto (as predict.runtime), or one of predict.runtime's
  calibration_dataset_dir: ${evaluate.calibration_dataset_dir}   # the int8 runtimes' ranges (as predict's)
  calibration_frames: ${evaluate.calibration_frames}
  registration: images     # images: from depth and colour, no robot pose; flange: seeded by the rig's poses and
  #                          localize.handeye; truth: the simulator's true poses (the floor the network allows)
  handeye: ${labels.handeye}
  depth_offset: ${labels.depth_offset}   # localize.handeye's measured depth offset taken out of the session's depth,
  #                          as the labels do
  fiducials: auto          # auto: the head frame from the model's fiducials, else localize.fiducials_file, else K;
  #                          head: the same, but an error where there are none; marked: from localize.fiducials_file
  #                          whatever the model predicts; none: K
  fiducials_file: null     # NAS, LPA, RPA marked in the session: the annotation tool's fiducials.json (annotate_ui.mode=fiducials)
  #                          or a reference.json with its fiducials
  subject: null            # the BIDS sub- label (null: the session folder's name)
  bids_session: null       # the BIDS ses- label (null: none)
  formats: [bids, elc, sfp, fif]
  workers: 1               # processes registering frames side by side

# a trained run carried to another domain (eegexp adapt; docs/workflow.md: Adaptation): fine-tuned on k
# manually labelled frames of a shifted session (adapt/{session}/{run}/{mode}-k{k}/, a run folder like the
# grid's). The fine-tuning's settings: adapt.method (eegexp/learn/settings.py)
adapt:
  sessions: {}             # the DAG's: a shifted session (its frames are drawn) -> the test split of dataset.splits
  #                          its runs are evaluated on (of other sessions); {}: no adaptation
  runs: [densenet121-rgbd-3d]   # the grid's runs adapted
  ks: [5, 20, 50]          # the DAG's k of adapted and scratch (reference: every labelled frame)
  modes: [adapted, scratch, reference]
  source: null             # a model.pt to adapt (null: runs/${run_name}/model.pt)
  capture_dir: ${layout:capture,${session}}
  manual: ${layout:manual_of,${session}}   # the session's manual labels (modes adapted, scratch)
  labels: ${layout:labels,${session}}      # its generated labels (mode reference)

paths:
  results: results
  root: ${paths.results}/${experiment_name}

hydra:
  job:
    chdir: false
  run:
    dir: ${out_dir}
  output_subdir: .hydra/${hydra.job.name}.${session}   # the composed config, beside the stage's artifacts
  sweep:                   # multirun: Hydra's own logs here; artifacts still go to out_dir
    dir: ${layout:multirun_dir,${hydra.job.name}}
    subdir: ${hydra.job.num}
