"""The GPU scripts' dry-run mode: the same commands at the quick scale on a CPU."""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_study_b_dry_run_writes_study_b_files():
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "gpu_study_b.sh"), "--dry-run"], capture_output=True,
                          text=True, env={**os.environ, "PYTHON": sys.executable}, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    match = re.search(r"dry run: (\d+) result files under (\S+)", proc.stdout)
    assert match, proc.stdout[-2000:]
    results = Path(match.group(2))
    files = sorted(results.rglob("*.json"))
    assert len(files) == int(match.group(1)) > 0
    assert any(p.parts[-4] == "study_b" for p in files if len(p.parts) >= 4)
    assert not results.is_relative_to(ROOT)  # nothing written under the repository
