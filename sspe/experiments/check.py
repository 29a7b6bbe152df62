"""Do the committed result files come from the committed code? Audit every record, re-measure the
shipped models, and rerun one cell per study and compare.

First, the records: :func:`sspe.experiments.records.audit` reads what every file under
``book/results`` and ``book/models`` records (commands, commits, flags; bench files, model records and
exported networks included) and fails on a problem that :data:`sspe.experiments.records.EXCEPTIONS`
does not list with its reason. Then each shipped model under ``book/models`` is measured again from
its file on the data its record names (``all_*`` and ``check_*`` metrics, where that data is present),
with the thread count of its export, and compared exactly with its record. The field statistics
of the shipped models (``book/results/field_stats``) are measured again by the command each records
and compared exactly.

For each study folder under ``--results`` and each commit its files record, this picks one committed
file of that commit (the first in sorted order), reruns its cell with the code checked out now - the command recorded in its provenance, restricted to that file's object, seed and
variant (or option row), into a temporary results and cache folder, so nothing is loaded from a cache
- and compares the new file with the committed one: every per-image record and summary of every
method exactly (evaluation files), the clustering numbers and the stored features exactly (Study C).
It also reports the commits and dirty flags the study's files record. A study whose files come from
several commits (cells that a later change did not touch are not rerun) is thus checked at every one
of them against today's code. Exit status 1 on any difference, 2 on bad input.

    python -m sspe.experiments.check --results book/results [--studies study_a,study_c] [--no-models]

The rerun runs on this machine's CPU with one torch thread per job, as the studies do; results from
another CPU or library build may differ in the last bits (then the per-image errors differ slightly
and the check fails, by design: it checks reproduction, not closeness).
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from sspe import cli
from sspe.experiments.records import EXCEPTIONS, audit, read_records, unrecorded
from sspe.results import Evaluation, Result, load_results

__all__ = ["STUDIES", "pick_cell", "rerun_command", "compare", "check_study", "check_records", "check_models",
           "main"]

#: study folder -> the experiments CLI's study name. ``next/<study>`` holds a study's files being
#: regenerated cell by cell after a default changed, until they replace ``<study>``'s
#: (the chapters read both); its cells are checked as the study's.
STUDIES = {"study_a": "a", "study_c": "c", "study_d": "d", "head_design": "design", "triplet": "triplet",
           "next/study_a": "a"}
#: Scale folders whose files today's command no longer writes, with the reason: their cells are not
#: rerun (they would differ by design) and each says what replaces them.
STALE = {
    "study_a/cpu": "the pixel head; Study A's command trains the keypoint head since the head-design study, and "
                   "next/study_a/cpu, checked below, holds the cells regenerated so far",
    "study_a/cpu-long": "the pixel head (SSPE-m at m = 64, 8000 steps); to be regenerated with the keypoint head",
    "study_c/cpu": "features of Study A's pixel heads; Study C reads Study A's heads, regenerated with them",
}
_DROP = {"--out", "--work", "--objects", "--seeds", "--variants", "--workers"}


def pick_cell(files: list[Path]) -> Path:
    """The committed file whose cell is rerun: the first clustering or evaluation file in sorted order."""
    candidates = sorted(p for p in files if p.suffix == ".json" and not p.name.startswith("training_"))
    if not candidates:
        raise ValueError("no result file to check")
    return candidates[0]


def rerun_command(result: Result, study: str, out: Path, work: Path) -> list[str]:
    """The recorded command for ``study`` (a CLI study name, in place of e.g. ``all``) restricted to
    the result's cell, writing under ``out`` / ``work``."""
    argv = shlex.split(result.provenance.command)
    if argv[:3] != ["python", "-m", "sspe.experiments"]:
        raise ValueError(f"expected a 'python -m sspe.experiments' command, got {argv[:3]}")
    kept, skip = [], False
    for a in argv[3:]:
        if skip:
            skip = False
            continue
        if a in _DROP:
            skip = True
            continue
        if any(a.startswith(f"{d}=") for d in _DROP):
            continue
        kept.append(a)
    if not kept or kept[0].startswith("-"):
        raise ValueError(f"expected a study name after 'python -m sspe.experiments', got {argv}")
    kept[0] = study
    cell = ["--seeds", str(result.seed)]
    if result.kind == "evaluation":
        cell += ["--objects", result.object]
        row = result.experiment.get("option") or result.variant
        if row != "reference":  # the reference rows come with any variant of the cell
            cell += ["--variants", row]
        else:
            cell += ["--variants", "SSPE-r"]
    return [sys.executable, "-m", "sspe.experiments", *kept, *cell, "--out", str(out), "--work", str(work),
            "--workers", "1", "--no-progress"]


