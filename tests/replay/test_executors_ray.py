"""npc eval on a local Ray gives the same runs, bit for bit, as --jobs 1 (replay.executors)."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from pathlib import Path

import pytest

from replay.executors import ExecutorSpec, run_tasks

ROOT = Path(__file__).resolve().parents[2]
# the smallest eval that still drives through the gateway: 2 runs of 1.5 km, no approach
ARGS = ["eval", "--quick", "--methods", "cc,pcc", "--scenarios", "crest", "--speeds", "20",
        "--distance", "1500", "--approach", "0", "--no-plots", "--no-progress"]


def _npc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "import sys; from gateway.cli import main; "
                           "sys.exit(main(sys.argv[1:]))", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)


def _runs_without_wall(path: Path) -> list[dict[str, str]]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    for row in rows:
        del row["wall_s"]  # the only field that is not a function of the spec
    return rows


def test_ray_needs_its_flag_and_the_address_needs_ray() -> None:
    with pytest.raises(ValueError, match="--ray-address needs --executor ray"):
        ExecutorSpec("local", 2, "auto")
    with pytest.raises(ValueError, match="executor must be one of local, ray"):
        ExecutorSpec("dask", 2)
    assert list(run_tasks(abs, [-1, -2], ExecutorSpec("local", 1))) == [1, 2]


@pytest.mark.slow
def test_eval_on_a_local_ray_matches_jobs_1_bit_for_bit(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the [cluster] extra (ray) is not installed")
    one = _npc(*ARGS, "--jobs", "1", "--out", str(tmp_path / "one"))
    assert one.returncode == 0, one.stderr
    ray = _npc(*ARGS, "--jobs", "2", "--executor", "ray", "--out", str(tmp_path / "ray"))
    assert ray.returncode == 0, ray.stderr
    a, b = tmp_path / "one", tmp_path / "ray"
    rows = _runs_without_wall(a / "runs.csv")
    assert [r["method"] for r in rows] == ["cc", "pcc"] and all(r["status"] == "ok"
                                                                 for r in rows)
    assert _runs_without_wall(b / "runs.csv") == rows
    series = sorted(p.name for p in (a / "runs").iterdir())
    assert series == sorted(p.name for p in (b / "runs").iterdir()) and len(series) == 2
    for name in series:  # every sample of every series, byte for byte
        assert (a / "runs" / name).read_bytes() == (b / "runs" / name).read_bytes()
