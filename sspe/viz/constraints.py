"""The local and global constraints, made visible (Sections 2.1 and 2.2, Eqs. 1-4).

Local constraint (Sec. 2.1). A direction vector u = [x, y, dx, dy] says only that its keypoint lies
on the ray from (x, y) along (dx, dy); two vectors pointing at the same keypoint fix it as the
intersection of their lines. :func:`synthetic_scenes` makes exact direction vectors on random
elliptic masks with the library's own target and sampling code, :func:`plot_vector_field` and
:func:`plot_line_constraint` draw them, and :func:`keypoint_probe` measures how well a linear read-out
of frozen Phi_s features recovers the keypoint from a single vector versus a pair (Eq. 1), in the
coordinates Phi_s reads (:func:`head_frame_keypoints`).

Global constraint (Sec. 2.2). :func:`fit_triplet` minimises the triplet regularisation of Eq. (2)
(cosine similarity, Eq. 3; :func:`sspe.losses.triplet_regularization`) alone, for free features or
for a pose head's Phi_s; :func:`plot_feature_geometry` and :func:`plot_similarity_matrix` show the
features grouped by keypoint before and after.

The sizes of the book's live demos are in :data:`DEMO_SETTINGS`, one entry per scale.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.nn.functional as F
from matplotlib.axes import Axes

from sspe.data.targets import vector_field_targets
from sspe.losses import triplet_regularization
from sspe.nn import PoseHead, gather_direction_vectors, sample_pixels
from sspe.nn.pose_head import normalise_inputs
from sspe.voting import line_intersections

__all__ = [
    "DemoSettings", "DEMO_SETTINGS", "demo_settings", "camera_matrix", "synthetic_scenes", "ridge_probe",
    "head_frame_keypoints", "keypoint_probe", "fit_triplet", "keypoint_colours", "plot_vector_field",
    "plot_line_constraint", "plot_feature_geometry", "plot_similarity_matrix",
]


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of the live demos of the constraint chapters (small: they run at every book build).

    Attributes:
        image_size: (H, W) of the synthetic scenes in pixels.
        probe_scenes: scenes for fitting the probe, and as many again for testing it.
        probe_vectors: direction vectors per keypoint and scene in the probe (even).
        probe_width_factors: Phi_s widths tried, as multiples of the config's widths.
        triplet_features: features per keypoint (h) in the free-feature triplet demo.
        triplet_dim: their dimension D.
        triplet_steps, triplet_lr: Adam steps and learning rate of the free-feature demo.
        mlp_scenes: scenes of the Phi_s triplet demo; mlp_vectors: vectors per keypoint there (even);
            mlp_steps, mlp_lr: its Adam schedule.
        outlier_points: outlier fractions tried (evenly from 0 to the simulator's largest) in the
            demo of batch-hard mining on features with outlier pairs.
    """

    image_size: tuple = (64, 64)
    probe_scenes: int = 200
    probe_vectors: int = 20
    probe_width_factors: tuple = (0.25, 1.0, 4.0, 8.0)
    triplet_features: int = 16
    triplet_dim: int = 3
    triplet_steps: int = 300
    triplet_lr: float = 0.05
    mlp_scenes: int = 4
    mlp_vectors: int = 40
    mlp_steps: int = 150
    mlp_lr: float = 1e-3
    outlier_points: int = 7


#: Demo sizes per scale (:func:`sspe.scale.scale_name`): ``tiny`` for CI, ``cpu`` for the book.
DEMO_SETTINGS: dict[str, DemoSettings] = {
    "tiny": DemoSettings(probe_scenes=60, probe_width_factors=(0.25, 1.0, 4.0), triplet_steps=150,
                         mlp_scenes=2, mlp_steps=60, outlier_points=4),
    "cpu": DemoSettings(),
}


def demo_settings(scale: str) -> DemoSettings:
    """The demo sizes of scale ``scale`` (``"tiny"`` or ``"cpu"``)."""
    if scale not in DEMO_SETTINGS:
        raise ValueError(f"expected scale in {list(DEMO_SETTINGS)}, got {scale!r}")
    return DEMO_SETTINGS[scale]


