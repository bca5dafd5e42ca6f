# The paper's real rig: a UR3 (CB3) driven over ur-rtde, a Kinect V2 (pylibfreenect2).
# Edit before the first run (README, "The real rig"); do `capture.dry_run=true` first.
backend: ur
camera:
  preset: kinect_v2          # camera.json comes from the device's own factory calibration
  filter_occlusions: true
  device: kinect_v2          # kinect_v2 (pip install -e '.[kinect]'), realsense ('.[realsense]') or replay
  replay_dir: ${replay_dir}   # the top-level replay_dir (a camera.device=replay)
limits:                      # the safety envelope: every planned pose is checked before anything moves
  workspace:
    center: [250.0, 0.0, 150.0]   # flange positions in the robot base frame R, mm
    size: [520.0, 520.0, 320.0]
  orientation:
    nominal_rotvec: [0.0, 0.0, 0.0]
    limits_deg: [30.0, 30.0, 40.0]
  max_step_mm: 800.0         # the longest move between consecutive poses (the workspace diagonal is 768 mm)
robot:
  host: 192.168.1.10         # the controller's IP (Settings > System > Network)
  connect_timeout_s: 5.0     # no RTDE answer within this: a clear error, nothing moves
  frequency_hz: -1.0         # RTDE rate; -1: the controller's own (125 Hz CB3, 500 Hz e-Series)
  speed_mm_s: 100.0          # moveL tool speed
  acceleration_mm_s2: 300.0
  max_speed_mm_s: 250.0      # caps: a speed or acceleration above them is refused before connecting
  max_acceleration_mm_s2: 1200.0
  settle_s: 0.3              # stop-and-go: the reported flange must stay for this long (controller time) ...
  settle_tolerance_mm: 0.5   # ... this close to the target before the frame is grabbed
  settle_timeout_s: 3.0
  reconnect_attempts: 3      # a lost RTDE connection is reconnected this often per session, then the robot stops
  stall_timeout_s: 1.0       # no new pose from the controller for this long (125-500 samples a second): stop
