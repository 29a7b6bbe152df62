"""How a network's direction vectors err beside the simulators' (:mod:`sspe.experiments.field_stats`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np

from sspe.results import VOTING
from sspe.viz.results import variant_recalls
from sspe.viz.style import WIDTH_IN

__all__ = ["plot_field_stats", "sweep_recalls", "plot_field_sweep"]

#: The named ends of the field-quality path (sspe.simulate.simulator_level).
_LEVEL_NAMES = {0.0: "clean", 1.0: "pvnet-like", 2.0: "network"}

_STYLE = {"network": dict(color="C3", marker="o", ls="-"), "pvnet-like": dict(color="0.4", marker="s", ls="--"),
          "fitted": dict(color="C0", marker="^", ls=":")}
_LABEL = {"network": "network", "pvnet-like": "simulator: pvnet-like", "fitted": "simulator: fitted to the network"}


def plot_field_stats(payload: Mapping, split: str = "all"):
    """Four panels from a field-stats file: the median angular error and the share of vectors off by
    over 30 deg per visible-fraction bin, the correlation of the errors against the distance, and the
    network's mask IoU and false-positive share per bin; one line per field (network, simulators).

    Returns:
        The figure.
    """
    if not isinstance(payload, Mapping) or payload.get("kind") != "field-stats":
        raise ValueError("expected a field-stats file (python -m sspe.experiments.field_stats)")
    if split not in payload["summary"]:
        raise ValueError(f"split {split!r} is not in the file; it has {list(payload['summary'])}")
    bins = [b for b in payload["summary"][split] if b != "all"]
    cells = payload["summary"][split]
    fig, axes = plt.subplots(2, 2, figsize=(WIDTH_IN, 5.6))
    x = np.arange(len(bins))
    for source, style in _STYLE.items():
        def per_bin(key, scale=1.0):
            return [np.nan if not cells[b][source]["n"] or cells[b][source].get(key) is None
                    else scale * cells[b][source][key] for b in bins]
        axes[0, 0].plot(x, per_bin("angle_median_deg"), label=_LABEL[source], **style)
        axes[0, 1].plot(x, per_bin("over30", 100.0), **style)
        corr = [np.nan if c is None else c for c in cells["all"][source]["correlation"]]
        axes[1, 0].plot(payload["lags"], corr, **style)
        if source == "network":
            axes[1, 1].plot(x, per_bin("mask_iou", 100.0), label="mask IoU", **style)
            axes[1, 1].plot(x, per_bin("false_positive", 100.0), label="false-positive pixels", color="C3",
                            marker="x", ls="--")
    for ax, ylabel in ((axes[0, 0], "median error (deg)"), (axes[0, 1], "vectors off > 30 deg (%)"),
                       (axes[1, 1], "network's mask (%)")):
        ax.set_xticks(x, [f"{b}\n(n={cells[b]['network']['n']})" for b in bins])
        ax.set_ylabel(ylabel)
        ax.set_xlabel("visible fraction")
        ax.grid(alpha=0.3)
    axes[1, 0].set_xscale("log", base=2)
    axes[1, 0].set_xticks(payload["lags"], [f"1/{round(1 / v)}" for v in payload["lags"]])
    axes[1, 0].set_xlabel("distance (of the object's size)")
    axes[1, 0].set_ylabel("error correlation")
    axes[1, 0].grid(alpha=0.3)
    axes[1, 1].set_ylim(0, 100)
    axes[1, 1].legend(fontsize=9)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def sweep_recalls(levels: Mapping[float, Sequence], split: str, variants: Sequence[str],
                  objects: Sequence[str] | None = None) -> dict:
    """{method: {level: {seed: object-averaged ADD(-S) recall}}} from Study A's files at each field level
    (:data:`sspe.scale.studies.SWEEP_LEVELS`); voting on the first variant's fields. A level whose files
    lack an object or a seed of another level keeps only its complete seeds (as :func:`variant_recalls`)."""
    if not levels:
        raise ValueError("expected the result files of at least one field level")
    out: dict = {}
    for level, results in sorted(levels.items()):
        for name, seeds in variant_recalls(results, split, variants, objects).items():
            if seeds:
                out.setdefault(name, {})[float(level)] = seeds
    return out


def plot_field_sweep(recalls: Mapping[str, Mapping[float, Mapping[int, float]]], title: str | None = None, ax=None):
    """Recall against field quality: a line per method through its mean over seeds at each level, the
    seeds as dots; voting dashed grey; the named levels labelled (clean, pvnet-like, network)."""
    if not recalls:
        raise ValueError("expected recalls of at least one method")
    ax = ax or plt.subplots(figsize=(WIDTH_IN, 3.8))[1]
    for i, (name, levels) in enumerate(recalls.items()):
        xs = sorted(levels)
        means = [float(np.mean(list(levels[x].values()))) for x in xs]
        kw = dict(color="0.3", ls="--") if name == VOTING else dict(color=f"C{i % 10}", ls="-")
        ax.plot(xs, means, marker="o", label=name, **kw)
        for x in xs:
            ax.scatter([x] * len(levels[x]), list(levels[x].values()), s=10, color=kw["color"], alpha=0.5)
    ticks = sorted({x for levels in recalls.values() for x in levels})
    ax.set_xticks(ticks, [_LEVEL_NAMES.get(x, f"{x:g}") for x in ticks])
    ax.set_xlabel("fields the heads and voting read (sspe.simulate.simulator_level)")
    ax.set_ylabel("ADD(-S) recall (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9, ncol=3)
    if title:
        ax.set_title(title, fontsize=10)
    return ax
