"""M3C2 (Lague et al. 2013) through py4dgeo, written as a vector along the normal."""

from __future__ import annotations

import logging

import numpy as np

from ..config import M3C2Config


def _quiet_py4dgeo() -> None:
    """py4dgeo logs INFO lines to stdout and a ./py4dgeo.log file: keep only warnings."""
    log = logging.getLogger("py4dgeo")
    for handler in log.handlers[:]:
        log.removeHandler(handler)
        handler.close()
    log.setLevel(logging.WARNING)
    log.propagate = True


def _exact_cylinder(params) -> np.ndarray:
    """Points of a cylinder of radius ``params.radius`` and half-length
    ``params.max_distance`` about the core point (PDAL's and CloudCompare's cylinder).

    py4dgeo's own finder lengthens a cylinder shorter than its radius to the radius.
    """
    r, h = params.radius, params.max_distance
    core, axis = params.corepoint[0], params.cylinder_axis[0]
    idx = params.epoch._radius_search(core, float(np.hypot(r, h)))
    pts = params.epoch._cloud[idx]
    along = (pts - core) @ axis
    across2 = np.sum((pts - core) ** 2, axis=1) - along ** 2
    return pts[(across2 <= r * r) & (np.abs(along) <= h)]


def m3c2_displacements(source: np.ndarray, target: np.ndarray, cfg: M3C2Config,
                       max_displacement: float, cores: np.ndarray | None = None,
                       normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """M3C2 distances at core points as vectors ``distance * normal``.

    Parameters
    ----------
    source, target
        (N, 3), (M, 3) float64 points (the reference and the compared epoch).
    cfg
        PDAL-named options: ``normal_radius``, ``cyl_radius``, ``cyl_halflen`` (None: the
        maximum displacement), ``reg_error``; normals oriented up (+z), as PDAL's default.
    max_displacement
        Used as the cylinder half-length when ``cfg.cyl_halflen`` is None.
    cores
        Core points (default: every source point).
    normals
        Optional (K, 3) normals at the cores (otherwise estimated from the source).

    Returns
    -------
    (vectors, distances)
        (K, 3) vectors (NaN where M3C2 gives no distance) and (K,) signed distances.
    """
    distances, _, n = m3c2(source, target, cfg, max_displacement, cores, normals)
    return distances[:, None] * n, distances


def m3c2(source: np.ndarray, target: np.ndarray, cfg: M3C2Config, max_displacement: float,
         cores: np.ndarray | None = None, normals: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """py4dgeo's M3C2 at core points: (K,) distances, (K,) LoD95 (its level of
    detection, the registration error added linearly) and (K, 3) normals (see
    :func:`m3c2_displacements` for the parameters)."""
    import py4dgeo

    _quiet_py4dgeo()
    cores = source if cores is None else cores
    origin = source.min(axis=0)
    e1 = py4dgeo.Epoch(np.ascontiguousarray(source - origin))
    e2 = py4dgeo.Epoch(np.ascontiguousarray(target - origin))
    half = max_displacement if cfg.cyl_halflen is None else cfg.cyl_halflen
    kwargs = dict(epochs=(e1, e2), corepoints=np.ascontiguousarray(cores - origin),
                  cyl_radius=cfg.cyl_radius, max_distance=half,
                  registration_error=cfg.reg_error)
    if normals is not None:
        kwargs["corepoint_normals"] = np.ascontiguousarray(normals)
    else:
        kwargs["normal_radii"] = (cfg.normal_radius,)
    m = py4dgeo.M3C2(**kwargs)
    if half < cfg.cyl_radius:        # a short cylinder: py4dgeo's finder would lengthen it
        m.callback_workingset_finder = lambda: _exact_cylinder
    distances, uncertainties = m.run()
    n = np.array(m.directions(), dtype=np.float64)
    if n.shape[0] == 1 and len(cores) > 1:
        n = np.repeat(n, len(cores), axis=0)
    lod = np.array(uncertainties["lodetection"], np.float64)
    # py4dgeo leaves the direction of a core point whose normal it cannot estimate as it
    # found the memory (it gives no distance there): an estimate that is not a unit vector
    # is none
    with np.errstate(over="ignore", invalid="ignore"):
        bad = ~(np.abs(np.linalg.norm(n, axis=1) - 1.0) < 1e-6) if normals is None \
            else ~np.isfinite(distances)
    n[bad] = np.nan
    distances = np.where(bad, np.nan, distances)
    return distances, np.where(bad, np.nan, lod), n
