"""Rig backends: a robot that moves the flange and a camera that grabs RGB-D frames.

``make_rig(cfg, session)`` builds the backend named by ``rig.backend``. The simulator is
the embedded default; hardware backends plug in behind the same interfaces.
"""

from .base import Camera, Frame, Rig, Robot

__all__ = ["Camera", "Frame", "Rig", "Robot", "make_rig"]


def make_rig(cfg, session: str) -> Rig:
    """The rig for one capture session (``cfg`` is the composed config)."""
    backend = cfg.rig.backend
    if backend == "sim":
        from ..sim.rig import make_sim_rig

        return make_sim_rig(cfg, session)
    from ..errors import ConfigError

    raise ConfigError(f"rig.backend: unknown backend {backend!r}")
