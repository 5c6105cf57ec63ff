"""The epochs' camera images per tile: loading, image selection, crops and crop pairs.

An :class:`ImageSet` is one epoch's images with its COLMAP model, checked when it is
loaded. Per tile, :func:`select_images` keeps the images that see most of the tile's
points (z-buffered), :func:`crop_windows` cuts them into overlapping windows and
:func:`crop_pairs` predicts, from the geometry and the maximum displacement, which source
and target windows see the same ground: only those are matched.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import CameraModel, ImagePose, project, read_colmap_model, read_image, zbuffer_mask
from ..camera.model import Camera
from ..errors import CameraModelError

#: With no fixed number of images, each image taken sees at least this share of the tile's
#: points that the images before it do not.
MIN_NEW_SHARE = 0.05
#: Overlap of the crop windows (share of a window): a motion within the maximum
#: displacement moves the ground by at most its projected length, which the overlap absorbs.
CROP_OVERLAP = 0.5
#: A source and a target crop are paired when at least this share of the source crop's
#: visible points is predicted inside the target crop.
MIN_CROP_SHARE = 0.7


@dataclass
class ImageSet:
    """One epoch's images (a folder) and their COLMAP model."""

    model: CameraModel
    folder: Path
    _cache: dict = field(default_factory=dict, repr=False)

    def image(self, image_id: int) -> np.ndarray:
        """The (H, W, 3) uint8 RGB image (the last few are cached)."""
        if image_id not in self._cache:
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            pose = self.model.images[image_id]
            self._cache[image_id] = read_image(self.folder / pose.name,
                                               self.model.camera_of(pose))
        return self._cache[image_id]

    def local_poses(self, origin: np.ndarray) -> dict[int, ImagePose]:
        """The poses with their centres relative to ``origin`` (a tile's local frame)."""
        return {i: ImagePose.from_center(i, p.R, p.center - origin, p.camera_id, p.name)
                for i, p in self.model.images.items()}

    def to_dict(self) -> dict:
        """Summary for run.json."""
        return {"folder": str(self.folder), "images": len(self.model.images),
                "cameras": len(self.model.cameras)}


def load_image_set(images: str | os.PathLike, cameras: str | os.PathLike) -> ImageSet:
    """Read a COLMAP text model and check its images (present, readable, sized).

    Raises
    ------
    CameraModelError
        A missing folder or file, a malformed model, an image listed but missing, an
        unreadable image or one whose size differs from its camera; the message names
        the file.
    """
    from PIL import Image, UnidentifiedImageError

    folder = Path(images)
    model = read_colmap_model(cameras, folder)
    if not model.images:
        raise CameraModelError("the model lists no images", Path(cameras) / "images.txt")
    for pose in model.images.values():
        cam = model.camera_of(pose)
        path = folder / pose.name
        try:
            with Image.open(path) as im:
                size = im.size
        except (UnidentifiedImageError, OSError) as exc:
            raise CameraModelError(f"cannot read image ({type(exc).__name__})", path) from None
        if size != (cam.width, cam.height):
            raise CameraModelError(f"image is {size[0]}x{size[1]} pixels but camera "
                                   f"{cam.camera_id} is {cam.width}x{cam.height}", path)
    return ImageSet(model, folder)


@dataclass
class View:
    """One image seen from a tile: its camera, local pose and the tile points it sees."""

    image_id: int
    camera: Camera
    pose: ImagePose
    uv: np.ndarray         # (N, 2) pixel of every tile point (NaN where invisible)
    visible: np.ndarray    # (N,) bool, z-buffered

    @property
    def name(self) -> str:
        return self.pose.name


def _views(xyz: np.ndarray, images: ImageSet, origin: np.ndarray, spacing: float) -> list[View]:
    """Project the tile points into every image, with a z-buffer sized to the point spacing."""
    out = []
    for iid, pose in images.local_poses(origin).items():
        cam = images.model.camera_of(pose)
        proj = project(xyz, cam, pose)
        if not proj.valid.any():
            out.append(View(iid, cam, pose, proj.uv, proj.valid))
            continue
        f = float(cam.K[0, 0])
        cell = max(2.0, 1.5 * f * spacing / float(np.median(proj.depth[proj.valid])))
        vis = zbuffer_mask(proj, cam, cell_px=cell, rel_tol=0.01, abs_tol=spacing)
        out.append(View(iid, cam, pose, proj.uv, vis))
    return out


