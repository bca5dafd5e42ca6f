"""Rig backends: a robot that moves the flange and a camera that grabs RGB-D frames.

``make_rig(cfg, session)`` builds the backend named by ``rig.backend``: ``sim`` (the embedded
default), ``ur`` (a UR robot over ur-rtde with a Kinect V2 or RealSense camera, eegexp/rig/hardware.py)
or ``replay`` (sessions recorded earlier).
"""

from .base import Camera, Frame, Rig, Robot

__all__ = ["Camera", "Frame", "Rig", "Robot", "make_rig"]


def make_rig(cfg, session: str) -> Rig:
    """The rig for one capture session (``cfg`` is the composed config)."""
    backend = cfg.rig.backend
    if backend == "sim":
        from ..sim.rig import make_sim_rig

        return make_sim_rig(cfg, session)
    if backend == "ur":
        from .hardware import make_ur_rig

        return make_ur_rig(cfg, session)
    if backend == "replay":
        from .hardware import make_replay_rig

        return make_replay_rig(cfg, session)
    from ..errors import ConfigError

    raise ConfigError(f"rig.backend: unknown backend {backend!r}")
