"""Tests of sspe.experiments.records: every committed file regenerates from what it records, or is a
listed exception with its reason; and each problem the audit looks for is found when planted in a
small repository that the test builds."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from sspe.config import make_config
from sspe.experiments import records as rec
from sspe.experiments.check import check_records, main as check_main
from sspe.scale.studies import SCALES

REPO = Path(__file__).resolve().parents[2]
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git not installed")


def test_every_committed_record_regenerates_or_is_a_listed_exception():
    found = rec.audit(REPO)
    unlisted = {p: v for p, v in found.items() if p not in rec.EXCEPTIONS}
    assert not unlisted, "files that do not regenerate from their record:\n" + "\n".join(
        f"{p}: {'; '.join(v)}" for p, v in unlisted.items())
    stale = [p for p in rec.EXCEPTIONS if p not in found]
    assert not stale, f"exceptions that no longer apply (remove them from EXCEPTIONS): {stale}"
    assert all(len(reason) > 40 for reason in rec.EXCEPTIONS.values())  # each says why, and what would fix it


def test_every_committed_file_has_a_record():
    assert rec.unrecorded(REPO) == []


@needs_git
def test_a_file_that_no_record_names_is_found(repo):
    root, first, _ = repo
    features = {"features_files": {"SSPE-r": "f_r.npz"}}
    _write(root, "book/results/c/study.json", {**_result("python -m sspe.experiments c", first),
                                               "kind": "study", "payload": features})
    for name in ("f_r.npz", "stray.npz"):
        (root / "book" / "results" / "c" / name).write_bytes(b"x")
    assert rec.unrecorded(root) == ["book/results/c/stray.npz"]


def test_the_committed_records_are_all_read():
    records = rec.read_records(REPO)
    kinds = {r.kind for r in records}
    assert {"results (evaluation)", "results (study)", "benchmark", "exported network", "training run"} <= kinds
    shipped = [r for r in records if r.path.name == "holepuncher_SSPE-ours.json"]
    assert [c.what for c in shipped[0].commands] == ["training", "export"]
    assert not rec.problems(shipped[0], REPO)  # the shipped model regenerates from its record


# --------------------------------------------------------------------------- planted problems
def _git(repo, *args):
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"}
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True,
                          env=env).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    """A git repository with two commits and the book's folders; (path, first commit, second)."""
    root = tmp_path / "repo"
    (root / "book" / "results").mkdir(parents=True)
    (root / "book" / "models").mkdir()
    _git(root, "init", "-q")
    commits = []
    for i in range(2):
        (root / f"f{i}").write_text(str(i))
        _git(root, "add", f"f{i}")
        _git(root, "commit", "-q", "-m", f"c{i}")
        commits.append(_git(root, "rev-parse", "HEAD"))
    return root, commits[0], commits[1]


def _write(root, rel, payload):
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload))
    return path


def _result(command, commit, dirty=False, **extra):
    return {"schema": "sspe-results/2", "kind": "evaluation",
            "provenance": {"command": command, "git": {"commit": commit, "dirty": dirty}}, **extra}


def _problems(root, rel):
    return rec.problems(rec.read_record(root / rel), root)


@needs_git
def test_a_clean_record_inside_the_repository_has_no_problem(repo):
    root, first, _ = repo
    _write(root, "book/results/a.json", _result("python -m sspe.experiments a --data data/synth/cpu "
                                                "--out book/results", first))
    assert _problems(root, "book/results/a.json") == []
    assert rec.audit(root) == {}


@needs_git
@pytest.mark.parametrize("command, dirty, commit, expected", [
    ("python -m sspe.bench train --out /work/bench.json", False, None, "a path outside the repository, /work/bench.json"),
    ("python -m sspe.e2e --model SSPE-r=/elsewhere/m.pt", False, None, "a path outside the repository, /elsewhere/m.pt"),
    ("python -m sspe.x --out ../sibling/r.json", False, None, "a path outside the repository, ../sibling/r.json"),
    ("python -m sspe.export --allow-unfinished --out book/models/m.pt", False, None,
     "a flag that bypasses a check, --allow-unfinished"),
    ("python -m sspe.experiments a", True, None, "a tree with uncommitted changes"),
    ("python -m sspe.experiments a", None, None, "a tree with uncommitted changes"),
    ("python -m sspe.experiments a", False, "0" * 40, "is not in the history of HEAD"),
    ("", False, None, "no command recorded"),
])
def test_each_planted_problem_is_found(repo, command, dirty, commit, expected):
    root, first, _ = repo
    _write(root, "book/results/a.json", _result(command, commit or first, dirty))
    found = _problems(root, "book/results/a.json")
    assert len(found) == 1 and expected in found[0], found


