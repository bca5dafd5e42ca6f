"""Rig backends: a robot that moves the flange and a camera that grabs RGB-D frames.

The interfaces are in :mod:`.base`; the backends are the UR robot (:mod:`.ur`), the hardware
cameras and the replay of recorded sessions (:mod:`.hardware`), and the simulator
(:mod:`eegexp.capture.sim.rig`). ``eegexp.capture.acquisition.make_rig`` picks one by ``rig.backend``.
"""

from .base import Camera, Frame, Rig, Robot

__all__ = ["Camera", "Frame", "Rig", "Robot"]