def _methods(result: Evaluation) -> dict:
    """Each method's summary without its timing, and its per-image records."""
    return {m: {"summary": {k: v for k, v in r.summary.to_json().items() if k != "time_per_image_s"},
                "per_image": r.per_image} for m, r in result.methods.items()}


def _same_record(committed, rerun) -> bool:
    """Every field the committed record holds is reproduced (a field recorded since, such as the
    translation's parts, may be new in the rerun)."""
    a, b = committed.to_json(), rerun.to_json()
    return all(k in b and b[k] == v for k, v in a.items())


def compare(committed: Path, rerun: Path) -> list[str]:
    """The differences between a committed file and its rerun (empty: identical)."""
    a, b = load_results(committed), load_results(rerun)
    if a.kind == "evaluation":
        ma, mb = _methods(a), _methods(b)
        diffs = [f"method {m}: only in one file" for m in sorted(set(ma) ^ set(mb))]
        for m in sorted(set(ma) & set(mb)):
            if ma[m]["summary"] != mb[m]["summary"]:
                diffs.append(f"method {m}: summary differs")
            same = sum(_same_record(x, y) for x, y in zip(ma[m]["per_image"], mb[m]["per_image"]))
            if same != len(ma[m]["per_image"]) or len(ma[m]["per_image"]) != len(mb[m]["per_image"]):
                diffs.append(f"method {m}: {same} of {len(ma[m]['per_image'])} per-image records equal")
        return diffs
    diffs = []
    for key in ("silhouette", "knn_purity", "cosine_separation", "cosine_separation_per_image"):
        if a.payload.get(key) != b.payload.get(key):
            diffs.append(f"{key}: {a.payload.get(key)} vs {b.payload.get(key)}")
    for name in a.payload.get("features_files", {}).values():
        with np.load(committed.parent / name) as fa, np.load(rerun.parent / name) as fb:
            if not np.array_equal(fa["features"], fb["features"]):
                diffs.append(f"{name}: features differ")
    return diffs


def check_study(results: Path, study: str, log=print) -> bool:
    """Rerun one cell of ``study`` (a folder under ``results``) per commit its files record and
    compare; True if every rerun is identical."""
    files = sorted((results / study).rglob("*.json"))
    if not files:
        raise ValueError(f"no result files under {results / study}")
    for folder, reason in STALE.items():
        stale = [p for p in files if (results / folder) in p.parents]
        if stale:
            log(f"{folder}: {len(stale)} files not rerun: {reason}")
            files = [p for p in files if p not in stale]
    if not files:
        return True
    states, commit_of = Counter(), {}
    for p in files:
        git = load_results(p).provenance.git or {}
        states[(str(git.get("commit"))[:10], git.get("dirty"))] += 1
        commit_of[p] = str(git.get("commit"))
    log(f"{study}: {len(files)} files; commit (dirty): " +
        ", ".join(f"{c} ({d}) x{n}" for (c, d), n in sorted(states.items())))
    if study == "study_c":
        files = [p for p in files if p.name.startswith("feature_clustering_") and p.parent.name != "end_to_end"]
    candidates = [p for p in files if p.suffix == ".json" and not p.name.startswith("training_")]
    commits = sorted({commit_of[p] for p in candidates})
    return all([_check_cell(results, study, pick_cell([p for p in candidates if commit_of[p] == c]), log)
                for c in commits])


def _check_cell(results: Path, study: str, cell: Path, log) -> bool:
    result = load_results(cell)
    with tempfile.TemporaryDirectory() as tmp:
        out, work = Path(tmp) / "results", Path(tmp) / "work"
        cmd = rerun_command(result, STUDIES[study], out, work)
        log(f"  rerun {cell.relative_to(results)}: {shlex.join(cmd[1:])}")
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            log(proc.stderr[-2000:])
            return False
        fresh = out / cell.relative_to(results / study.rpartition("/")[0])  # next/study_a: under next/
        if not fresh.is_file():
            log(f"  the rerun did not write {fresh.relative_to(out)}")
            return False
        diffs = compare(cell, fresh)
    log("  identical" if not diffs else "  DIFFERENT: " + "; ".join(diffs))
    return not diffs


def check_records(repo: Path, log=print) -> bool:
    """The audit of every record under ``repo`` (:mod:`sspe.experiments.records`); True if each
    problem is a listed exception, each exception still applies and every file has a record."""
    found = audit(repo)
    ok = True
    for path, listed in sorted(found.items()):
        if path in EXCEPTIONS:
            log(f"  known: {path}: {EXCEPTIONS[path]}")
        else:
            ok = False
            log(f"  PROBLEM: {path}: " + "; ".join(listed))
    for path in sorted(set(EXCEPTIONS) - set(found)):
        ok = False
        log(f"  STALE EXCEPTION: {path} " + ("regenerates now" if (repo / path).exists() else "does not exist")
            + ": remove it from sspe.experiments.records.EXCEPTIONS")
    for path in unrecorded(repo):
        ok = False
        log(f"  NO RECORD: {path}: no record under book/ names it")
    log(f"records: {len(read_records(repo))} files, {len(found)} that do not regenerate from their record, "
        f"{sum(p not in EXCEPTIONS for p in found)} of them unlisted")
    return ok