@needs_git
def test_a_network_trained_later_than_its_file_records_is_found(repo):
    root, first, second = repo
    training = {"command": "python -m sspe.train --threads 1", "git": {"commit": second, "dirty": False}}
    _write(root, "book/results/late.json", _result("python -m sspe.experiments b", first,
                                                   experiment={"training": training}))
    assert _problems(root, "book/results/late.json") == [
        f"training: trained at {second[:10]}, later than the file's {first[:10]}"]
    training["git"]["commit"] = first  # trained before (or at) the commit the file records: fine
    _write(root, "book/results/early.json", _result("python -m sspe.experiments b", second,
                                                    experiment={"training": training}))
    assert _problems(root, "book/results/early.json") == []


@needs_git
def test_an_exported_network_without_weights_or_with_mixed_threads_is_found(repo):
    root, first, _ = repo
    git = {"commit": first, "dirty": False}
    record = {"kind": "shipped-model", "model_file": "m.pt", "sha256": "0" * 64,
              "training": {"history": [{"command": "python -m sspe.train --threads 1", "git": git}],
                           "provenance": {"command": "python -m sspe.train --threads 2 --resume", "git": git}},
              "provenance": {"command": "python -m sspe.export --out book/models/m.pt", "git": git}}
    _write(root, "book/models/m.json", record)
    found = _problems(root, "book/models/m.json")
    assert found == ["training sessions with different thread counts (1, 2)",
                     "its weights (m.pt) are not in the repository"]
    (root / "book" / "models" / "m.pt").write_bytes(b"weights")
    assert "m.pt is not the file its record describes (sha256)" in _problems(root, "book/models/m.json")


@needs_git
def test_an_unfinished_training_run_is_found(repo):
    root, first, _ = repo
    run = {"command": "python -m sspe.train --out runs/x", "status": "interrupted", "final_step": 12,
           "provenance": {"git": {"commit": first, "dirty": False}}}
    _write(root, "book/models/runs/x/run.json", run)
    assert _problems(root, "book/models/runs/x/run.json") == ["an unfinished training run (interrupted at step 12)"]


@needs_git
def test_a_study_b_file_that_todays_command_would_not_write_is_found(repo):
    root, first, _ = repo
    scale = SCALES["cpu"]
    config = make_config("SSPE-r", scale.preset, **{**scale.b_overrides, "train.seed": 0}).to_dict()
    payload = _result("python -m sspe.experiments b", first, variant="SSPE-r", seed=0, config=config,
                      experiment={"study": "study_b", "scale": "cpu"})
    _write(root, "book/results/b.json", payload)
    assert _problems(root, "book/results/b.json") == []  # today's config
    config["loss"]["mining"] = "hardest" if config["loss"]["mining"] != "hardest" else "random"
    _write(root, "book/results/b.json", payload)
    assert _problems(root, "book/results/b.json") == [
        "today's Study B command builds another config: loss.mining"]


@needs_git
def test_check_fails_on_an_unlisted_problem_and_on_a_stale_exception(repo, monkeypatch):
    root, first, _ = repo
    _write(root, "book/results/a.json", _result("python -m sspe.x --out /tmp/a.json", first))
    lines = []
    assert not check_records(root, log=lines.append)
    assert any(line.startswith("  PROBLEM: book/results/a.json") for line in lines)
    monkeypatch.setattr("sspe.experiments.check.EXCEPTIONS", {"book/results/a.json": "written elsewhere"})
    lines = []
    assert check_records(root, log=lines.append) and any("known: book/results/a.json" in x for x in lines)
    monkeypatch.setattr("sspe.experiments.check.EXCEPTIONS", {"book/results/a.json": "written elsewhere",
                                                              "book/results/gone.json": "was removed"})
    lines = []
    assert not check_records(root, log=lines.append)
    assert any("STALE EXCEPTION: book/results/gone.json does not exist" in x for x in lines)
    (root / "book" / "results" / "study_a").mkdir()
    assert check_main(["--results", str(root / "book" / "results"), "--repo", str(root), "--studies", "",
                       "--no-models"]) == 1
