"""Domain randomisation for training a segmenter on rendered or labelled frames (``rtd train-segmenter``).

What varies between recordings and what a renderer keeps fixed, applied per sample with a generator seeded by
``(seed, epoch, sample)`` (so an epoch's batches are the same whether or not training was resumed):

* **background**: with probability ``p_background`` the background pixels (label 0) are replaced by a procedural
  one (smooth colour fields, stripes, blotches, sensor noise) -- the network must find the robot by its own
  appearance and shape, not by the rendered cell behind it; the boundary is blended over a pixel, as a lens does;
* **crop and flip**: a random crop of the training size (the sample keeps the network's input scale; the crop
  is placed about the robot with probability 0.75), mirrored with probability 0.5;
* **lighting and colour**: brightness, contrast, gamma, per-channel gains (white balance), saturation;
* **occluders**: with probability ``p_occluder`` one to three random polygons (hands, tools, drapes) over the
  image, labelled background where they cover the robot;
* **optics and sensor**: Gaussian blur (defocus), motion blur, Gaussian noise, JPEG-like block loss.

Inputs and outputs are ``(H, W, 3)`` uint8 RGB images and ``(H, W)`` uint8 labels (0, 1, 255 ignore).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

__all__ = ["Augmentation", "augment", "random_crop"]

IGNORE = 255
ROBOT_CROPS = 0.75  # share of the crops placed about the robot (the others anywhere: background clutter)


@dataclass(frozen=True)
class Augmentation:
    """Probabilities and ranges of the randomisation (see the module docstring); ``none()`` switches it off."""

    p_background: float = 0.5
    p_occluder: float = 0.4
    p_flip: float = 0.5
    brightness: float = 0.35  # additive, fraction of full scale
    contrast: float = 0.4  # multiplicative range 1 +- this
    gamma: float = 0.4
    channel_gain: float = 0.15
    saturation: float = 0.5
    p_blur: float = 0.3
    p_motion_blur: float = 0.15
    noise: float = 0.04  # max sigma, fraction of full scale
    p_jpeg: float = 0.3

    @classmethod
    def none(cls) -> Augmentation:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def random_crop(
    image: np.ndarray, label: np.ndarray, size: tuple[int, int], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A ``size = (h, w)`` crop; with probability ``ROBOT_CROPS`` it is centred near a random robot pixel."""
    h, w = size
    H, W = label.shape
    if (h, w) == (H, W):
        return image, label
    ys, xs = np.nonzero(label == 1)
    if len(ys) and rng.random() < ROBOT_CROPS:
        k = int(rng.integers(len(ys)))
        y0 = int(ys[k]) - h // 2 + int(rng.integers(-h // 4, h // 4 + 1))
        x0 = int(xs[k]) - w // 2 + int(rng.integers(-w // 4, w // 4 + 1))
    else:
        y0, x0 = int(rng.integers(H - h + 1)), int(rng.integers(W - w + 1))
    y0, x0 = min(max(y0, 0), H - h), min(max(x0, 0), W - w)
    return image[y0 : y0 + h, x0 : x0 + w], label[y0 : y0 + h, x0 : x0 + w]


