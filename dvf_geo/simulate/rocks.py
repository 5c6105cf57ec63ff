"""Boulder shapes and vegetation clutter of the random scene family."""

from __future__ import annotations

import numpy as np

from .scene import CLUTTER, Scene, Surface, _rock_mesh


def boulder_mesh(rng: np.random.Generator, shape: str, size: float, axes: list[float],
                 grid: float) -> tuple[np.ndarray, np.ndarray]:
    """A boulder centred on zero whose longest axis is ``size`` (m), scaled by ``axes``.

    ``shape``: "ellipsoidal" (a fine, gently bumpy ellipsoid), "faceted" (a low-poly
    80-face body with flat facets) or "angular" (the convex hull of 10-24 random points).
    """
    import open3d as o3d

    radius, scale = size / 2, np.asarray(axes, dtype=np.float64)
    if shape == "ellipsoidal":
        return _rock_mesh(rng, radius, grid, tuple(scale), relief=0.08)
    if shape == "faceted":
        mesh = o3d.geometry.TriangleMesh.create_icosahedron(1.0).subdivide_midpoint(1)
        v = np.asarray(mesh.vertices, dtype=np.float64)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        v *= rng.uniform(0.8, 1.1, (len(v), 1))
        tri = np.asarray(mesh.triangles, dtype=np.int32)
    else:
        from scipy.spatial import ConvexHull

        v = rng.standard_normal((int(rng.integers(10, 25)), 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        v *= rng.uniform(0.75, 1.0, (len(v), 1))
        tri = ConvexHull(v).simplices.astype(np.int32)
    v = v / np.abs(v).max(axis=0)          # longest extent along each axis: 1
    return v * radius * scale, tri


def shrubs(scene: Scene, rng: np.random.Generator, clutter: dict, ground_motion,
           avoid: list[tuple[float, float, float]]) -> tuple[Surface | None, int]:
    """Shrubs of leaf triangles and a stem that regrow, jitter and come and go between epochs.

    ``ground_motion(x, y)`` gives the (N, 3) displacement of the ground (shrubs ride on
    it); no shrub stands within the (x, y, radius) circles of ``avoid``. Returns the
    clutter surface (None without shrubs) and the number of shrubs placed.
    """
    n = clutter["shrubs"]
    if n == 0:
        return None, 0
    W, L = scene.width, scene.length
    xy = rng.uniform([0.02 * W, 0.02 * L], [0.98 * W, 0.98 * L], (3 * n, 2))
    ok = np.ones(len(xy), bool)
    for x, y, r in avoid:
        ok &= np.hypot(xy[:, 0] - x, xy[:, 1] - y) > r
    xy = xy[ok][:n]
    n = len(xy)
    if n == 0:
        return None, 0
    k = 24                                              # leaves per shrub
    r = rng.uniform(*clutter["radius_m"], n)
    height = r * rng.uniform(0.8, 1.8, n)
    base = np.column_stack([xy, scene.height(xy[:, 0], xy[:, 1])])
    u, phi, w = np.sqrt(rng.random((n, k))), rng.uniform(0, 2 * np.pi, (n, k)), rng.random((n, k))
    centre = np.stack([r[:, None] * u * np.cos(phi), r[:, None] * u * np.sin(phi),
                       height[:, None] * (0.1 + 0.9 * w)], axis=-1)       # (n, k, 3)
    leaf = rng.standard_normal((n, k, 3, 3)) * (0.35 * r / np.sqrt(3))[:, None, None, None]
    rel1 = centre[:, :, None, :] + leaf                                   # (n, k, 3, 3)
    stem = np.zeros((n, 1, 3, 3))
    stem[:, 0, 0, 0], stem[:, 0, 1, 0] = -0.02, 0.02
    stem[:, 0, 2, 2] = height
    rel1 = np.concatenate([rel1, stem], axis=1)                          # (n, k + 1, 3, 3)
    jitter = clutter["leaf_jitter_m"]
    rel2 = clutter["growth"] * rel1 + rng.normal(0, jitter, (n, k + 1, 1, 3)) \
        + rng.normal(0, 0.2 * jitter, rel1.shape)
    rel2[:, k] = clutter["growth"] * rel1[:, k]                           # stems stay put
    base2 = base + ground_motion(base[:, 0], base[:, 1])
    v1 = base[:, None, None, :] + rel1
    v2 = base2[:, None, None, :] + rel2
    # turnover: shrubs gone by epoch 2 or new in it, collapsed to a point under the ground
    fate = rng.random(n)
    gone, new = fate < clutter["turnover"] / 2, fate > 1 - clutter["turnover"] / 2
    v2[gone] = (base2[gone] - [0.0, 0.0, 1.0])[:, None, None, :]
    v1[new] = (base[new] - [0.0, 0.0, 1.0])[:, None, None, :]
    v1, v2 = v1.reshape(-1, 3), v2.reshape(-1, 3)
    tri = np.arange(len(v1), dtype=np.int32).reshape(-1, 3)
    region = np.full(len(tri), CLUTTER, dtype=np.uint8)
    return Surface("clutter", v1, v2, tri, region, v1[:, :2] + [3000.0, 700.0]), n
