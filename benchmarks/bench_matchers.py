"""Micro-benchmark of the 2D image matchers on synthetic pairs with a known homography.

Each pair is a textured image and a warped copy (rotation, zoom, perspective, shift) with
another exposure, gamma, white balance and shading. For each matcher that needs no user
weights, print a Markdown table: matches per pair, share of matches within 3 px of the
true position, median residual, and seconds per pair (after one warm-up pair; the
fastest of ``--repeat`` runs, which discounts other load on a shared machine).

Usage::

    python benchmarks/bench_matchers.py [--size 1280x960] [--seeds 0 1 2] [--threads 2]
        [--matchers xfeat sift ...] [--max-keypoints 4096] [--refine on|off] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from dvf_geo.matchers import make_matcher
from dvf_geo.matchers.synthetic import residuals, synthetic_pair

BUILTIN = ("xfeat", "xfeat-semidense", "xfeat-lighterglue", "sift")


def bench(name: str, pairs: list, threads: int, max_keypoints: int, refine: bool | None,
          repeat: int = 1) -> dict:
    """Scores of one matcher over ``pairs`` of (img0, img1, homography)."""
    matcher = make_matcher(name, threads=threads, max_keypoints=max_keypoints, refine=refine)
    matcher.match(*pairs[0][:2])  # warm-up: builds the network
    counts, within, medians, seconds = [], [], [], []
    for img0, img1, hom in pairs:
        runs = []
        for _ in range(max(1, repeat)):
            start = time.perf_counter()
            m = matcher.match(img0, img1)
            runs.append(time.perf_counter() - start)
        seconds.append(min(runs))
        res = residuals(m, hom)
        counts.append(len(m))
        within.append(float(np.mean(res < 3.0)) if len(m) else 0.0)
        medians.append(float(np.median(res)) if len(m) else float("nan"))
    return dict(matches=np.mean(counts), within=np.mean(within), median=np.mean(medians),
                seconds=np.mean(seconds), refine=matcher.refine)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1280x960", help="WIDTHxHEIGHT of the images")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--matchers", nargs="+", default=list(BUILTIN), choices=BUILTIN)
    parser.add_argument("--max-keypoints", type=int, default=4096)
    parser.add_argument("--refine", choices=("default", "on", "off"), default="default",
                        help="sub-pixel NCC refinement (default: each matcher's own)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="time each pair this many times and keep the fastest")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    refine = {"default": None, "on": True, "off": False}[args.refine]
    torch.set_num_threads(args.threads)

    pairs = [synthetic_pair(height, width, seed) for seed in args.seeds]
    print(f"{len(pairs)} synthetic pairs {width}x{height} (seeds {args.seeds}), "
          f"torch {torch.__version__} with {args.threads} threads, {os.cpu_count()} CPUs "
          f"({platform.processor() or platform.machine()}), load average {os.getloadavg()[0]:.1f}, "
          f"max_keypoints {args.max_keypoints}, fastest of {args.repeat} runs per pair\n")
    print("| matcher | refine | matches | within 3 px | median residual (px) | s / pair |")
    print("|---|---|---:|---:|---:|---:|")
    for name in args.matchers:
        r = bench(name, pairs, args.threads, args.max_keypoints, refine, args.repeat)
        print(f"| {name} | {'on' if r['refine'] else 'off'} | {r['matches']:.0f} | "
              f"{100 * r['within']:.1f} % | {r['median']:.2f} | {r['seconds']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
