"""Tests of sspe.viz.architecture: Figure 1 drawn from a config and its built model."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from torch import nn  # noqa: E402

from sspe.config import make_config  # noqa: E402
from sspe.nn import build_model  # noqa: E402
from sspe.viz.architecture import (  # noqa: E402
    architecture_blocks, draw_architecture, format_count, mlp_widths, parameter_counts,
)

SMALL = {"model.m_vectors": 50, "model.n_keypoints": 5, "model.local_widths": (16, 8),
         "model.global_widths": (32,), "model.base_channels": 8, "train.input_size": (48, 80)}


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def text_of(blocks, key):
    block = {b.key: b for b in blocks}[key]
    return " | ".join([block.title, *block.lines])


def test_labels_follow_the_config():
    cfg = make_config("SSPE-ours", preset="tiny", **SMALL)
    blocks = architecture_blocks(cfg)
    assert "3 x 48 x 80" in text_of(blocks, "image")
    assert "widths 8-16-32-64" in text_of(blocks, "backbone")
    assert "12 output channels" in text_of(blocks, "outputs") and "2n = 10" in text_of(blocks, "outputs")
    assert "m = 50" in text_of(blocks, "sample") and "5 x 50 x 4" in text_of(blocks, "sample")
    assert "5 x 25 x 8" in text_of(blocks, "pairs")
    assert "8 $\\rightarrow$ 16 $\\rightarrow$ 8" in text_of(blocks, "phi_s")
    assert "5 x 25 x 8" in text_of(blocks, "features")
    assert "mean" in text_of(blocks, "aggregator")
    assert "n D = 40 | + 3 (c, log s)" in text_of(blocks, "concat")  # the centroid and log radius
    assert "43 $\\rightarrow$ 32 $\\rightarrow$ 9" in text_of(blocks, "phi_g")  # 6D rotation + 3
    assert "R_ray(t)" in text_of(blocks, "pose") and "k / s" in text_of(blocks, "pose")
    assert {b.key: b for b in blocks}["features"].loss is not None  # lambda_t > 0: the triplet term


def test_single_vector_variant_and_pvnet():
    blocks = architecture_blocks(make_config("SSPE-r", preset="tiny", **SMALL))
    assert "single vectors" in text_of(blocks, "pairs") and "5 x 50 x 4" in text_of(blocks, "pairs")
    assert "4 $\\rightarrow$ 16" in text_of(blocks, "phi_s")
    assert "max" in text_of(blocks, "aggregator")
    assert {b.key: b for b in blocks}["features"].loss is None  # no triplet term in SSPE-r
    keys = [b.key for b in architecture_blocks(make_config("PVNet", preset="tiny", **SMALL))]
    assert keys == ["image", "backbone", "decoder", "outputs", "voting"]


def test_parameter_counts_against_independent_formulas():
    cfg = make_config("SSPE-ours", preset="tiny", **SMALL)
    model = build_model(cfg)
    counts = parameter_counts(model)
    assert counts["phi_s"] == (8 * 16 + 16) + (16 * 8 + 8)  # Linear: in * out weights + out biases
    assert counts["phi_g"] == (43 * 32 + 32) + (32 * 9 + 9)  # n D + 3 inputs, 6 (rotation) + 3 outputs
    assert counts["backbone"] + counts["decoder"] + counts["phi_s"] + counts["phi_g"] == counts["total"]
    assert counts["total"] == sum(p.numel() for p in model.parameters())
    pvnet = parameter_counts(build_model(make_config("PVNet", preset="tiny", **SMALL)))
    assert pvnet["phi_s"] == pvnet["phi_g"] == 0 and pvnet["backbone"] == counts["backbone"]


def test_paper_backbone_is_a_standard_resnet18():
    # torchvision's ResNet-18 has 11,689,512 parameters, 513,000 of them in the 512 -> 1000 classifier.
    counts = parameter_counts(build_model(make_config("SSPE-ours", preset="paper")))
    assert counts["backbone"] == 11_689_512 - 513_000


def test_mlp_widths_and_format_count():
    assert mlp_widths(nn.Sequential(nn.Linear(8, 4), nn.ReLU(), nn.Linear(4, 2))) == (8, 4, 2)
    with pytest.raises(ValueError, match="Linear"):
        mlp_widths(nn.ReLU())
    assert [format_count(c) for c in (0, 999, 33_536, 11_176_512)] == ["0", "999", "33.5 k", "11.18 M"]


def test_draw_architecture_returns_a_figure_with_the_labels():
    cfg = make_config("SSPE-ours", preset="tiny", **SMALL)
    model = build_model(cfg)
    fig = draw_architecture(cfg, model)
    assert isinstance(fig, Figure)
    texts = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert "m = 50" in texts and "12 output channels" in texts and "params" in texts
    fig.canvas.draw()  # mathtext and layout render without error
    one_row = draw_architecture(make_config("PVNet", preset="tiny", **SMALL))
    assert one_row.get_figheight() < fig.get_figheight()


@pytest.mark.parametrize("variant, preset", [("SSPE-ours", "paper"), ("SSPE-ours", "cpu-e2e"), ("SSPE-r", "paper"),
                                             ("SSPE-m", "paper"), ("PVNet", "paper")])
def test_every_label_stays_inside_its_box(variant, preset):
    """The book draws the architecture at the paper and cpu-e2e presets: no title, line or
    parameter count may run over its box's border at the book's column width."""
    from matplotlib.patches import FancyBboxPatch

    fig = draw_architecture(make_config(variant, preset=preset))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    boxes = [p for p in ax.patches if isinstance(p, FancyBboxPatch) and p.get_zorder() == 2]
    assert len(boxes) >= 5
    checked = 0
    for text in [t for t in ax.texts if t.get_text()]:  # the arrows are empty annotations
        anchor = ax.transData.transform(text.get_position())
        for box in boxes:
            extent = box.get_window_extent(renderer)
            if extent.contains(*anchor):
                inner = text.get_window_extent(renderer)
                assert extent.x0 <= inner.x0 and inner.x1 <= extent.x1, (text.get_text(), variant, preset)
                assert extent.y0 <= inner.y0 and inner.y1 <= extent.y1, (text.get_text(), variant, preset)
                checked += 1
    assert checked >= 2 * len(boxes)  # every box has at least a title and a line


def test_bad_inputs():
    cfg = make_config("SSPE-ours", preset="tiny", **SMALL)
    with pytest.raises(ValueError, match="Config"):
        architecture_blocks(cfg.model)
    with pytest.raises(ValueError, match="built from config.model"):
        architecture_blocks(cfg, build_model(make_config("SSPE-r", preset="tiny", **SMALL)))
    with pytest.raises(ValueError, match="SSPEModel"):
        parameter_counts(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="figsize"):
        draw_architecture(cfg, figsize=(0, 3))