def select_images(xyz: np.ndarray, images: ImageSet, origin: np.ndarray, spacing: float,
                  k: int) -> list[View]:
    """The images of one epoch that see most of a tile's points.

    Parameters
    ----------
    xyz
        (N, 3) tile points in the local frame (``origin`` subtracted).
    images
        The epoch's images.
    origin
        Local origin of the tile in world coordinates.
    spacing
        Point spacing (m), sizes the z-buffer.
    k
        Images to keep, best first by visible points; 0: greedily, each image adding at
        least :data:`MIN_NEW_SHARE` of the tile's points not seen by the images before it.
    """
    views = _views(xyz, images, origin, spacing)
    counts = np.array([v.visible.sum() for v in views])
    if k > 0:
        order = np.argsort(-counts, kind="stable")[:k]
        return [views[i] for i in order if counts[i] > 0]
    seen = np.zeros(len(xyz), bool)
    chosen: list[View] = []
    left = list(range(len(views)))
    while left:
        gain = np.array([np.count_nonzero(views[i].visible & ~seen) for i in left])
        b = int(np.argmax(gain))
        if gain[b] == 0 or gain[b] < MIN_NEW_SHARE * len(xyz):
            break
        chosen.append(views[left[b]])
        seen |= views[left.pop(b)].visible
    return chosen


def crop_windows(width: int, height: int, size: tuple[int, int],
                 overlap: float) -> list[tuple[int, int, int, int]]:
    """Overlapping windows (x0, y0, x1, y1), end exclusive, covering a width x height image."""
    def starts(n: int, s: int) -> list[int]:
        if s >= n:
            return [0]
        step = max(1, int(round(s * (1.0 - overlap))))
        count = int(np.ceil((n - s) / step)) + 1
        return [int(round(x)) for x in np.linspace(0, n - s, count)]
    cw, ch = min(size[0], width), min(size[1], height)
    return [(x, y, x + cw, y + ch) for y in starts(height, ch) for x in starts(width, cw)]


def _inside(uv: np.ndarray, win: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = win
    with np.errstate(invalid="ignore"):
        return ((uv[:, 0] >= x0 - 0.5) & (uv[:, 0] < x1 - 0.5)
                & (uv[:, 1] >= y0 - 0.5) & (uv[:, 1] < y1 - 0.5))


@dataclass
class CropPair:
    """A source and a target window predicted to see the same ground."""

    source: View
    target: View
    source_window: tuple[int, int, int, int]
    target_window: tuple[int, int, int, int]
    share: float


def crop_pairs(src_views: list[View], tgt_views: list[View], src_xyz: np.ndarray,
               size: tuple[int, int], overlap: float = CROP_OVERLAP,
               min_share: float = MIN_CROP_SHARE) -> list[CropPair]:
    """Source/target windows that see the same ground, predicted from the geometry.

    The source points visible in a source window are projected into each target image at
    their epoch-1 position; a target window is paired when at least ``min_share`` of them
    fall inside it (the best target window is always kept if it holds any). A motion
    within the maximum displacement moves them by at most its projected length, which
    the windows' overlap absorbs.
    """
    pairs: list[CropPair] = []
    tgt_proj = []
    for tv in tgt_views:
        uv = project(src_xyz, tv.camera, tv.pose).uv
        wins = crop_windows(tv.camera.width, tv.camera.height, size, overlap)
        tgt_proj.append((tv, uv, wins))
    for sv in src_views:
        for sw in crop_windows(sv.camera.width, sv.camera.height, size, overlap):
            pts = np.flatnonzero(sv.visible & _inside(sv.uv, sw))
            if len(pts) == 0:
                continue
            scored = [(float(_inside(uv[pts], tw).mean()), tv, tw)
                      for tv, uv, wins in tgt_proj for tw in wins]
            scored.sort(key=lambda s: -s[0])
            keep = [s for s in scored if s[0] >= min_share] or scored[:1]
            pairs.extend(CropPair(sv, tv, sw, tw, share) for share, tv, tw in keep
                         if share > 0)
    return pairs
