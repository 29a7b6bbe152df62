"""How a network's direction vectors err beside the simulators' (:mod:`sspe.experiments.field_stats`)."""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np

from sspe.viz.style import WIDTH_IN

__all__ = ["plot_field_stats"]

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
