"""Speed of the learned pose estimator against RANSAC voting + PnP (Section 1's motivation).

The paper replaces the RANSAC-based pose estimator because, after Hu et al. (2020), it is costly
when there are many correspondences, while a learned head reads a fixed number of them. The numbers
come from ``python -m sspe.bench model --out FILE.json`` (:mod:`sspe.bench.model`); this module reads
that file and draws it:

* :func:`load_bench` reads and checks a result file;
* :func:`provenance_table`, :func:`settings_table`, :func:`voting_table`, :func:`network_table`: its
  parts as :class:`sspe.results.Table`;
* :func:`loglog_slope`: the exponent k of time ~ m^k;
* :func:`plot_time_vs_correspondences` (log-log) and :func:`plot_speedup`: the figures.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from sspe.provenance import read_json
from sspe.results import Table
from sspe.viz.style import COLOURS

__all__ = ["BENCH_COMMAND", "load_bench", "voting_arrays", "head_seconds", "loglog_slope", "provenance_table",
           "settings_table", "voting_table", "network_table", "plot_time_vs_correspondences", "plot_speedup"]

#: The command that writes the book's result file (run from the repository root).
BENCH_COMMAND = "python -m sspe.bench model --out book/results/bench/model.json"
_KEYS = ("benchmark", "quick", "provenance", "settings", "pvnet_forward", "pose_head", "voting_pnp")


def load_bench(path: str | os.PathLike) -> dict:
    """Read a result file of ``python -m sspe.bench model`` and check its structure.

    Raises:
        FileNotFoundError: no such file (the message gives :data:`BENCH_COMMAND`).
        ValueError: not JSON, another benchmark, a missing key, or no voting rows.
    """
    result = read_json(path, f"benchmark result {path} does not exist; write it with `{BENCH_COMMAND}`")
    return _check(result, str(path))


def _check(result, source: str = "result") -> dict:
    if not isinstance(result, dict):
        raise ValueError(f"{source}: expected a JSON object, got {type(result).__name__}")
    missing = [k for k in _KEYS if k not in result]
    if missing:
        raise ValueError(f"{source}: missing key(s) {missing} of a `python -m sspe.bench model` result")
    if result["benchmark"] != "model":
        raise ValueError(f"{source}: expected benchmark 'model', got {result['benchmark']!r}")
    rows = result["voting_pnp"]
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{source}: expected at least one row in 'voting_pnp', got {rows!r}")
    for i, row in enumerate(rows):
        for key in ("m", "all_pixels", "voting", "pnp", "total_median_s"):
            if key not in row:
                raise ValueError(f"{source}: voting_pnp[{i}] is missing key {key!r}")
    return result


def voting_arrays(result: Mapping) -> dict[str, np.ndarray]:
    """The voting rows as arrays, sorted by m.

    Returns:
        ``m`` (R,) voting pixels per keypoint; ``voting_s``, ``pnp_s`` (NaN where PnP did not run),
        ``total_s`` median seconds; ``kpt_error_px``, ``rotation_error_deg`` (NaN where None);
        ``all_pixels`` (R,) bool.
    """
    rows = sorted(_check(dict(result))["voting_pnp"], key=lambda r: r["m"])

    def num(x):
        return np.nan if x is None else float(x)

    return {
        "m": np.array([r["m"] for r in rows], dtype=np.float64),
        "voting_s": np.array([r["voting"]["median_s"] for r in rows], dtype=np.float64),
        "pnp_s": np.array([num(r["pnp"]["median_s"]) if r["pnp"] else np.nan for r in rows]),
        "total_s": np.array([r["total_median_s"] for r in rows], dtype=np.float64),
        "kpt_error_px": np.array([num(r.get("kpt_error_px")) for r in rows]),
        "rotation_error_deg": np.array([num(r.get("rotation_error_deg")) for r in rows]),
        "all_pixels": np.array([bool(r["all_pixels"]) for r in rows]),
    }


def head_seconds(result: Mapping) -> dict[str, float]:
    """Median seconds of the pose head: ``sampled`` (on sampled vectors) and ``dense`` (sampling from the
    fields included); empty when the benchmark skipped the head."""
    head = _check(dict(result))["pose_head"]
    return {k: float(head[k]["median_s"]) for k in ("sampled", "dense") if k in head}


def loglog_slope(x, y) -> float:
    """Least-squares slope of log y against log x: the k of y ~ x^k.

    Args:
        x, y: (R,) positive values, R >= 2 (non-finite pairs are dropped).
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"expected x and y of the same shape (R,), got {x.shape} and {y.shape}")
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2 or np.unique(x[ok]).size < 2:
        raise ValueError(f"expected at least 2 distinct positive finite points, got {int(ok.sum())}")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def provenance_table(result: Mapping) -> Table:
    """Where and how the numbers were measured: command, device, threads, versions, commit, date."""
    result = _check(dict(result))
    prov = result["provenance"]
    git = prov.get("git") or {}
    commit = git.get("commit") or "unknown"
    if git.get("dirty"):
        commit += " (with uncommitted changes)"
    settings = result["settings"]
    rows = [["command", prov.get("command", "?")],
            ["device", f"{prov.get('device', '?')} ({prov.get('device_name', '?')})"],
            ["torch threads", prov.get("threads", "?")],
            ["CPU cores", (prov.get("hardware") or {}).get("cpu_count", "?")],
            ["torch", (prov.get("versions") or {}).get("torch", "?")],
            ["git commit", commit],
            ["date", prov.get("date", "?")],
            ["timed calls per row (median reported)", f"{settings.get('repeats', '?')} "
                                                      f"(+ {settings.get('warmup', '?')} warm-up)"],
            ["quick mode", "yes" if result["quick"] else "no"]]
    return Table("Provenance of the benchmark file", ["", "value"], rows)


