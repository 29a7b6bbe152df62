"""Do the committed files regenerate from what they record? An audit of every record under
``book/results/`` and ``book/models/``, without running anything.

A record is what a file says made it: the command lines (a file may name several: a network's
training sessions and its export, a study's training run and its evaluation) and the git state of
each. :func:`read_records` finds them in every kind of file the repository commits (result files,
benchmark files, shipped-model and exported-network records, the ``run.json`` of kept training runs);
:func:`problems` lists what stops one from regenerating from a clean clone:

* a path outside the repository in a command (an absolute path, or one that climbs out with ``..``);
* a tree with uncommitted changes, or no commit, or a commit that is not in the history of ``HEAD``;
* a flag that bypasses a check (:data:`BYPASS_FLAGS`, e.g. ``--allow-unfinished``);
* a network trained at a later commit than the file records, or in sessions with different thread
  counts (a CPU run's float summation order depends on them, so the weights do not repeat);
* an exported network whose weights are not in the repository, or a shipped model whose file is not
  the one its record describes (sha256);
* a training run that did not finish (its command reruns it past the step it was stopped at);
* a Study B file whose recorded config is not what today's Study B command builds for its cell.

:data:`EXCEPTIONS` lists, with the reason, the committed files known to fail this audit; the tests
(``tests/experiments/test_records.py``) fail on any other problem and on an exception that no longer
applies. ``python -m sspe.experiments.check`` runs the audit before it reruns the studies' cells.
"""

from __future__ import annotations

import functools
import json
import shlex
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from sspe.provenance import sha256_file
from sspe.rundir import is_lock

__all__ = ["BYPASS_FLAGS", "EXCEPTIONS", "Command", "Record", "read_records", "problems", "unrecorded", "audit"]

#: Command-line flags that skip a check of the program they are given to.
BYPASS_FLAGS = ("--allow-unfinished", "--allow-other-model")
#: Committed files that do not regenerate from their record, with the reason (paths from the
#: repository root). Kept because a chapter reads them; each says what would make it regenerate.
EXCEPTIONS = {
    "book/results/bench/train.json":
        "the benchmark wrote to a path outside the repository (--out /work/bench_train.json) and was copied "
        "in; `make bench` on a quiet 2-core machine writes it in place",
    "book/results/bench/chapters_default.json":
        "a full book build into /tmp (--output, --record-times) copied in; `python scripts/build_book.py "
        "--record-times book/results/bench/chapters_default.json` rewrites it (hours at the cpu scale)",
    "book/results/end_to_end/holepuncher_SSPE-r_seed0.json":
        "the SSPE-r network of the cpu-e2e recipe: exported with --allow-unfinished from a checkpoint that is "
        "not in the repository, its training resumed with 2 threads after a first session with 1, and its "
        "weights not committed; retraining it (about an hour on 2 cores) with one thread count and exporting "
        "the finished run replaces it",
    "book/results/study_c/cpu-e2e/end_to_end/feature_clustering_holepuncher_seed0.json":
        "the SSPE-r features come from weights outside the repository (the network of "
        "end_to_end/holepuncher_SSPE-r_seed0.json); committing those weights, or retraining them, makes "
        "`python -m sspe.experiments.e2e_features` rerunnable",
    "book/models/recipe_runs/few-pixel-mask/run.json":
        "the log of a failed run kept for chapter 6 (stopped by SIGTERM once the failure was clear): its "
        "command at its commit repeats the log up to that step, not the file's status",
    "book/models/recipe_runs/pose-loss-in-mm/run.json":
        "the log of a failed run kept for chapter 6 (stopped by SIGTERM once the failure was clear): its "
        "command at its commit repeats the log up to that step, not the file's status",
    **{f"book/results/study_b/cpu/{name}.json":
       "Study B at the cpu preset, written before the head's defaults changed (translation, pose unit, "
       "mining) and with 25 test images instead of today's every instance: today's `make results-b` "
       "would write other files; its eggbox network was trained at a later commit than the files "
       "record. Regenerating it is a Study B run (hours); the chapters read it as the cpu preset's "
       "end-to-end evidence"
       for name in ("eggbox/SSPE-lc_test_lm_seed0", "eggbox/SSPE-lc_test_lmo_seed0", "eggbox/training_SSPE-lc_seed0",
                    "holepuncher/SSPE-lc_test_lm_seed0", "holepuncher/SSPE-lc_test_lmo_seed0",
                    "holepuncher/SSPE-r_test_lm_seed0", "holepuncher/SSPE-r_test_lmo_seed0",
                    "holepuncher/training_SSPE-lc_seed0", "holepuncher/training_SSPE-r_seed0")},
}


