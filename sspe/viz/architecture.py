"""Figure 1 of the paper, drawn from a config and the network built from it (Section 2).

The paper's Figure 1 shows the network of SSPE-ours: the correspondence estimator (PVNet) predicts a
segmentation and direction vectors, the pose estimator samples m direction vectors per keypoint,
pairs them (Eq. 1), maps each pair through the shared MLP Phi_s, aggregates per keypoint with
Lambda (Eq. 4) and regresses the pose with Phi_g (Eq. 5). Here every label of that diagram - image
size, backbone widths, the 2 + 2n output channels, n, m, the pairs, the MLP widths, the aggregator,
the outputs - is read from a :class:`~sspe.config.Config` and from the layers of the model that
:func:`sspe.nn.build_model` builds for it, so the picture cannot drift from the code.

>>> from sspe.config import make_config
>>> blocks = architecture_blocks(make_config("SSPE-ours", preset="paper"))
>>> [b.key for b in blocks][:4]
['image', 'backbone', 'decoder', 'outputs']
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.pyplot as plt
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch
from torch import nn

from sspe.config import Config
from sspe.nn import SSPEModel, build_model
from sspe.viz.style import WIDTH_IN

__all__ = ["Block", "parameter_counts", "mlp_widths", "architecture_blocks", "draw_architecture",
           "format_count"]

_COLOURS = {"correspondence": "#dbe9f6", "pose": "#fde6cf", "two-stage": "#eeeeee"}


@dataclass(frozen=True)
class Block:
    """One box of the diagram.

    Attributes:
        key: stable identifier (``"image"``, ``"backbone"``, ``"phi_s"``, ...).
        stage: ``"correspondence"``, ``"pose"`` or ``"two-stage"`` (the RANSAC + PnP baseline).
        title: first line of the box (matplotlib mathtext allowed).
        lines: further lines (sizes, widths).
        params: trainable parameters of the part, or None for a box without parameters.
        loss: label of the loss term attached to the box (mathtext), or None.
    """

    key: str
    stage: str
    title: str
    lines: tuple[str, ...]
    params: int | None = None
    loss: str | None = None


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def parameter_counts(model: SSPEModel) -> dict[str, int]:
    """Trainable parameters per part of the network.

    Args:
        model: a model from :func:`sspe.nn.build_model`.

    Returns:
        ``{"backbone", "decoder", "phi_s", "phi_g", "total"}`` counts; ``phi_s`` and ``phi_g`` are
        0 for a model without pose head (the PVNet variant).
    """
    if not isinstance(model, SSPEModel):
        raise ValueError(f"expected an SSPEModel (sspe.nn.build_model), got {type(model).__name__}")
    backbone = _count(model.pvnet.backbone)
    counts = {"backbone": backbone, "decoder": _count(model.pvnet) - backbone,
              "phi_s": _count(model.head.phi_s) if model.head is not None else 0,
              "phi_g": _count(model.head.phi_g) if model.head is not None else 0}
    counts["total"] = _count(model)
    return counts


def mlp_widths(mlp: nn.Module) -> tuple[int, ...]:
    """Widths ``(in, hidden..., out)`` of the Linear layers of an MLP, in order.

    Args:
        mlp: a module holding ``nn.Linear`` layers (``PoseHead.phi_s`` or ``phi_g``).
    """
    linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise ValueError(f"expected a module with Linear layers, got {type(mlp).__name__} without any")
    return (linears[0].in_features, *(m.out_features for m in linears))


def format_count(count: int) -> str:
    """``11_176_512 -> '11.18 M'``, ``33_536 -> '33.5 k'``, ``0 -> '0'``."""
    if count >= 100_000:
        return f"{count / 1e6:.2f} M"
    if count >= 1_000:
        return f"{count / 1e3:.1f} k"
    return str(count)


def _arrow_widths(widths: tuple[int, ...]) -> str:
    return r" $\rightarrow$ ".join(str(w) for w in widths)


def architecture_blocks(config: Config, model: SSPEModel | None = None) -> list[Block]:
    """The boxes of Figure 1 for ``config``, labelled from the config and the built network.

    Args:
        config: a full config (:func:`sspe.config.make_config`); its ``train.input_size`` gives
            the image size.
        model: the network of ``config.model``; built with :func:`sspe.nn.build_model` if None.

    Returns:
        Blocks in drawing order: the correspondence estimator, then (with a pose head) the pose
        estimator, then the two-stage RANSAC voting + PnP path.
    """
    if not isinstance(config, Config):
        raise ValueError(f"expected a Config (sspe.config.make_config), got {type(config).__name__}")
    if model is None:
        model = build_model(config)
    if not isinstance(model, SSPEModel) or model.config != config.model:
        raise ValueError("expected the SSPEModel built from config.model (sspe.nn.build_model(config))")
    mc, counts = config.model, parameter_counts(model)
    H, W = config.train.input_size
    n, m = mc.n_keypoints, mc.m_vectors
    bb = model.pvnet.backbone
    stage_widths = tuple(layer[-1].conv2.out_channels for layer in (bb.layer1, bb.layer2, bb.layer3, bb.layer4))
    out_channels = model.pvnet.convraw[-1].out_channels
    blocks = [
        Block("image", "correspondence", "RGB image", (f"{mc.in_channels} x {H} x {W}",)),
        Block("backbone", "correspondence", "ResNet-18, stride 8",
              ("widths " + "-".join(str(w) for w in stage_widths), "layer3/4 dilated 2, 4"),
              counts["backbone"]),
        Block("decoder", "correspondence", "skip decoder", ("x8s, x4s, x2s, image", f"up to {H} x {W}"),
              counts["decoder"]),
        Block("outputs", "correspondence", f"{out_channels} output channels",
              ("2 + 2n: segmentation 2,", f"vectors 2n = {out_channels - 2}", f"n = {n} keypoints"),
              loss=r"$\mathcal{L}_s, \mathcal{L}_k$"),
    ]
    if model.head is not None:
        head = model.head
        phi_s, phi_g = mlp_widths(head.phi_s), mlp_widths(head.phi_g)
        rotation = r"$\hat{r}$ 6D" if head.rotation == "6d" else r"$\hat{q}$"
        D = head.feature_dim
        h = m // 2 if head.pairwise else m
        if head.pairwise:
            inputs = Block("pairs", "pose", r"pairs $[u_{ik}, u_{il}]$",
                           ("k = 2h-1, l = 2h  (Eq. 1)", f"{n} x {h} x 8"))
            feats = Block("features", "pose", "pairwise features", (rf"$f_{{ih}}$: {n} x {h} x {D}",),
                          loss=r"$\mathcal{L}_t$" if config.loss.lambda_t > 0 else None)
        else:
            inputs = Block("pairs", "pose", r"single vectors $u_{ik}$", ("no pairing", f"{n} x {h} x 4"))
            feats = Block("features", "pose", "local features", (rf"$f_{{ik}}$: {n} x {h} x {D}",),
                          loss=r"$\mathcal{L}_t$" if config.loss.lambda_t > 0 else None)
        blocks += [
            Block("sample", "pose", f"sample m = {m}",
                  ("from the mask", r"$u_{ik} = [x, y, dx, dy]$", f"{n} x {m} x 4")),
            inputs,
            Block("phi_s", "pose", r"shared MLP $\Phi_s$", (_arrow_widths(phi_s),), counts["phi_s"]),
            feats,
            Block("aggregator", "pose", rf"$\Lambda$ = {head.aggregator} (Eq. 4)", (rf"$g_i$: {n} x {D}",)),
            Block("concat", "pose", r"concat $[g_1 \ldots g_n]$",
                  (f"n D = {n * D}",) + (("+ 3 (c, log s)",) if head.input_norm == "centroid" else ())),
            Block("phi_g", "pose", r"MLP $\Phi_g$ (Eq. 5)", (_arrow_widths(phi_g),), counts["phi_g"]),
            Block("pose", "pose", rf"{rotation} ({head.rot_dim}), $\hat{{p}}$ (3)",
                  (r"$\hat{R}$" + (" = R_ray(t) R(r)" if head.rotation_frame == "allocentric" else " = R(r)"),
                   {"size": "t from c, s and k / s", "centre_logdepth": "t: centre, log-depth",
                    "direct": "t in mm"}[head.translation]),
                  loss=r"$\mathcal{L}_p$"),
        ]
    blocks.append(Block("voting", "two-stage", "RANSAC + PnP",
                        ("two-stage PVNet", "(not differentiable)")))
    return blocks


_W, _H = 2.3, 1.55  # box size (data units)
_DX, _DY = 2.85, 2.45  # column and row pitch


def _centre(col: int, row: int) -> tuple[float, float]:
    return col * _DX, -row * _DY


def _box(ax, block: Block, col: int, row: int, dashed: bool = False) -> None:
    x, y = _centre(col, row)
    ax.add_patch(FancyBboxPatch((x - _W / 2, y - _H / 2), _W, _H, boxstyle="round,pad=0.02,rounding_size=0.12",
                                facecolor=_COLOURS[block.stage], edgecolor="0.25",
                                linestyle="--" if dashed else "-", linewidth=1.0, zorder=2))
    ax.text(x, y + _H / 2 - 0.14, block.title, ha="center", va="top", fontsize=9.5, fontweight="bold", zorder=3)
    ax.text(x, y + _H / 2 - 0.5, "\n".join(block.lines), ha="center", va="top", fontsize=9, linespacing=1.3,
            zorder=3)
    if block.params is not None:
        ax.text(x, y - _H / 2 + 0.08, f"{format_count(block.params)} params", ha="center", va="bottom",
                fontsize=9, style="italic", color="0.3", zorder=3)
    if block.loss is not None:
        ax.text(x + _W / 2 + 0.05, y - _H / 2, block.loss, ha="left", va="top", fontsize=12, color="#b2182b",
                zorder=3)


def _arrow(ax, start: tuple[int, int], end: tuple[int, int], dashed: bool = False) -> None:
    """Arrow between the facing sides of the boxes at grid cells start and end (same row or column)."""
    (x0, y0), (x1, y1) = _centre(*start), _centre(*end)
    if y0 == y1:  # horizontal
        sign = 1 if x1 > x0 else -1
        x0, x1 = x0 + sign * _W / 2, x1 - sign * _W / 2
    else:  # vertical
        sign = 1 if y1 > y0 else -1
        y0, y1 = y0 + sign * _H / 2, y1 - sign * _H / 2
    ax.annotate("", xy=(x1, y1), xytext=(x0, y0), zorder=1,
                arrowprops=dict(arrowstyle="-|>", color="0.25", lw=1.2, linestyle="--" if dashed else "-",
                                shrinkA=0, shrinkB=0))


def _band(ax, rows: tuple[int, int], cols: int, colour: str, label: str) -> None:
    """A shaded band behind grid rows rows[0]..rows[1], labelled at its top left."""
    top, bottom = _centre(0, rows[0])[1] + _H / 2 + 0.45, _centre(0, rows[1])[1] - _H / 2 - 0.35
    left, right = -_W / 2 - 0.25, _centre(cols - 1, 0)[0] + _W / 2 + 0.25
    ax.add_patch(FancyBboxPatch((left, bottom), right - left, top - bottom, boxstyle="round,pad=0,rounding_size=0.2",
                                facecolor=colour, edgecolor="none", alpha=0.35, zorder=0))
    ax.text(left + 0.12, top - 0.08, label, ha="left", va="top", fontsize=10, fontweight="bold", zorder=3)


#: Grid cells (column, row) of the boxes, three columns wide (the book's column): a snake, left to right,
#: then right to left, and so on; RANSAC voting + PnP branches off the network's outputs.
_LAYOUT = {"image": (0, 0), "backbone": (1, 0), "decoder": (2, 0), "outputs": (2, 1), "voting": (1, 1),
           "sample": (2, 2), "pairs": (1, 2), "phi_s": (0, 2), "features": (0, 3),
           "aggregator": (1, 3), "concat": (2, 3), "phi_g": (2, 4), "pose": (1, 4)}
_COLS = 3
_LOSS_CELL = (0, 4)
_FLOW = ("image", "backbone", "decoder", "outputs", "sample", "pairs", "phi_s", "features", "aggregator",
         "concat", "phi_g", "pose")


def draw_architecture(config: Config, model: SSPEModel | None = None, figsize: tuple | None = None) -> Figure:
    """Draw Figure 1 (the network of ``config``) with labels and parameter counts from the model.

    The correspondence estimator is the top two rows; the pose estimator (when the config has one) the
    three rows below them, read along the arrows; the dashed box is the two-stage RANSAC voting + PnP path
    (the only pose of the PVNet variant).

    Args:
        config: a full config; see :func:`architecture_blocks`.
        model: its network (built if None).
        figsize: (width, height) in inches; None sizes the figure for the rows drawn.

    Returns:
        The matplotlib Figure.
    """
    if figsize is not None and not (len(figsize) == 2 and all(float(v) > 0 for v in figsize)):
        raise ValueError(f"expected figsize None or (width, height) > 0 in inches, got {figsize!r}")
    blocks = {b.key: b for b in architecture_blocks(config, model)}
    head = "sample" in blocks
    rows = 5 if head else 2
    left, right = -_W / 2 - 0.3, _centre(_COLS - 1, 0)[0] + _W / 2 + 0.3
    bottom, top = _centre(0, rows - 1)[1] - _H / 2 - 0.45, _H / 2 + 0.5
    # the column's width, and the height at which the drawing fills it (plus the title)
    fig, ax = plt.subplots(figsize=figsize or (WIDTH_IN, 0.3 + WIDTH_IN * (top - bottom) / (right - left)))
    _band(ax, (0, 1), _COLS, _COLOURS["correspondence"], "correspondence estimator (PVNet)")
    if head:
        _band(ax, (2, 4), _COLS, _COLOURS["pose"], "pose estimator (SSPE head): differentiable")
    for key, block in blocks.items():
        _box(ax, block, *_LAYOUT[key], dashed=key == "voting" and head)
    flow = [key for key in _FLOW if key in blocks]
    for a, b in zip(flow[:-1], flow[1:]):
        _arrow(ax, _LAYOUT[a], _LAYOUT[b])
    _arrow(ax, _LAYOUT["outputs"], _LAYOUT["voting"], dashed=head)
    x, y = _centre(*_LAYOUT["voting"])
    ax.text(x, y - _H / 2 - 0.12, "two-stage baseline" if head else "the pose", ha="center", va="top",
            fontsize=9, color="0.35")
    if head:
        x, y = _centre(*_LAYOUT["outputs"])
        ax.text(x + 0.1, y - _H / 2 - 0.45, "vectors + mask", ha="left", va="center", fontsize=9, color="0.35")
    if head:  # the loss of Eq. (7), in the free cell, with the config's weights
        loss = config.loss
        terms = [(r"$\mathcal{L}_s$", "segmentation", loss.lambda_s), (r"$\mathcal{L}_k$", "vectors", loss.lambda_k),
                 (r"$\mathcal{L}_p$", "pose (Eq. 6)", loss.lambda_p), (r"$\mathcal{L}_t$", "triplet (Eq. 2)", loss.lambda_t)]
        x, y = _centre(*_LOSS_CELL)
        lines = [f"{sym}  {what}: $\\lambda$ = {weight:g}" for sym, what, weight in terms]
        ax.text(x - _W / 2, y + _H / 2 - 0.1, "loss, Eq. (7)", ha="left", va="top", fontsize=9.5,
                fontweight="bold", color="#b2182b")
        ax.text(x - _W / 2, y + _H / 2 - 0.5, "\n".join(lines), ha="left", va="top", fontsize=9,
                color="#b2182b", linespacing=1.6)
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"{config.variant} at the {config.preset!r} preset", fontsize=11)
    fig.tight_layout()
    return fig