def settings_table(result: Mapping) -> Table:
    """The simulated vector field the voting rows run on."""
    s = _check(dict(result))["settings"]
    rows = [["field size (H x W) px", f"{s['field_size'][0]} x {s['field_size'][1]}"],
            ["mask pixels", s["mask_pixels"]], ["keypoints n", s["n_keypoints"]],
            ["angular noise of the vectors (deg)", s["noise_deg"]],
            ["outlier pixels (random direction)", f"{100 * s['outlier_fraction']:g} %"],
            ["RANSAC hypotheses per round", s["n_hypotheses"]], ["inlier cosine", s["inlier_cos"]]]
    return Table("The vector field that is timed", ["", "value"], rows, digits=2)


def _ms(seconds) -> float | None:
    return None if seconds is None or not np.isfinite(seconds) else 1000.0 * float(seconds)


def voting_table(result: Mapping) -> Table:
    """One row per m: voting, PnP and total times (ms), accuracy, and how many times faster the head is."""
    v = voting_arrays(result)
    head = head_seconds(result).get("dense")
    rows = []
    for i, m in enumerate(v["m"]):
        label = f"{int(m)} (all mask pixels)" if v["all_pixels"][i] else str(int(m))
        ratio = v["total_s"][i] / head if head else None
        rows.append([label, _ms(v["voting_s"][i]), _ms(v["pnp_s"][i]), _ms(v["total_s"][i]),
                     None if np.isnan(v["kpt_error_px"][i]) else float(v["kpt_error_px"][i]),
                     None if np.isnan(v["rotation_error_deg"][i]) else float(v["rotation_error_deg"][i]),
                     ratio])
    return Table("RANSAC voting + PnP against the pose head", ["voting pixels m", "voting (ms)", "PnP (ms)",
                                                               "total (ms)", "keypoint error (px)",
                                                               "rotation error (deg)", "total / head"],
                 rows, notes=[f"head (dense, sampling included): {_ms(head):.1f} ms" if head else "head skipped"],
                 digits=2)


def network_table(result: Mapping) -> Table:
    """PVNet's forward time per input size (batch 1), beside the head's."""
    result = _check(dict(result))
    rows = [[f"PVNet forward {r['width']} x {r['height']} (base width {r['base_channels']})", _ms(r["median_s"])]
            for r in result["pvnet_forward"]]
    head = result["pose_head"]
    if "skipped" in head:
        rows.append(["pose head", f"skipped ({head['skipped']})"])
    else:
        rows += [[f"pose head {head['variant']}, m = {head['m']}, on sampled vectors", _ms(head["sampled"]["median_s"])],
                 [f"pose head {head['variant']}, m = {head['m']}, sampling from the fields included",
                  _ms(head["dense"]["median_s"])]]
    return Table("Network and head, median time per image", ["", "ms"], rows, digits=1)


def plot_time_vs_correspondences(result: Mapping, ax: Axes | None = None) -> Axes:
    """Log-log: voting, PnP and their sum against m, with the head's constant cost as horizontal lines."""
    v = voting_arrays(result)
    head = head_seconds(result)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 4))
    m = v["m"]
    ax.loglog(m, 1e3 * v["total_s"], "o-", color=COLOURS["vermillion"], label="RANSAC voting + PnP")
    ax.loglog(m, 1e3 * v["voting_s"], "s--", color=COLOURS["orange"], ms=4, label="voting alone")
    ok = np.isfinite(v["pnp_s"])
    ax.loglog(m[ok], 1e3 * v["pnp_s"][ok], "^:", color=COLOURS["purple"], ms=4, label="PnP alone (9 points)")
    styles = {"dense": ("-", "pose head (sampling included)"), "sampled": (":", "pose head (sampled vectors)")}
    for key, seconds in head.items():
        ls, label = styles[key]
        ax.axhline(1e3 * seconds, color=COLOURS["blue"], ls=ls, label=label)
    for i in np.flatnonzero(v["all_pixels"]):
        ax.annotate("all mask pixels", (m[i], 1e3 * v["total_s"][i]), xytext=(-8, -4), textcoords="offset points",
                    ha="right", va="top", fontsize=9)
    ax.set_xlabel("correspondences m (voting pixels per keypoint)")
    ax.set_ylabel("median time per image (ms)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=9)
    return ax


def plot_speedup(result: Mapping, ax: Axes | None = None) -> Axes:
    """How many times longer voting + PnP takes than the pose head, against m (log-log; 1 = break-even)."""
    v = voting_arrays(result)
    head = head_seconds(result).get("dense")
    if not head:
        raise ValueError("the benchmark has no pose-head timing (pose_head was skipped)")
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 3.2))
    ratio = v["total_s"] / head
    ax.loglog(v["m"], ratio, "o-", color=COLOURS["green"])
    for x, r in zip(v["m"], ratio):
        ax.annotate(f"{r:.1f}x", (x, r), xytext=(0, 6), textcoords="offset points", ha="center", fontsize=9)
    ax.axhline(1.0, color="0.4", ls="--", lw=1)
    ax.annotate("break-even", (v["m"][0], 1.0), xytext=(0, 3), textcoords="offset points", fontsize=9, color="0.3")
    ax.set_xlabel("correspondences m (voting pixels per keypoint)")
    ax.set_ylabel("(voting + PnP) / head")
    lo, hi = min(ratio.min(), 1.0), max(ratio.max(), 1.0)
    ax.set_ylim(lo / 2, hi * 2)
    ax.grid(alpha=0.3, which="both")
    return ax
