"""Multi-epoch scenes (``simulate(..., n_epochs=N)``, N >= 3): epoch dates, the motions'
time profiles and the series' own files.

Every surface keeps its vertices ``v1`` (first epoch) and ``v2`` (the full motion, reached
at the last epoch); at epoch k it stands at ``v1 + f_k (v2 - v1)`` (:meth:`Surface.at`) with
a share ``f_k`` in [0, 1] given by its time profile, a function of the epoch's time:

* ``stable``: nothing moves in the first interval (N >= 4);
* ``accelerating`` (terrain: slide and stable ground, still boulders, clutter riding on it):
  ``((t - t_s) / (t_end - t_s))^2`` after the stable period ``t_s``;
* ``steps`` (each rigid block): its motion in 1-3 jumps at drawn times in some intervals;
* ``fall`` (each moving boulder or boulder group): all of it at one drawn time.

The cumulative true displacement from E0 to epoch k of a point on a surface is then
``f_k`` times its full displacement, exact for the mesh.
"""

from __future__ import annotations

import csv
import shutil
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from .scene import STILL_BOULDER, Scene

#: Date of the first epoch of every series.
START = datetime(2026, 1, 15, 10, 0, tzinfo=timezone.utc)
#: Range of the days between two epochs.
GAP_DAYS = (20.0, 45.0)


def iso(t: datetime) -> str:
    """ISO 8601 in UTC with a trailing Z, to the second."""
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class Timeline:
    """Dates of the epochs and each surface's share of its motion at each of them.

    Parameters
    ----------
    dates
        The N epoch date-times (UTC), increasing.
    fractions
        (N, n_surfaces): share of each surface's motion v1 -> v2 at each epoch; the first
        row is 0 and the last 1.
    profiles
        Description of each motion's time profile (``scene.json``'s ``time_profiles``).
    """

    dates: list[datetime]
    fractions: np.ndarray
    profiles: dict

    @property
    def n(self) -> int:
        """Number of epochs."""
        return len(self.dates)

    def names(self) -> list[str]:
        """E0, E1, ..., E{N-1}."""
        return [f"E{k}" for k in range(self.n)]

    @staticmethod
    def two_epochs(n_surfaces: int) -> np.ndarray:
        """Fractions of a two-epoch scene: nothing at epoch 1, everything at epoch 2."""
        return np.array([np.zeros(n_surfaces), np.ones(n_surfaces)])

    @classmethod
    def draw(cls, scene: Scene, n: int, rng: np.random.Generator) -> Timeline:
        """Draw the epoch dates and the step and fall times of ``scene``'s surfaces."""
        minutes = np.round(rng.uniform(*GAP_DAYS, n - 1) * 1440.0)
        days = np.concatenate([[0.0], np.cumsum(minutes)]) / 1440.0
        dates = [START + timedelta(days=float(d)) for d in days]
        first = 1 if n >= 4 else 0                    # first moving interval
        moving = np.arange(first, n - 1)              # interval i: epoch i -> i + 1
        slide = np.clip((days - days[first]) / (days[-1] - days[first]), 0.0, 1.0) ** 2
        descs: list[dict] = []
        groups: dict[str, dict] = {}
        for s in scene.surfaces:
            kind = s.name.split("-")[0]
            if kind == "boulder" and not (s.region == STILL_BOULDER).all():
                key = s.name.split(".")[0]          # members of a group fall together
                if key not in groups:
                    groups[key] = _steps(days, moving, 1, rng, "fall")
                descs.append(groups[key])
            elif kind == "rigid_block":
                k = 1 if len(moving) <= 2 else min(3, len(moving) - 1)
                descs.append(_steps(days, moving, k, rng, "steps"))
            else:
                descs.append({"profile": "accelerating"})
        fractions = np.column_stack([slide if d["profile"] == "accelerating"
                                     else _step_fraction(days, d["steps"]) for d in descs])
        fractions[0], fractions[-1] = 0.0, 1.0
        surfaces = {s.name: {**d, "fractions": [round(float(f), 6) for f in fractions[:, j]]}
                    for j, (s, d) in enumerate(zip(scene.surfaces, descs))}
        profiles = {
            "stable": {"until": iso(dates[first]) if first else None,
                       "description": "nothing moves in the first interval (4 epochs or more)"},
            "accelerating": {"start": iso(dates[first]), "end": iso(dates[-1]),
                             "share": "((t - start) / (end - start))^2 of the full motion",
                             "surfaces": "terrain (slide), still boulders, clutter"},
            "steps": {"share": "sum of the shares of the steps at or before t",
                      "surfaces": "each rigid block: 1-3 steps; each moving boulder "
                                  "(group): one step (its fall)"},
            "surfaces": surfaces,
        }
        return cls(dates, fractions, profiles)

    def epoch_rows(self, images: bool) -> list[dict]:
        """The rows of ``epochs.csv``: file, datetime, images and cameras per epoch."""
        return [{"file": f"epochs/{name}.laz", "datetime": iso(t),
                 "images": f"images/{name}" if images else "",
                 "cameras": f"cameras/{name}" if images else ""}
                for name, t in zip(self.names(), self.dates)]

    def write(self, out: Path, images: bool) -> list[dict]:
        """Write ``epochs.csv`` and the two-epoch copies (source.laz = E0, target.laz = the
        last epoch, truth.laz = its truth); returns the ``epochs`` list of ``scene.json``."""
        rows = self.epoch_rows(images)
        with open(out / "epochs.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        last = self.names()[-1]
        for src, dst in (("epochs/E0.laz", "source.laz"), (f"epochs/{last}.laz", "target.laz"),
                         (f"truth/{last}.laz", "truth.laz")):
            shutil.copyfile(out / src, out / dst)
        return [{"index": k, **r} for k, r in enumerate(rows)]


def _steps(days: np.ndarray, moving: np.ndarray, k: int, rng: np.random.Generator,
           profile: str) -> dict:
    """``k`` steps in distinct drawn intervals of ``moving``, at drawn times inside them,
    with drawn shares summing to 1."""
    chosen = np.sort(rng.choice(moving, k, replace=False))
    shares = rng.dirichlet(np.full(k, 3.0)) if k > 1 else np.ones(1)
    at = days[chosen] + rng.uniform(0.1, 0.9, k) * (days[chosen + 1] - days[chosen])
    return {"profile": profile,
            "steps": [{"datetime": iso(START + timedelta(days=float(t))),
                       "days": round(float(t), 4), "interval": [int(i), int(i) + 1],
                       "share": float(s)}
                      for t, i, s in zip(at, chosen, shares)]}


def _step_fraction(days: np.ndarray, steps: list[dict]) -> np.ndarray:
    """Share of the motion done at each epoch time: the steps at or before it."""
    f = np.zeros(len(days))
    for s in steps:
        f += s["share"] * (days >= s["days"])
    return np.clip(f, 0.0, 1.0)
