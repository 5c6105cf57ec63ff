"""Synthetic image pairs with a known mapping, for testing and benchmarking matchers."""

from __future__ import annotations

import cv2
import numpy as np

from .base import Matches2D


def textured_image(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A deterministic ``HxWx3`` uint8 RGB image of multi-scale noise and random shapes."""
    rng = np.random.default_rng(seed)
    grey = np.zeros((height, width), np.float32)
    for sigma, weight in ((1.0, 0.35), (3.0, 0.8), (9.0, 1.2), (25.0, 1.5)):
        layer = cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32),
                                 (0, 0), sigma)
        grey += weight * layer / (layer.std() + 1e-9)
    shapes = np.zeros((height, width), np.float32)
    for _ in range(max(8, height * width // 6000)):
        centre = (int(rng.integers(width)), int(rng.integers(height)))
        axes = (int(rng.integers(3, 30)), int(rng.integers(3, 30)))
        value = float(rng.uniform(-2.5, 2.5))
        if rng.random() < 0.5:
            cv2.ellipse(shapes, centre, axes, float(rng.uniform(0, 180)), 0, 360, value, -1)
        else:
            corner = (centre[0] + axes[0], centre[1] + axes[1])
            cv2.rectangle(shapes, centre, corner, value, int(rng.choice([-1, 2, 3])))
    grey = grey + cv2.GaussianBlur(shapes, (0, 0), 0.8)
    grey = (grey - grey.mean()) / (grey.std() + 1e-9)
    tint = 1.0 + 0.15 * rng.standard_normal(3)
    rgb = 128 + 40 * grey[..., None] * tint[None, None, :]
    return np.clip(rgb, 0, 255).astype(np.uint8)


def random_homography(rng: np.random.Generator, size: tuple[int, int], rotate_deg: float = 8.0,
                      zoom: float = 0.12, perspective: float = 2e-5,
                      shift_px: float = 20.0) -> np.ndarray:
    """A random moderate homography of an image of ``size`` = (W, H), about its centre."""
    w, h = size
    angle = np.deg2rad(rng.uniform(-rotate_deg, rotate_deg))
    scale = np.exp(rng.uniform(-zoom, zoom))
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    centre = np.array([[1, 0, -(w - 1) / 2], [0, 1, -(h - 1) / 2], [0, 0, 1]])
    similarity = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    similarity[:2, 2] = rng.uniform(-shift_px, shift_px, 2)
    persp = np.eye(3)
    persp[2, :2] = rng.uniform(-perspective, perspective, 2)
    return np.linalg.inv(centre) @ persp @ similarity @ centre


def change_illumination(img: np.ndarray, rng: np.random.Generator,
                        strength: float = 1.0) -> np.ndarray:
    """Other exposure, gamma, white balance, a smooth shading gradient and sensor noise."""
    h, w = img.shape[:2]
    x = img.astype(np.float32) / 255.0
    x = x ** np.exp(rng.uniform(-0.35, 0.35) * strength)
    exposure = np.exp(rng.uniform(-0.4, 0.3) * strength)
    gains = np.exp(rng.uniform(-0.25, 0.25, 3) * strength) * exposure
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    direction = rng.uniform(-1, 1, 2)
    ramp = (direction[0] * xx / w + direction[1] * yy / h)
    shading = 1.0 + 0.35 * strength * (ramp - ramp.mean())
    x = x * gains[None, None, :] * shading[..., None] + rng.uniform(-0.06, 0.06) * strength
    x = x + rng.normal(0.0, 0.01, x.shape).astype(np.float32)
    return np.clip(255.0 * x, 0, 255).astype(np.uint8)


def synthetic_pair(height: int = 480, width: int = 640, seed: int = 0,
                   homography: np.ndarray | None = None, illumination: float = 1.0,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two RGB images of one textured scene with a known mapping.

    Parameters
    ----------
    height, width
        Size of both images.
    seed
        Texture, homography and illumination seed.
    homography
        3x3 map from image-0 to image-1 pixel coordinates (pixel centres at integers);
        random and moderate when None.
    illumination
        Strength of the illumination change applied to image 1 (0: none).

    Returns
    -------
    img0, img1, homography
        Image 1 is image 0 warped by ``homography`` (without empty borders: both are cut
        from a larger texture).
    """
    rng = np.random.default_rng(seed)
    margin = max(height, width) // 2
    texture = textured_image(height + 2 * margin, width + 2 * margin, seed)
    img0 = texture[margin:margin + height, margin:margin + width].copy()
    if homography is None:
        homography = random_homography(rng, (width, height))
    to_texture = np.array([[1, 0, -margin], [0, 1, -margin], [0, 0, 1]], np.float64)
    img1 = cv2.warpPerspective(texture, homography @ to_texture, (width, height),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    if illumination > 0:
        img1 = change_illumination(img1, rng, illumination)
    return img0, img1, np.asarray(homography, np.float64)


def residuals(matches: Matches2D, homography: np.ndarray) -> np.ndarray:
    """Distance in pixels of each ``xy1`` from the true image of its ``xy0``."""
    if len(matches) == 0:
        return np.zeros(0)
    pts = cv2.perspectiveTransform(matches.xy0.reshape(-1, 1, 2), homography).reshape(-1, 2)
    return np.linalg.norm(matches.xy1 - pts, axis=1)
