"""Run the generated malformed-input tests (tests/test_malformed.py) with many examples.

Every parser (LAS/LAZ headers of point formats 0-10 with extra bytes of every type, COLMAP
text models, station CSVs, TOML configurations, PDAL pipeline JSON) gets ``--examples``
generated inputs; each must parse or give a one-line dvf-geo error. Prints pytest's summary
and the time.

Usage::

    python benchmarks/bench_malformed.py [--examples 5000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests" / "test_malformed.py"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=5000)
    args = ap.parse_args()
    env = {**os.environ, "DVFGEO_FUZZ_EXAMPLES": str(args.examples)}
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", str(TESTS)], env=env)
    print(f"{args.examples} examples per parser: exit {done.returncode}, "
          f"{time.perf_counter() - t:.0f} s")
    sys.exit(done.returncode)


if __name__ == "__main__":
    main()
