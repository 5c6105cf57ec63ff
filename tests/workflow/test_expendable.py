"""Workers go first under memory pressure (dvf_geo.workflow.expendable)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dvf_geo.workflow.expendable import OOM_SCORE_ADJ, make_expendable


def test_make_expendable_raises_but_never_lowers_the_score(tmp_path):
    f = tmp_path / "oom_score_adj"
    f.write_text("0\n")
    assert make_expendable(500, str(f)) and f.read_text() == "500"
    f.write_text("800\n")
    assert make_expendable(500, str(f)) and f.read_text() == "800\n"


def test_make_expendable_without_the_file_is_harmless(tmp_path):
    assert not make_expendable(500, str(tmp_path / "none"))


def _score() -> str:
    return Path("/proc/self/oom_score_adj").read_text().strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")
def test_local_workers_are_the_kernels_first_choice():
    from dvf_geo.workflow.cluster import connect

    mine = _score()
    client, cluster = connect(1, None, "1GB")
    try:
        scores = set(client.run(_score).values())
    finally:
        client.close()
        cluster.close()
    assert scores == {str(OOM_SCORE_ADJ)} and _score() == mine     # this process: unchanged