@dataclass(frozen=True)
class Command:
    """One recorded command line and the git state it ran at (``git`` None: none recorded)."""

    what: str
    command: str
    git: dict | None


@dataclass
class Record:
    """What one committed file records: its kind and its commands (first the ones that made its
    inputs, last the one that wrote it); ``payload`` is the parsed file."""

    path: Path
    kind: str
    commands: list[Command]
    payload: dict = field(repr=False, default_factory=dict)


def _git(provenance: dict | None) -> dict | None:
    return (provenance or {}).get("git") if isinstance(provenance, dict) else None


def _export_commands(d: dict) -> list[Command]:
    training = d.get("training", {})
    out = [Command(f"training session {i}", h.get("command", ""), h.get("git"))
           for i, h in enumerate(training.get("history", []) or [])]
    prov = training.get("provenance", {})
    out.append(Command("training", prov.get("command", training.get("command", "")), _git(prov)))
    out.append(Command("export", d["provenance"].get("command", ""), _git(d["provenance"])))
    return out


def _kind(path: Path, d: dict) -> str:
    if path.name == "run.json":
        return "training run"
    if d.get("kind") == "shipped-model":
        return "exported network"
    if "schema" in d:
        return f"results ({d.get('kind')})"
    if "benchmark" in d or d.get("kind") == "chapter-times":
        return "benchmark"
    return str(d.get("kind", "other"))


def read_record(path: Path) -> Record:
    """The :class:`Record` of one committed JSON file."""
    d = json.loads(path.read_text(encoding="utf-8"))
    kind = _kind(path, d)
    if kind == "exported network":
        commands = _export_commands(d)
    elif kind == "training run":
        commands = [Command("training", d.get("command", ""), _git(d.get("provenance")))]
    else:
        commands = []
        training = d.get("experiment", {}).get("training") if isinstance(d.get("experiment"), dict) else None
        if isinstance(training, dict) and training.get("command") and training.get("git") is not None:
            commands.append(Command("training", training["command"], training.get("git")))
        prov = d.get("provenance", {})
        commands.append(Command("written by", prov.get("command", ""), _git(prov)))
    return Record(path, kind, commands, d)


def read_records(repo: Path) -> list[Record]:
    """Every record under ``book/results`` and ``book/models`` of ``repo``: the JSON files, which
    include the records of the ``.npz`` and ``.pt`` files beside them."""
    files = sorted(p for folder in ("book/results", "book/models") for p in (repo / folder).rglob("*.json"))
    return [read_record(p) for p in files if p.name not in ("config.json",)]


def _run_git(repo: Path, *args: str) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None


@functools.lru_cache(maxsize=None)
def _ancestor(repo: Path, commit: str, of: str = "HEAD") -> bool | None:
    """Whether ``commit`` is in the history of ``of``: False also for a commit the repository does
    not hold; None where git cannot tell (no git, not a checkout, a shallow clone)."""
    shallow = _run_git(repo, "rev-parse", "--is-shallow-repository")
    if shallow is None or shallow.returncode != 0 or shallow.stdout.strip() != "false":
        return None
    known = _run_git(repo, "cat-file", "-e", f"{commit}^{{commit}}")
    if known is None or known.returncode != 0:
        return False
    proc = _run_git(repo, "merge-base", "--is-ancestor", commit, of)
    return None if proc is None else {0: True, 1: False}.get(proc.returncode)


def _outside(argv: list[str]) -> list[str]:
    """The arguments of a command that name paths outside the repository."""
    out = []
    for arg in argv:
        for part in arg.split("="):  # --set key=value, --model NAME=PATH
            if part.startswith(("/", "~")) or part == ".." or part.startswith("../") or "/../" in part:
                out.append(part)
    return out


def _threads(command: str) -> str | None:
    argv = shlex.split(command)
    for i, a in enumerate(argv):
        if a == "--threads" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--threads="):
            return a.split("=", 1)[1]
    return None


