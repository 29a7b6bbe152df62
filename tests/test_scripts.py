"""The GPU scripts' dry-run mode: the same commands at the quick scale on a CPU."""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _dry_run(script: str) -> tuple[subprocess.CompletedProcess, Path, int]:
    """Run ``scripts/SCRIPT --dry-run``; returns the process, its results folder and the count it printed."""
    proc = subprocess.run(["bash", str(ROOT / "scripts" / script), "--dry-run"], capture_output=True,
                          text=True, env={**os.environ, "PYTHON": sys.executable}, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    match = re.search(r"dry run: (\d+) result files under (\S+)", proc.stdout)
    assert match, proc.stdout[-2000:]
    return proc, Path(match.group(2)), int(match.group(1))


def test_gpu_study_b_dry_run_writes_study_b_files():
    _, results, count = _dry_run("gpu_study_b.sh")
    files = sorted(results.rglob("*.json"))
    assert len(files) == count > 0
    assert any(p.parts[-4] == "study_b" for p in files if len(p.parts) >= 4)
    assert not results.is_relative_to(ROOT)  # nothing written under the repository


def test_gpu_table1_dry_run_trains_and_evaluates_each_variant_and_object():
    proc, results, count = _dry_run("gpu_table1.sh")
    files = sorted(p.relative_to(results).as_posix() for p in results.rglob("*.json"))
    expected = sorted(f"{split}/{variant}_{obj}.json" for split in ("lm", "lmo") for variant in ("SSPE-r", "SSPE-ours")
                      for obj in ("holepuncher", "glue"))
    assert files == expected and count == len(expected)
    assert len(re.findall(r"images/s \(median of 2 steps\)", proc.stdout)) == 4  # one throughput line per run
    assert not results.is_relative_to(ROOT)