# --------------------------------------------------------------------------- synthetic direction vectors


def camera_matrix(image_size: tuple) -> torch.Tensor:
    """(3, 3) float32 pinhole K for an (H, W) image: focal max(H, W) px, principal point at the centre."""
    H, W = _check_size(image_size)
    f = float(max(H, W))
    return torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _check_size(image_size) -> tuple[int, int]:
    if not (len(image_size) == 2 and all(isinstance(s, int) and s >= 8 for s in image_size)):
        raise ValueError(f"expected image_size an (H, W) pair of ints >= 8, got {image_size!r}")
    return image_size[0], image_size[1]


def synthetic_scenes(n_scenes: int, n_keypoints: int, m_vectors: int, image_size: tuple = (64, 64),
                     spread: float = 1.5, generator: torch.Generator | None = None) -> dict:
    """Random elliptic object masks with n keypoints each and m exact direction vectors per keypoint.

    Each mask is a rotated ellipse; its keypoints are uniform in the ellipse's box enlarged by
    ``spread`` (so some lie outside the visible mask, as occluded keypoints do). The vector field is
    :func:`sspe.data.targets.vector_field_targets`, the pixels come from
    :func:`sspe.nn.sample_pixels` and the vectors from :func:`sspe.nn.gather_direction_vectors`:
    exactly what the pose head receives from a perfect correspondence estimator.

    Args:
        n_scenes: S, scenes (>= 1).
        n_keypoints: n, keypoints per scene (>= 1).
        m_vectors: m, direction vectors per keypoint (>= 1).
        image_size: (H, W) in pixels.
        spread: keypoint box / ellipse box (> 0).
        generator: torch.Generator for reproducible scenes.

    Returns:
        dict with ``mask`` (S, H, W) bool, ``kpts_2d`` (S, n, 2) pixels (x, y), ``K`` (3, 3),
        ``u`` (S, n, m, 4) direction vectors [x_n, y_n, dx, dy] (normalised camera coordinates) and
        ``kpts_norm`` (S, n, 2), the keypoints in the same normalised coordinates.
    """
    for name, value in (("n_scenes", n_scenes), ("n_keypoints", n_keypoints), ("m_vectors", m_vectors)):
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"expected {name} a positive int, got {value!r}")
    if not spread > 0:
        raise ValueError(f"expected spread > 0, got {spread!r}")
    H, W = _check_size(image_size)
    S, n, side = n_scenes, n_keypoints, min(H, W)
    rand = lambda *shape: torch.rand(*shape, generator=generator)  # noqa: E731
    centre = torch.tensor([W / 2, H / 2]) + (rand(S, 2) - 0.5) * 0.3 * side  # (S, 2) px
    axes = (0.12 + 0.13 * rand(S, 2)) * side  # (S, 2) semi-axes, px
    angle = rand(S) * math.pi
    rot = torch.stack([torch.cos(angle), -torch.sin(angle), torch.sin(angle), torch.cos(angle)], 1).view(S, 2, 2)
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    rel = torch.stack([xs, ys], -1)[None] - centre[:, None, None]  # (S, H, W, 2)
    local = torch.einsum("sji,shwj->shwi", rot, rel)  # rotate into the ellipse's frame
    mask = ((local / axes[:, None, None]) ** 2).sum(-1) <= 1.0  # (S, H, W)
    box = (2 * rand(S, n, 2) - 1) * spread * axes[:, None]  # (S, n, 2) in the ellipse's frame
    kpts = centre[:, None] + torch.einsum("sij,snj->sni", rot, box)  # (S, n, 2) px
    K = camera_matrix(image_size)
    u = []
    for start in range(0, S, 16):  # dense fields in chunks: (16, n, 2, H, W) at a time
        sl = slice(start, start + 16)
        field = vector_field_targets(mask[sl], kpts[sl])
        pixels, _ = sample_pixels(mask[sl], n, m_vectors, generator)
        u.append(gather_direction_vectors(field, pixels, K.expand(field.shape[0], 3, 3)))
    kpts_norm = (kpts - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]])
    return {"mask": mask, "kpts_2d": kpts, "K": K, "u": torch.cat(u), "kpts_norm": kpts_norm}