def _study_b_drift(d: dict) -> list[str]:
    """The config keys of a Study B file of one network (an evaluation, a training curve) that
    today's Study B command sets otherwise for the same variant and seed."""
    from sspe.config import make_config
    from sspe.scale.studies import SCALES

    scale = SCALES.get(d.get("experiment", {}).get("scale"))
    if scale is None or not d.get("variant") or d.get("seed") is None or "model" not in d.get("config", {}):
        return []  # not one network's file (a study-wide file)
    today = make_config(d["variant"], scale.preset, **{**scale.b_overrides, "train.seed": int(d["seed"])}).to_dict()

    def flat(x, prefix=""):
        out = {}
        for k, v in x.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    recorded, now = flat(d.get("config", {})), flat(today)
    return sorted(k for k in set(recorded) & set(now) if recorded[k] != now[k] and k not in ("preset",))


def problems(record: Record, repo: Path) -> list[str]:
    """What stops ``record``'s file from regenerating from its record in a clean clone (module docstring)."""
    out = []
    for c in record.commands:
        if not c.command:
            out.append(f"{c.what}: no command recorded")
            continue
        argv = shlex.split(c.command)
        out += [f"{c.what}: a path outside the repository, {p}" for p in _outside(argv)]
        out += [f"{c.what}: a flag that bypasses a check, {f}" for f in BYPASS_FLAGS if f in argv]
        commit = (c.git or {}).get("commit")
        if not commit:
            out.append(f"{c.what}: no commit recorded")
        elif c.git.get("dirty") is not False:
            out.append(f"{c.what}: a tree with uncommitted changes at {commit[:10]}")
        elif _ancestor(repo.resolve(), commit) is False:
            out.append(f"{c.what}: commit {commit[:10]} is not in the history of HEAD")
    trained = [c for c in record.commands if c.what.startswith("training")]
    written = record.commands[-1].git or {}
    for c in trained:
        a, b = (written.get("commit"), (c.git or {}).get("commit"))
        if record.kind.startswith("results") and a and b and a != b and _ancestor(repo.resolve(), a, b):
            out.append(f"{c.what}: trained at {b[:10]}, later than the file's {a[:10]}")
    threads = {t for c in trained if (t := _threads(c.command)) is not None}
    if len(threads) > 1:
        out.append(f"training sessions with different thread counts ({', '.join(sorted(threads))})")
    d = record.payload
    if record.kind == "exported network":
        weights = record.path.with_name(d.get("model_file", ""))
        if not weights.is_file():
            out.append(f"its weights ({d.get('model_file')}) are not in the repository")
        elif d.get("sha256") != sha256_file(weights):
            out.append(f"{weights.name} is not the file its record describes (sha256)")
    if record.kind == "training run" and d.get("status") != "finished":
        out.append(f"an unfinished training run ({d.get('status')} at step {d.get('final_step')})")
    if d.get("experiment", {}).get("study") == "study_b" and (drift := _study_b_drift(d)):
        out.append("today's Study B command builds another config: " + ", ".join(drift))
    return out


def unrecorded(repo: Path) -> list[str]:
    """The files under ``book/results`` and ``book/models`` that no record accounts for: not a JSON
    record itself, not a study's features file (``payload.features_files``) or an exported network's
    weights (``model_file``), and not a file of a kept training run (beside its ``run.json``)."""
    named = set()
    for r in read_records(repo):
        d = r.payload
        names = list((d.get("payload", {}) or {}).get("features_files", {}).values()) if "payload" in d else []
        names += [d["model_file"]] if d.get("model_file") else []
        named |= {(r.path.parent / n).resolve() for n in names}
        if r.kind == "training run":
            named |= {p.resolve() for p in r.path.parent.iterdir()}
    files = (p for folder in ("book/results", "book/models") for p in (repo / folder).rglob("*") if p.is_file())
    return sorted(p.relative_to(repo).as_posix() for p in files
                  if p.suffix != ".json" and not is_lock(p) and p.resolve() not in named)


def audit(repo: Path) -> dict[str, list[str]]:
    """{file (relative to ``repo``): its problems} for every record with at least one."""
    out = {}
    for record in read_records(repo):
        found = problems(record, repo)
        if found:
            out[record.path.relative_to(repo).as_posix()] = found
    return out
