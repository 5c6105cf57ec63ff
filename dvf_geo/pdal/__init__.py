"""PDAL pipelines: run them with PDAL's Python bindings or the built-in executor.

See :func:`dvf_geo.pdal.executor.run_pipeline` and ``pdal_pipelines/README.md``.
"""

from __future__ import annotations

from .executor import run_pipeline
from .options import supported_stages

__all__ = ["run_pipeline", "supported_stages"]