def _background(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A procedural ``(H, W, 3)`` float background in [0, 1]."""
    H, W = shape
    kind = int(rng.integers(3))
    base = rng.uniform(0.05, 0.95, 3)
    if kind == 0:  # smooth colour field: low-resolution noise, upsampled
        g = rng.uniform(0, 1, (int(rng.integers(2, 9)), int(rng.integers(2, 9)), 3))
        field = cv2.resize(g.astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
        img = 0.5 * base + 0.5 * field
    elif kind == 1:  # stripes or tiles at a random angle (floors, shelves, cables trays)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        a = rng.uniform(0, np.pi)
        period = rng.uniform(8, 120)
        s = 0.5 + 0.5 * np.sign(np.sin(2 * np.pi * (np.cos(a) * xx + np.sin(a) * yy) / period))
        other = rng.uniform(0.05, 0.95, 3)
        img = s[..., None] * base + (1 - s[..., None]) * other
    else:  # blotches: a few random ellipses of random colours
        img = np.broadcast_to(base, (H, W, 3)).astype(np.float32).copy()
        for _ in range(int(rng.integers(3, 12))):
            c = (int(rng.integers(W)), int(rng.integers(H)))
            axes = (int(rng.integers(5, W // 3 + 6)), int(rng.integers(5, H // 3 + 6)))
            cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, rng.uniform(0, 1, 3).tolist(), -1)
    img = img + rng.normal(0, rng.uniform(0, 0.05), (H, W, 3))
    return cast(np.ndarray, np.clip(img, 0, 1).astype(np.float32))


def _occluders(img: np.ndarray, label: np.ndarray, rng: np.random.Generator) -> None:
    """Paint 1-3 random polygons over ``img`` (float, in place); label them background (in place)."""
    H, W = label.shape
    for _ in range(int(rng.integers(1, 4))):
        c = np.array([rng.uniform(0, W), rng.uniform(0, H)])
        r = rng.uniform(0.03, 0.15) * min(H, W) * np.array([rng.uniform(0.5, 3), rng.uniform(0.5, 3)])
        angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 9))))
        pts = (c + np.stack([np.cos(angles), np.sin(angles)], 1) * r).astype(np.int32)
        shape = np.zeros((H, W), np.uint8)
        cv2.fillPoly(shape, [pts], 1)
        hit = shape.astype(bool)
        colour = rng.uniform(0, 1, 3) * rng.uniform(0.6, 1.0, (H, W, 1)).astype(np.float32)
        img[hit] = colour[hit]
        label[hit & (label == 1)] = 0


def augment(
    image: np.ndarray,
    label: np.ndarray,
    rng: np.random.Generator,
    crop: tuple[int, int] | None = None,
    aug: Augmentation = Augmentation(),
) -> tuple[np.ndarray, np.ndarray]:
    """One randomised training sample from ``image`` (RGB uint8) and ``label``; see the module docstring."""
    if crop is not None:
        image, label = random_crop(image, label, crop, rng)
    label = label.copy()
    if rng.random() < aug.p_flip:
        image, label = image[:, ::-1], label[:, ::-1].copy()
    img: np.ndarray = image.astype(np.float32) / 255.0
    if rng.random() < aug.p_background:
        robot = (label == 1).astype(np.float32)
        soft = cv2.GaussianBlur(robot, (0, 0), 0.7)[..., None]
        img = soft * img + (1 - soft) * _background(label.shape, rng)
    if rng.random() < aug.p_occluder:
        _occluders(img, label, rng)
    if aug.saturation > 0:
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * rng.uniform(1 - aug.saturation, 1 + aug.saturation)
    img = img * (1 + rng.uniform(-aug.channel_gain, aug.channel_gain, 3))
    img = (img - 0.5) * rng.uniform(1 - aug.contrast, 1 + aug.contrast) + 0.5
    img = img + rng.uniform(-aug.brightness, aug.brightness)
    img = np.clip(img, 0, 1) ** rng.uniform(1 - aug.gamma, 1 + aug.gamma)
    if rng.random() < aug.p_blur:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 2.0))
    if rng.random() < aug.p_motion_blur:
        n = int(rng.integers(3, 10))
        kernel = np.zeros((n, n), np.float32)
        kernel[n // 2] = 1.0 / n
        rot = cv2.getRotationMatrix2D((n / 2 - 0.5, n / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        kernel = cast(np.ndarray, cv2.warpAffine(kernel, rot, (n, n)))
        img = cv2.filter2D(img, -1, kernel / max(float(kernel.sum()), 1e-6))
    if aug.noise > 0:
        img = img + rng.normal(0, rng.uniform(0, aug.noise), img.shape).astype(np.float32)
    out = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    if rng.random() < aug.p_jpeg:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 90))])
        if ok:
            out = cast(np.ndarray, cv2.imdecode(buf, cv2.IMREAD_UNCHANGED))  # not None: imencode just wrote it
    return np.ascontiguousarray(out), label
