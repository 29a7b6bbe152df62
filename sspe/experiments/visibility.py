"""Where the heads lose under occlusion: every method's errors by visible fraction.

Reads evaluation files (Study A, the head-design study, or any folder of them) and pools, per
method and per bin of the instances' visible fraction (``visib_fract``), over objects and seeds:
the number of records, the ADD(-S) recall, and the medians of the ADD(-S) error and of the
translation error in % of the object's diameter, of the rotation error (deg) and, where the files
record them, of the translation's parts along the viewing ray (depth) and across it (lateral, the
image-plane part). A head that anchors its translation on the visible pixels fails as the object is
hidden: this table says which part of the pose fails and from which visible fraction on.

Methods are the files' method names with the voting key shown as ``voting``: the five heads, RANSAC
voting + PnP on the whole field, and the reference rows (the keypoint head, voting on the head's own
vectors). A method found in several files of one object and seed (voting is in each of them) is
counted once. Invalid poses count as failures in the recall and as infinite errors in the medians.

Output: one study file (``study == "visibility"``), written by

    python -m sspe.experiments.visibility --results book/results/study_a/cpu --split test_lmo \
        --out book/results/visibility/study_a_cpu_test_lmo.json
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from sspe import cli
from sspe.provenance import provenance
from sspe.rundir import claim_output
from sspe.results import SCHEMA, Table, as_results, load_results, write_results

__all__ = ["EDGES", "COARSE_EDGES", "visibility_bin", "by_visibility", "payload", "table", "main"]

#: Bin edges of the visible fraction (the last bin includes 1.0).
EDGES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
#: Three bins: heavily hidden, partly hidden, (almost) whole.
COARSE_EDGES = (0.0, 0.5, 0.8, 1.0)
_QUANTITIES = ("add_pct", "trans_pct", "rot_deg", "depth_pct", "lateral_pct")


def visibility_bin(visib: float, edges) -> int | None:
    """The index of the bin of ``edges`` (left-closed, the last closed) that holds ``visib``; None outside or NaN."""
    if visib is None or not math.isfinite(visib):
        return None
    for b in range(len(edges) - 1):
        if visib < edges[b + 1] or (b == len(edges) - 2 and visib <= edges[-1]):
            return b if visib >= edges[b] else None
    return None


def _median(values: list) -> float | None:
    return float(np.median(values)) if values else None


def by_visibility(results, split: str, edges=EDGES) -> dict:
    """{method: [one dict per bin]} pooled over every file of ``split`` (objects and seeds).

    Each bin: ``lo``, ``hi``, ``n`` (records), ``recall`` (% ADD(-S) within 0.1 d), ``median_add_pct``,
    ``median_trans_pct``, ``median_depth_pct``, ``median_lateral_pct`` (% of the diameter),
    ``median_rot_deg``; a median is None where no record of the bin has that field (depth and lateral
    exist only in files written since they were recorded) or the bin is empty; invalid records count
    as infinite errors (a median of inf is written as None with ``n_invalid`` saying why).

    Args:
        results: typed evaluation results or a folder of them (others are ignored).
        split: the test split pooled. edges: increasing bin edges in [0, 1].
    """
    edges = tuple(float(e) for e in edges)
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])) or edges[0] < 0 or edges[-1] > 1:
        raise ValueError(f"expected increasing bin edges within [0, 1], got {edges}")
    results = [r for r in as_results(results, "evaluation") if r.split == split]
    if not results:
        raise ValueError(f"no evaluation file of split {split!r} among the results")
    cells = defaultdict(lambda: [defaultdict(list) for _ in range(len(edges) - 1)])
    seen = set()  # (method, object, seed): voting is in every file of an object and seed, counted once
    for r in results:
        for name, method in r.methods.items():
            if (name, r.object, r.seed) in seen:
                continue
            seen.add((name, r.object, r.seed))
            d, share = method.summary.diameter_mm, method.summary.add_threshold
            if d is None or share is None:
                raise ValueError(f"{r.object} seed {r.seed} ({name}): the file records no diameter_mm and "
                                 "add_threshold, needed for errors in % of the diameter")
            threshold = share * d
            for rec in method.per_image:
                b = visibility_bin(rec.visib_fract, edges)
                if b is None:
                    continue
                cell = cells[name][b]
                cell["n"].append(1)
                if not rec.valid or rec.add_error_mm is None:
                    cell["invalid"].append(1)
                    cell["correct"].append(0)
                    for q in _QUANTITIES:
                        cell[q].append(math.inf)
                    continue
                cell["correct"].append(int(rec.add_error_mm < threshold))
                cell["add_pct"].append(100.0 * rec.add_error_mm / d)
                if rec.trans_err_mm is not None:
                    cell["trans_pct"].append(100.0 * rec.trans_err_mm / d)
                if rec.rot_err_deg is not None:
                    cell["rot_deg"].append(rec.rot_err_deg)
                if rec.depth_err_mm is not None:
                    cell["depth_pct"].append(100.0 * rec.depth_err_mm / d)
                    cell["lateral_pct"].append(100.0 * rec.lateral_err_mm / d)
    out = {}
    for name, bins in sorted(cells.items()):
        rows = []
        for b, cell in enumerate(bins):
            n = len(cell["n"])
            row = {"lo": edges[b], "hi": edges[b + 1], "n": n, "n_invalid": len(cell["invalid"]),
                   "recall": 100.0 * sum(cell["correct"]) / n if n else None}
            for q in _QUANTITIES:
                m = _median(cell[q])
                row[f"median_{q}"] = m if m is not None and math.isfinite(m) else None
            rows.append(row)
        out[name] = rows
    return out


def payload(results_dir: str | Path, split: str, edges=EDGES, command: str = "") -> dict:
    """The study file of :func:`by_visibility` over the evaluation files under ``results_dir``."""
    start = time.perf_counter()
    results_dir = Path(results_dir)
    files = sorted(p for p in results_dir.rglob("*.json") if not p.name.startswith("."))
    results = [r for r in (load_results(p) for p in files) if r.kind == "evaluation"]
    pooled = by_visibility(results, split, edges)
    used = [r for r in results if r.split == split]
    return {"schema": SCHEMA, "kind": "study", "study": "visibility", "split": split,
            "config": {"edges": list(edges), "source": str(results_dir)},
            "payload": {"bins": pooled, "edges": list(edges), "source": str(results_dir),
                        "files": len(used), "objects": sorted({r.object for r in used}),
                        "seeds": sorted({int(r.seed) for r in used})},
            "provenance": {**provenance(command), "wall_time_s": round(time.perf_counter() - start, 3)}}


def table(study, methods=None) -> Table:
    """The study file's bins as a table: per method and bin, records, recall and the medians."""
    p = study.payload if hasattr(study, "payload") else study["payload"]
    rows = []
    for name, bins in p["bins"].items():
        if methods is not None and name not in methods:
            continue
        for b in bins:
            rows.append([name, f"{b['lo']:.1f}-{b['hi']:.1f}", b["n"],
                         *(None if b[k] is None else round(b[k], 1)
                           for k in ("recall", "median_add_pct", "median_trans_pct", "median_depth_pct",
                                     "median_lateral_pct", "median_rot_deg"))])
    return Table("Errors by visible fraction",
                 ["method", "visible", "records", "ADD(-S) %", "median ADD (% d)", "median translation (% d)",
                  "median depth (% d)", "median lateral (% d)", "median rotation (deg)"], rows,
                 [f"Pooled over {len(p['objects'])} object(s) and {len(p['seeds'])} seed(s) of {p['source']}; "
                  "depth and lateral: the translation error along and across the true viewing ray "
                  "('-': not recorded by these files)."])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sspe.experiments.visibility",
                                     description="every method's errors by visible fraction, from result files")
    parser.add_argument("--results", required=True, help="folder of evaluation files, e.g. book/results/study_a/cpu")
    parser.add_argument("--split", default="test_lmo", help="test split (default test_lmo)")
    parser.add_argument("--edges", default=",".join(str(e) for e in EDGES),
                        help=f"comma-separated bin edges of the visible fraction (default {EDGES})")
    parser.add_argument("--out", required=True, help="the study file to write (.json)")
    return parser


def _run(args, argv) -> int:
    try:
        edges = tuple(float(e) for e in args.edges.split(","))
    except ValueError:
        raise ValueError(f"--edges: expected comma-separated numbers, got {args.edges!r}") from None
    if not Path(args.results).is_dir():
        raise FileNotFoundError(f"--results: folder {args.results} does not exist")
    out = Path(args.out)
    if out.suffix != ".json":
        raise ValueError(f"--out: expected a .json file, got {args.out}")
    command = "python -m sspe.experiments.visibility " + " ".join(argv)
    with claim_output(out, {"--results": args.results}):  # not in --results (read as an input next time)
        write_results(out, payload(args.results, args.split, edges, command))
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