# --------------------------------------------------------------------------- linear probe


def ridge_probe(train_x: torch.Tensor, train_y: torch.Tensor, test_x: torch.Tensor, test_y: torch.Tensor,
                ridge: float = 1e-6) -> torch.Tensor:
    """Fit a linear map (with bias) from features to targets by ridge regression; test errors.

    The features are standardised with the training statistics; the penalty is ``ridge`` times the
    number of training rows. Solved in float64.

    Args:
        train_x: (N, D) features; train_y: (N, T) targets.
        test_x: (M, D) features; test_y: (M, T) targets.
        ridge: penalty (>= 0).

    Returns:
        (M,) Euclidean test errors in the targets' unit.
    """
    if train_x.dim() != 2 or test_x.dim() != 2 or train_x.shape[1] != test_x.shape[1]:
        raise ValueError(f"expected train_x (N, D) and test_x (M, D), got {tuple(train_x.shape)}, {tuple(test_x.shape)}")
    if tuple(train_y.shape[:1]) != tuple(train_x.shape[:1]) or tuple(test_y.shape[:1]) != tuple(test_x.shape[:1]) \
            or train_y.dim() != 2 or test_y.shape[1:] != train_y.shape[1:]:
        raise ValueError(f"expected train_y ({train_x.shape[0]}, T) and test_y ({test_x.shape[0]}, T), "
                         f"got {tuple(train_y.shape)}, {tuple(test_y.shape)}")
    if not ridge >= 0:
        raise ValueError(f"expected ridge >= 0, got {ridge!r}")
    X, Xt = train_x.double(), test_x.double()
    mean, std = X.mean(0), X.std(0).clamp_min(1e-12)
    X = torch.cat([(X - mean) / std, torch.ones(len(X), 1, dtype=X.dtype)], 1)  # (N, D + 1)
    Xt = torch.cat([(Xt - mean) / std, torch.ones(len(Xt), 1, dtype=X.dtype)], 1)
    A = X.T @ X + ridge * len(X) * torch.eye(X.shape[1], dtype=X.dtype)
    w = torch.linalg.lstsq(A, X.T @ train_y.double()).solution  # (D + 1, T)
    return torch.linalg.vector_norm(Xt @ w - test_y.double(), dim=1)


def _check_scenes(scenes) -> dict:
    if not isinstance(scenes, dict) or "u" not in scenes or "kpts_norm" not in scenes or "K" not in scenes:
        raise ValueError("expected scenes from synthetic_scenes (a dict with 'u', 'kpts_norm' and 'K')")
    return scenes