def _export_threads(record: dict) -> int | None:
    argv = shlex.split(record["provenance"].get("command", ""))
    return int(argv[argv.index("--threads") + 1]) if "--threads" in argv else None


def check_models(repo: Path, log=print) -> bool:
    """Measure each shipped model under ``repo/book/models`` again on the data its record names and
    compare every recorded metric exactly; True if all agree (data that is absent is skipped, said)."""
    import torch

    from sspe.export import measure, read_record

    ok = True
    for model in sorted((repo / "book" / "models").glob("*.pt")):
        record = read_record(model)  # the file is the one its record describes (sha256, size)
        threads, before = _export_threads(record), torch.get_num_threads()
        if threads:
            torch.set_num_threads(threads)
        try:
            for key, recorded in record["metrics"].items():
                if not key.startswith(("all_", "check_")):
                    continue
                data = repo / recorded["data"]
                if not (data / ".complete").is_file():
                    log(f"  {model.name} {key}: {recorded['data']} is not here; not checked")
                    continue
                again = measure(model, data, recorded["split"])
                diffs = [k for k in recorded if k not in ("data", "eval_s") and again.get(k) != recorded[k]]
                ok &= not diffs
                log(f"  {model.name} {key} ({recorded['n_images']} images of {recorded['data']}): "
                    + ("identical" if not diffs else "DIFFERENT: " + ", ".join(diffs)))
        finally:
            torch.set_num_threads(before)
    return ok


def check_fields(repo: Path, log=print) -> bool:
    """Rerun the command each field-statistics file under ``repo/book/results/field_stats`` records
    (:mod:`sspe.experiments.field_stats`, its ``--out`` a temporary file) and compare everything but
    the provenance exactly; True if all agree (a file whose data is absent is skipped, said)."""
    import json
    import os

    ok = True
    for path in sorted((repo / "book" / "results" / "field_stats").glob("*.json")):
        committed = json.loads(path.read_text())
        argv = shlex.split(committed["provenance"]["command"])
        if not (repo / committed["data"] / ".complete").is_file():
            log(f"  {path.name}: {committed['data']} is not here; not checked")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            fresh = Path(tmp) / path.name
            out = argv.index("--out") + 1
            cmd = [sys.executable, *argv[1:out], str(fresh), *argv[out + 1:]]
            env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo.resolve()), os.environ.get("PYTHONPATH", "")])}
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=repo, env=env)
            if proc.returncode != 0:
                log(f"  {path.name}: the rerun failed: {proc.stderr[-2000:]}")
                ok = False
                continue
            again = json.loads(fresh.read_text())
        diffs = [k for k in sorted(set(committed) | set(again)) if k != "provenance" and committed.get(k) != again.get(k)]
        ok &= not diffs
        log(f"  {path.name}: " + ("identical" if not diffs else "DIFFERENT: " + ", ".join(diffs)))
    return ok


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sspe.experiments.check", description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="book/results", help="results root (default book/results)")
    parser.add_argument("--studies", default=",".join(STUDIES),
                        help=f"comma-separated, of {list(STUDIES)} ('' for none)")
    parser.add_argument("--repo", default=".", help="the repository root whose records are audited (default .)")
    parser.add_argument("--no-models", action="store_true",
                        help="do not measure the shipped models again (their records and field statistics)")
    return cli.main(parser, _main, argv)


def _main(args, argv: list[str]) -> int:
    studies = [s for s in args.studies.split(",") if s]
    bad = [s for s in studies if s not in STUDIES]
    if bad:
        raise ValueError(f"--studies: unknown {bad}; expected some of {list(STUDIES)}")
    results, repo = Path(args.results), Path(args.repo)
    missing = [s for s in studies if not (results / s).is_dir()]
    if missing:
        raise FileNotFoundError(f"--results {results}: no folder for {missing}")
    if not (repo / "book").is_dir():
        raise FileNotFoundError(f"--repo {repo}: no book/ folder (expected the repository root)")
    records = check_records(repo)
    models = True if args.no_models else check_models(repo) & check_fields(repo)
    ok = [check_study(results, s) for s in studies]
    print(f"records {'consistent' if records else 'NOT consistent'}; shipped models "
          f"{'not measured' if args.no_models else 'reproduced' if models else 'NOT reproduced'}; "
          f"{sum(ok)} of {len(ok)} studies reproduced exactly")
    return 0 if records and models and all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
