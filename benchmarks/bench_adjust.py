"""Time the series' per-point adjustment (``trajectories.adjust``) as the series grows.

Random observations of ``--points`` points for series of 6, 12 and 24 epochs (random pair
covariances with variances of 1e-5 to 1e-3 m², shared share ρ = 0.6): the adjustment's cost
per number of epochs, which grows with the pairs (2n - 1 for n + 1 epochs). Run it with
``PYTHONPATH`` set to another checkout to time that one beside this.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dvf_geo.workflow import trajectories


def observations(rng: np.random.Generator, n_points: int, n_epochs: int):
    """Random pair vectors and covariances of a series of ``n_epochs``."""
    pairs = trajectories.series_pairs(n_epochs)
    rows = n_points * len(pairs)
    q, _ = np.linalg.qr(rng.normal(size=(rows, 3, 3)))
    lam = rng.uniform(1e-5, 1e-3, (rows, 3))
    cov = np.einsum("nij,nj,nkj->nik", q, lam, q).reshape(n_points, len(pairs), 3, 3)
    return pairs, rng.normal(0.0, 0.01, (n_points, len(pairs), 3)), cov


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--epochs", type=int, nargs="*", default=[6, 12, 24])
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    print("| epochs | pairs | adjust s |\n|---|---|---|")
    for n_epochs in a.epochs:
        pairs, d, cov = observations(rng, a.points, n_epochs)
        times = np.arange(n_epochs) / 12.0
        t0 = time.perf_counter()
        trajectories.adjust(d, cov, pairs, times, 0.6)
        print(f"| {n_epochs} | {len(pairs)} | {time.perf_counter() - t0:.2f} |", flush=True)


if __name__ == "__main__":
    main()