def head_frame_keypoints(head: PoseHead, scenes: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The scenes' keypoints in the coordinates that ``head``'s Phi_s reads, and pixels per unit there.

    With ``input_norm="centroid"`` Phi_s sees x' = (x - c) / s (step 0, :func:`sspe.nn.pose_head.normalise_inputs`,
    c and s of each scene's n*m sampled pixels), so a keypoint there is (kpt - c) / s and one unit is
    s * f pixels; with ``input_norm="none"`` it is the keypoint in normalised camera coordinates and
    one unit is f pixels (f = K[0, 0]).

    Args:
        head: the pose head. scenes: from :func:`synthetic_scenes`.

    Returns:
        (kpts (S, n, 2), pixels_per_unit (S,)).
    """
    if not isinstance(head, PoseHead):
        raise ValueError(f"expected a PoseHead, got {type(head).__name__}")
    scenes = _check_scenes(scenes)
    kpts, f = scenes["kpts_norm"], float(scenes["K"][0, 0])
    if head.input_norm == "none":
        return kpts, torch.full(kpts.shape[:1], f, dtype=kpts.dtype)
    _, c, s = normalise_inputs(scenes["u"])  # c (S, 2), s (S,)
    return (kpts - c[:, None]) / s[:, None, None], f * s  # (S, n, 2), (S,)


def keypoint_probe(head: PoseHead, train: dict, test: dict, ridge: float = 1e-6) -> torch.Tensor:
    """How well a linear read-out of ``head``'s local features locates their keypoint.

    Every local feature (f_ik of one vector, or f_ih of one pair, Eq. 1) is a row; its target is the
    keypoint it belongs to, in the coordinates Phi_s reads (:func:`head_frame_keypoints`: relative to
    the sampled pixels' centroid in units of their RMS radius for the default head), since a feature
    of those inputs cannot know where the centroid is. Phi_s stays frozen; only the linear probe is
    fitted (:func:`ridge_probe`).

    Args:
        head: the pose head whose Phi_s makes the features (single vectors or pairs).
        train, test: scenes from :func:`synthetic_scenes` (same n as the head; even m for pairs).
        ridge: the probe's penalty.

    Returns:
        (rows,) test errors in pixels (in the head's units times their size in pixels).
    """
    if not isinstance(head, PoseHead):
        raise ValueError(f"expected a PoseHead, got {type(head).__name__}")
    rows = []
    for scenes in (train, test):
        kpts, pixels_per_unit = head_frame_keypoints(head, scenes)  # (S, n, 2), (S,)
        with torch.no_grad():
            f = head(scenes["u"])["features"]  # (S, n, h, D)
        y = kpts[:, :, None, :].expand(*f.shape[:3], 2)  # (S, n, h, 2)
        scale = pixels_per_unit[:, None, None].expand(f.shape[:3])  # (S, n, h)
        rows.append((f.reshape(-1, f.shape[-1]), y.reshape(-1, 2), scale.reshape(-1)))
    errors = ridge_probe(rows[0][0], rows[0][1], rows[1][0], rows[1][1], ridge)
    return errors * rows[1][2].double()


# --------------------------------------------------------------------------- triplet regularisation


def fit_triplet(parameters: Iterable[torch.nn.Parameter], features: Callable[[], torch.Tensor], steps: int,
                lr: float, margin: float = 0.1, mining: str = "hardest", seed: int = 0) -> dict:
    """Minimise the triplet term of Eq. (2) alone with Adam; record it at every step.

    Args:
        parameters: what the optimiser changes (a free feature tensor, or ``head.phi_s.parameters()``).
        features: callable returning the (B, n, h, D) features from the current parameters.
        steps: Adam steps (>= 1); lr: its learning rate (> 0).
        margin: alpha of Eq. (2).
        mining: ``"hardest"`` or ``"random"`` (see :func:`sspe.losses.triplet_regularization`).
        seed: seed of the random mining's generator.

    Returns:
        dict with ``loss`` (steps,) the optimised term per step and ``hardest`` (steps,) the
        batch-hard term of the same features (a common yardstick for both minings), float64 numpy.
    """
    if not (isinstance(steps, int) and steps >= 1) or not lr > 0:
        raise ValueError(f"expected steps a positive int and lr > 0, got {steps!r}, {lr!r}")
    parameters = list(parameters)
    optimiser = torch.optim.Adam(parameters, lr=lr)
    generator = torch.Generator().manual_seed(seed)
    loss_hist, hard_hist = [], []
    for _ in range(steps):
        f = features()
        loss = triplet_regularization(f, margin, mining, generator=generator)
        with torch.no_grad():
            hard = loss if mining == "hardest" else triplet_regularization(f, margin, "hardest")
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        loss_hist.append(loss.item())
        hard_hist.append(hard.item())
    return {"loss": np.array(loss_hist), "hardest": np.array(hard_hist)}


def _check_grouped(features: torch.Tensor) -> torch.Tensor:
    if not isinstance(features, torch.Tensor) or features.dim() != 3 or features.shape[0] < 2 or features.shape[1] < 1:
        shape = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
        raise ValueError(f"expected features of shape (n, h, D) with n >= 2 keypoints, got {shape}")
    return features.detach().double()


# --------------------------------------------------------------------------- plots


def keypoint_colours(n: int) -> list:
    """n distinct colours, one per keypoint (tab10, then tab20)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _mask_image(ax: Axes, mask, points=None, frame: str = "object") -> None:
    """Draw the mask; ``frame="object"`` zooms on the mask and ``points`` ((k, 2) x, y), ``"image"`` not."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"expected mask of shape (H, W), got {mask.shape}")
    if frame not in ("object", "image"):
        raise ValueError(f"expected frame 'object' or 'image', got {frame!r}")
    H, W = mask.shape
    ax.imshow(mask, cmap="Greys", vmin=0, vmax=3, origin="upper")
    ax.set_xticks([])
    ax.set_yticks([])
    ys, xs = np.nonzero(mask)
    extra = np.empty((0, 2)) if points is None else np.asarray(points, float).reshape(-1, 2)
    pts = np.concatenate([np.stack([xs, ys], 1).reshape(-1, 2), extra])
    if frame == "image" or len(pts) == 0:
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        return
    lo, hi = pts.min(0), pts.max(0)
    half = 0.5 * (hi - lo).max() + 0.12 * max(H, W)  # a square window with a margin
    cx, cy = (lo + hi) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy + half, cy - half)


def plot_vector_field(ax: Axes, mask, field, kpt, stride: int = 4, colour="C3", frame: str = "object") -> Axes:
    """The unit vectors of one keypoint on the mask (every ``stride``-th pixel) and the keypoint.

    Args:
        ax: where to draw.
        mask: (H, W) bool mask.
        field: (2, H, W) vectors (dx, dy) of one keypoint (:func:`sspe.data.targets.vector_field_targets`).
        kpt: (2,) keypoint (x, y) in pixels.
        stride: pixel step between arrows (>= 1).
        colour: arrow and keypoint colour.
        frame: ``"object"`` zooms on the mask and the keypoint, ``"image"`` shows the whole image.
    """
    mask, field = np.asarray(mask, dtype=bool), np.asarray(field, dtype=float)
    if field.shape != (2, *mask.shape):
        raise ValueError(f"expected field of shape (2, {mask.shape[0]}, {mask.shape[1]}), got {field.shape}")
    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"expected stride a positive int, got {stride!r}")
    _mask_image(ax, mask, kpt, frame)
    ys, xs = np.nonzero(mask[::stride, ::stride])
    ys, xs = ys * stride, xs * stride
    ax.quiver(xs, ys, field[0, ys, xs], field[1, ys, xs], angles="xy", scale_units="xy", scale=1.0 / (0.8 * stride),
              color=colour, width=0.004)
    ax.plot(*np.asarray(kpt, dtype=float), marker="*", markersize=14, color=colour, markeredgecolor="k")
    return ax


def plot_line_constraint(ax: Axes, mask, pixels, directions, kpt=None, colours=("C0", "C2"),
                         frame: str = "object") -> Axes:
    """What direction vectors say about their keypoint: one gives a ray, two give a point.

    Each vector is drawn as an arrow at its pixel and its line across the image. With one vector,
    dots mark candidate keypoints along the ray (all equally consistent: a 1D ambiguity); with two
    or more, the intersection of the first two (:func:`sspe.voting.line_intersections`) is marked.

    Args:
        ax: where to draw.
        mask: (H, W) bool mask.
        pixels: (k, 2) pixel positions (x, y), k >= 1.
        directions: (k, 2) directions (dx, dy).
        kpt: optional (2,) true keypoint (x, y) in pixels.
        colours: colours of the vectors, cycled.
        frame: ``"object"`` zooms on the mask, the pixels and the keypoint; ``"image"`` shows it all.
    """
    p, d = np.atleast_2d(np.asarray(pixels, float)), np.atleast_2d(np.asarray(directions, float))
    if p.shape != d.shape or p.shape[1] != 2:
        raise ValueError(f"expected pixels and directions of one shape (k, 2), got {p.shape}, {d.shape}")
    _mask_image(ax, mask, p if kpt is None else np.vstack([p, np.reshape(np.asarray(kpt, float), (1, 2))]), frame)
    H, W = np.asarray(mask).shape
    reach = 2.0 * math.hypot(H, W)
    for k in range(len(p)):
        c = colours[k % len(colours)]
        unit = d[k] / max(np.linalg.norm(d[k]), 1e-12)
        ax.plot(*np.stack([p[k] - reach * unit, p[k] + reach * unit]).T, color=c, lw=1.0, ls=":")
        ax.annotate("", xy=p[k] + 0.15 * min(H, W) * unit, xytext=p[k],
                    arrowprops=dict(arrowstyle="-|>", color=c, lw=2.0))
        ax.plot(*p[k], "o", color=c, markersize=6, markeredgecolor="k")
    if len(p) == 1:
        unit = d[0] / max(np.linalg.norm(d[0]), 1e-12)
        (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()
        spacing = (x1 - x0) / 8
        cands = p[0] + np.arange(spacing, reach, spacing)[:, None] * unit  # along the ray
        inside = ((cands[:, 0] >= max(x0, 0)) & (cands[:, 0] <= min(x1, W - 1))
                  & (cands[:, 1] >= max(y0, 0)) & (cands[:, 1] <= min(y1, H - 1)))  # in the image and the view
        ax.plot(*cands[inside].T, "x", color="C3", markersize=7, label="candidate keypoints")
    else:
        point, ok = line_intersections(*(torch.as_tensor(a, dtype=torch.float64) for a in (p[0], d[0], p[1], d[1])))
        if bool(ok):
            ax.plot(*point.numpy(), "x", color="C3", markersize=12, mew=3, label="intersection")
    if kpt is not None:
        ax.plot(*np.asarray(kpt, float), marker="*", markersize=13, color="gold", markeredgecolor="k",
                linestyle="none", label="true keypoint")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return ax


def plot_feature_geometry(ax: Axes, features: torch.Tensor, title: str | None = None) -> Axes:
    """Features coloured by keypoint: on the unit circle (D = 2) or as a 2D PCA of the unit vectors.

    Args:
        ax: where to draw.
        features: (n, h, D) features of n keypoints (D >= 2).
        title: optional axes title.
    """
    f = _check_grouped(features)
    n, h, D = f.shape
    if D < 2:
        raise ValueError(f"expected features of dimension D >= 2, got {D}")
    unit = F.normalize(f.reshape(n * h, D), dim=1)  # cosine similarity only sees directions (Eq. 3)
    if D == 2:
        xy = unit.numpy()
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(np.cos(t), np.sin(t), color="0.8", lw=1)
        ax.set_xlabel("feature 1 / norm")
        ax.set_ylabel("feature 2 / norm")
    else:
        centred = unit - unit.mean(0)
        _, _, V = torch.linalg.svd(centred, full_matrices=False)
        xy = (centred @ V[:2].T).numpy()
        ax.set_xlabel("principal component 1")
        ax.set_ylabel("principal component 2")
    for i, c in enumerate(keypoint_colours(n)):
        ax.scatter(*xy[i * h:(i + 1) * h].T, s=14, color=c, label=f"keypoint {i + 1}")
    ax.set_aspect("equal", adjustable="datalim")
    if title:
        ax.set_title(title)
    return ax


def plot_similarity_matrix(ax: Axes, features: torch.Tensor, title: str | None = None):
    """Heat map of the cosine similarities S (Eq. 3) of (n, h, D) features, grouped by keypoint.

    Args:
        ax: where to draw.
        features: (n, h, D) features of n keypoints, h each (one image).
        title: optional axes title.

    Returns:
        The AxesImage (for a colour bar); lines separate the keypoints' blocks.
    """
    f = _check_grouped(features)
    n, h, D = f.shape
    unit = F.normalize(f.reshape(n * h, D), dim=1)
    image = ax.imshow((unit @ unit.T).numpy(), cmap="RdBu_r", vmin=-1, vmax=1, interpolation="nearest")
    for k in range(1, n):
        ax.axhline(k * h - 0.5, color="k", lw=0.5)
        ax.axvline(k * h - 0.5, color="k", lw=0.5)
    ticks = (np.arange(n) + 0.5) * h - 0.5
    ax.set_xticks(ticks, [str(i + 1) for i in range(n)])
    ax.set_yticks(ticks, [str(i + 1) for i in range(n)])
    ax.set_xlabel("keypoint")
    ax.set_ylabel("keypoint")
    if title:
        ax.set_title(title)
    return image
