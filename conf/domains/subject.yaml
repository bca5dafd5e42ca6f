# @package rig.sim.domains
# A lab's subject as the simulator can shift it from the training phantom, one appearance shift a
# domain so that each one's cost can be told apart; a capture session films any of them, in order
# (capture.sessions.<s>.domains: [colors, light, wall, camera] for all at once). None changes the
# head's pose or shape, the robot or the electrodes: the truth is that of the phantom's session.
# Add it with domains=subject (on the command line, or --config domains=subject).
colors:                   # another cap, gold electrodes, darker skin
  skin_color: [160, 118, 92]
  cap_color: [30, 30, 34]
  electrode_color: [200, 170, 80]
light:                    # a dimmer, warm-white room light in place of white light (4000 K: what a
  ambient: 0.2            # camera's automatic white balance leaves of a tungsten bulb's 2700 K cast)
  diffuse: 0.7
  light_temperature_k: 4000.0
wall:                     # a lit wall with posters and shelves in place of a flat grey one
  wall_color: [200, 196, 186]
  wall_texture: {kind: clutter, scale_mm: 300.0, seed: 1}
camera:                   # a RealSense D435 at the Kinect's place: other intrinsics, a noisier stereo depth
  camera_preset: realsense_d435
  depth_noise_base_mm: 1.0
  depth_noise_mm_at_1m: 3.7   # stereo depth error at 1 m (848 px wide, 50 mm baseline, 0.08 px subpixel)
