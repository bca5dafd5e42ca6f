"""Photometric augmentation of training batches: the light and colours that a few labelled frames of a
new domain do not show, drawn anew for every frame of every batch. Only the colour planes change; the
geometry, the depth and so every target stay as they are (a 2D target is a pixel of the same crop)."""

from __future__ import annotations

import numpy as np

AUGMENTS = ("photometric",)  # train.augment / adapt.method.augment; null: none

# the ranges drawn from, uniformly: a gain of the whole image, a contrast about its mean, a colour
# temperature (red and blue gains apart), a hue turn about the grey axis (a cap or electrodes of
# another colour)
BRIGHTNESS = 0.3
CONTRAST = 0.3
WHITE_BALANCE = 0.15
HUE_DEGREES = 30.0

_GREY = np.full(3, 1.0 / np.sqrt(3.0))


def hue_rotation(theta: np.ndarray) -> np.ndarray:
    """(B, 3, 3): colour rotations by ``theta`` (radians) about the grey axis, which keep grey grey."""
    u = _GREY
    cross = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    c, s = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    return c * np.eye(3) + s * cross + (1.0 - c) * np.outer(u, u)


def photometric(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A (B, h, w, 3) uint8 batch with each frame's brightness, contrast, colour temperature and hue
    drawn from ``rng``; uint8 again, so that the network's input path is the one it always takes."""
    b = len(rgb)
    x = rgb.astype(np.float32)
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    x = (x - mean) * rng.uniform(1 - CONTRAST, 1 + CONTRAST, (b, 1, 1, 1)).astype(np.float32) + mean
    turn = hue_rotation(np.deg2rad(rng.uniform(-HUE_DEGREES, HUE_DEGREES, b))).astype(np.float32)
    x = np.einsum("bhwc,bdc->bhwd", x, turn)
    w = rng.uniform(-WHITE_BALANCE, WHITE_BALANCE, b)
    gain = rng.uniform(1 - BRIGHTNESS, 1 + BRIGHTNESS, b)[:, None] * np.stack([1 + w, np.ones(b), 1 - w], 1)
    x *= gain[:, None, None, :].astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
