"""The field-statistics figure and table, from a file built by the command's own summary."""

from __future__ import annotations

import numpy as np
import pytest

from sspe.experiments import field_stats as F
from sspe.viz.fields import plot_field_stats


def _stats(median, over30, corr, mask=True):
    out = {"angle_median_deg": median, "angle_p90_deg": 3 * median, "over30": over30, "over90": over30 / 4,
           "correlation": [corr, corr / 2, None, 0.0],
           "fit": {"noise_deg": 2.0, "outlier_fraction": 0.1, "correlated_deg": median}}
    if mask:
        out.update({"mask_iou": 0.8, "false_positive": 0.1, "false_negative": 0.05})
    return out


@pytest.fixture
def payload():
    records = []
    for i, visib in enumerate((0.3, 0.6, 0.9, 0.95)):
        records.append({"split": "test_lmo", "index": i, "visib_fract": visib,
                        "network": _stats(40 * (1 - visib), 0.5 * (1 - visib), 0.8),
                        "pvnet-like": _stats(2.0, 0.1, 0.05, False), "fitted": _stats(12.0, 0.2, 0.6, False)})
    summary = F.summarise(records, ["test_lmo"], F.SOURCES)
    return {"kind": "field-stats", "variant": "SSPE-ours", "object": "holepuncher", "lags": list(F.LAGS),
            "summary": summary, "records": records}


def test_plot_field_stats_draws_the_medians_per_bin(payload):
    fig = plot_field_stats(payload)
    median_ax, over_ax, corr_ax, mask_ax = fig.axes
    network = median_ax.get_lines()[0].get_ydata()
    np.testing.assert_allclose(network, [40 * 0.7, 40 * 0.4, np.median([40 * 0.1, 40 * 0.05])])
    np.testing.assert_allclose(over_ax.get_lines()[2].get_ydata(), [20.0, 20.0, 20.0])  # fitted, in %
    np.testing.assert_allclose(corr_ax.get_lines()[0].get_ydata(), [0.8, 0.4, np.nan, 0.0])
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["network", "simulator: pvnet-like",
                                                                  "simulator: fitted to the network"]
    np.testing.assert_allclose(mask_ax.get_lines()[0].get_ydata(), [80.0, 80.0, 80.0])
    with pytest.raises(ValueError, match="field-stats file"):
        plot_field_stats({"kind": "e2e-limits"})
    with pytest.raises(ValueError, match="split 'test_lm'"):
        plot_field_stats(payload, "test_lm")


def test_field_stats_table_has_a_row_per_field(payload):
    t = F.table(payload, "test_lmo", "0-0.5")
    assert [r[0] for r in t.rows] == list(F.SOURCES)
    assert t.row("network")["median error (deg)"] == 28.0 and t.row("network")["mask IoU"] == 0.8
    assert t.row("pvnet-like")["mask IoU"] is None and t.row("fitted")["> 30 deg (%)"] == 20.0
    with pytest.raises(ValueError, match="bin '0-0.1'"):
        F.table(payload, "test_lmo", "0-0.1")
