"""The memory budget (dvf_geo.workflow.memory) and the tiles' context counts."""

from __future__ import annotations

import numpy as np
import pytest

from dvf_geo.errors import ConfigError, ResourceError
from dvf_geo.workflow.memory import cgroup_limit, parse_size, plan_memory, tile_bytes
from dvf_geo.workflow.run import run
from dvf_geo.workflow.tiling import CountGrid, context_points, plan_from_counts


@pytest.mark.parametrize("text, value", [("8GB", 8 * 10**9), ("512MiB", 512 * 2**20),
                                         ("1.5 gb", 15 * 10**8), ("4e9", 4 * 10**9),
                                         ("auto", None), (None, None)])
def test_sizes(text, value):
    assert parse_size(text, "--memory") == value


@pytest.mark.parametrize("text", ["", "lots", "-1GB", "0", "8 parsecs", "GB"])
def test_bad_sizes_are_one_line_errors(text):
    with pytest.raises(ConfigError, match="--memory"):
        parse_size(text, "--memory")


def _cgroups(tmp_path, proc: str, files: dict[str, str]):
    (tmp_path / "cgroup").write_text(proc)
    for rel, text in files.items():
        f = tmp_path / "fs" / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return str(tmp_path / "cgroup"), str(tmp_path / "fs")


@pytest.mark.parametrize("proc, files, limit", [
    # v2: the job's group and its parent; the smaller one counts
    ("0::/jobs/job42\n", {"jobs/job42/memory.max": "max\n", "jobs/memory.max": "4294967296\n"},
     4294967296),
    # v2 in a container (cgroup namespace): its root is its own group
    ("0::/\n", {"memory.max": "2147483648\n"}, 2147483648),
    # v2 mounted beside v1 (hybrid)
    ("0::/a\n", {"unified/a/memory.max": "1000000\n"}, 1000000),
    # v1: the memory controller's line; 2**63-4096 means unlimited
    ("5:cpu:/x\n4:memory:/docker/abc\n", {"memory/docker/abc/memory.limit_in_bytes":
                                           "536870912\n", "memory/memory.limit_in_bytes":
                                           "9223372036854771712\n"}, 536870912),
    ("4:memory:/\n", {"memory/memory.limit_in_bytes": "9223372036854771712\n"}, None),
    ("0::/\n", {}, None),                                # no limit files readable
])
def test_the_control_groups_memory_limit_is_the_machines_memory(tmp_path, proc, files, limit):
    assert cgroup_limit(*_cgroups(tmp_path, proc, files)) == limit


def test_no_control_groups_means_no_limit(tmp_path):
    assert cgroup_limit(str(tmp_path / "missing"), str(tmp_path)) is None


def test_plan_runs_as_many_workers_as_the_budget_holds():
    need = tile_bytes(1_000_000, 1_000_000)
    logs = []
    mem = plan_memory([need // 2, need], 2 * need + 1, 4, None, logs.append)
    assert mem.workers == 2 and mem.worker_limit >= need and "2 worker(s) instead of 4" in logs[0]
    assert plan_memory([need], 10 * need, 4, None, logs.append).workers == 4
    assert plan_memory([need], need, None, None).workers is None


def test_the_helper_process_runs_only_where_the_budget_holds_it_too():
    alone, both = tile_bytes(500_000, 500_000), tile_bytes(500_000, 500_000, helper=True)
    assert both > alone
    logs = []
    assert plan_memory([alone], both, None, None, logs.append, [both]).helper and not logs
    tight = plan_memory([alone], both - 1, None, None, logs.append, [both])
    assert not tight.helper and "no helper process" in logs[0]
    assert not plan_memory([alone], 10 * both, 2, None, logs.append).helper


def test_a_tile_beyond_the_budget_stops_before_any_work():
    need = tile_bytes(1_000_000, 1_000_000)
    with pytest.raises(ResourceError, match="tile 1 needs about .* budget"):
        plan_memory([1, need], need - 1, None, None)
    with pytest.raises(ResourceError, match="--worker-memory"):
        plan_memory([need], 4 * need, 2, need // 2)


def test_context_counts_bound_the_points_of_each_context():
    rng = np.random.default_rng(2)
    xyz = rng.random((20_000, 3)) * [100, 60, 5]
    grid = CountGrid.covering(xyz.min(0), xyz.max(0))
    counts = grid.count(xyz)
    tiles = plan_from_counts(grid, counts, counts, 3_000)
    for margin in (0.0, 4.0, 30.0):
        bound = context_points(grid, counts, tiles, margin)
        real = [int(t.context_mask(xyz, margin).sum()) for t in tiles]
        assert all(b >= r for b, r in zip(bound, real))
        assert sum(bound) <= 1.2 * sum(real) + 200 * len(tiles)     # a close bound


def test_run_refuses_a_budget_no_tile_fits(tiny_scene, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ResourceError, match="needs about"):
        run(tiny_scene / "source.laz", tiny_scene / "target.laz", out, memory="100MB")
    assert not (out / "displacements.laz").exists()
    assert not list((out / ".tiles").glob("tile_*")) if (out / ".tiles").exists() else True
