"""Simulated correspondences: direction-vector fields like a trained PVNet's (Section 2, Study A).

The pose estimators of Section 2 read direction vectors u_ik = [x, y, dx, dy] from the correspondence
estimator. To compare them in isolation (the paper's contribution without the CNN), the experiments
feed them fields simulated from real masks and poses, in the spirit of SSPE's own correspondence
simulator (Hu et al. 2020 train their pose network on synthetic correspondences with a per-sample
noise level and outlier ratio).

Noise model (:class:`SimulatorConfig`). For an object mask and its projected keypoints k_i:

1. Ground truth: the unit vector from the pixel centre p = (x, y) to k_i, ``d = (k_i - p) / |k_i - p|``
   (exactly :func:`sspe.data.targets.vector_field_targets`; zero where k_i is on the pixel centre).
2. Angular noise: d is rotated by ``eps ~ N(0, sigma_n^2)``, independently per pixel and keypoint.
3. Spatially correlated error: d is also rotated by a smooth offset ``c_i(p)``: per keypoint, a
   ``(cells + 1) x (cells + 1)`` grid of ``N(0, sigma_c^2)`` angles whose nodes span the bounding box of
   the mask (corners on the box's corner pixels), interpolated bilinearly at p. A network's errors are
   locally coherent (neighbouring pixels share receptive fields); this makes whole object parts point
   slightly wrong together, which averaging over pixels cannot remove.
4. Outliers: each mask pixel is an outlier with probability rho; an outlier's vector for every
   keypoint is a uniformly random unit vector (a mispredicted pixel).

Per image, sigma_n, rho and sigma_c are drawn uniformly from their ranges (a range (a, a) fixes one).
The vector at p for keypoint i is ``R(eps + c_i(p)) d`` for inliers (unit length, or zero) and
``(cos phi, sin phi)``, ``phi ~ U[0, 2 pi)``, for outliers; zero outside the mask.

Randomness, in this order from the ``numpy.random.Generator`` passed in: sigma_n, rho, sigma_c (one
uniform each), the offset grid ``(n, cells + 1, cells + 1)``, the outlier flags of the pixels of the
mask's bounding box (``(h, w)`` uniforms), then the per-pixel angles. :func:`simulate_crop` /
:func:`simulate_field` draw the angles for every pixel of the box (``eps`` as ``(n, h, w)`` normals, then
``phi`` as ``(n, h, w)`` uniforms); :func:`simulate_at`, the fast path of head training, draws them only
for the requested pixels (``(n, m)`` each). Both share the first draws, so for the same generator
state they agree exactly on the offset field and on which pixels are outliers, and they evaluate the
same formula (:func:`_perturb`); only the independent per-pixel angles are different realisations.

Pixel convention (as :mod:`sspe.data.targets`): pixel (row v, column u) has its centre at (x, y) = (u, v).

>>> import numpy as np
>>> mask = np.zeros((6, 8), bool); mask[1:5, 2:7] = True
>>> field = simulate_field(mask, np.array([[0.0, 0.0]]), np.random.default_rng(0),
...                        SimulatorConfig(noise_deg=0, outlier_fraction=0, correlated_deg=0))
>>> field.shape
(1, 2, 6, 8)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SimulatorConfig", "SIMULATORS", "simulator_level", "ImageNoise", "draw_image_noise", "simulate_crop", "simulate_field",
           "simulate_at", "mask_box", "angular_errors_deg", "signed_angular_errors_deg", "offset_basis"]


def _as_range(name: str, value, low: float, high: float) -> tuple[float, float]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = (value, value)
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} a number or a (min, max) pair, got {value!r}") from None
    if not (low <= a <= b <= high):
        raise ValueError(f"expected {name} a (min, max) pair within [{low}, {high}], got {value!r}")
    return a, b


@dataclass(frozen=True)
class SimulatorConfig:
    """Parameters of the simulated correspondence errors (see the module docstring).

    Each range is (min, max); a number v means (v, v). Per image one value is drawn uniformly.

    Attributes:
        noise_deg: sigma_n, standard deviation of the i.i.d. angular noise, degrees.
        outlier_fraction: rho, fraction of the mask's pixels with random directions.
        correlated_deg: sigma_c, standard deviation of the smooth offset at the grid nodes, degrees.
        correlated_cells: grid cells across the mask's bounding box on each axis (nodes = cells + 1).

    Defaults: sigma_n in 1-3 deg, rho in 0-30 % (SSPE's simulator draws 0-30 % outliers per sample)
    and sigma_c in 0-5 deg on a 3 x 3 grid (parts of the object a third of its size point wrong
    together). Calibrated so that RANSAC voting + PnP (:func:`sspe.voting.voting_pnp`) on simulated
    fields of the synthetic benchmark's LINEMOD-like test set scores about PVNet's published LINEMOD
    accuracy: ADD 0.1d 88 % for holepuncher (PVNet 81.9 %) and 52 % for ape (43.6 %) on the 25
    ``test_lm`` instances of each in the ``cpu`` benchmark (60 % and 37 % on ``test_lmo``, where
    PVNet's real fields degrade more); i.i.d. noise hurts voting most (2-10 deg alone gives 28 % for
    holepuncher), outliers least (RANSAC's purpose).
    """

    noise_deg: tuple = (1.0, 3.0)
    outlier_fraction: tuple = (0.0, 0.3)
    correlated_deg: tuple = (0.0, 5.0)
    correlated_cells: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_deg", _as_range("noise_deg", self.noise_deg, 0.0, 180.0))
        object.__setattr__(self, "outlier_fraction",
                           _as_range("outlier_fraction", self.outlier_fraction, 0.0, 1.0))
        object.__setattr__(self, "correlated_deg",
                           _as_range("correlated_deg", self.correlated_deg, 0.0, 180.0))
        cells = self.correlated_cells
        if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
            raise ValueError(f"expected correlated_cells a positive int, got {cells!r}")

    def to_dict(self) -> dict:
        """JSON-able dict (ranges as lists); ``SimulatorConfig(**d)`` rebuilds it."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


#: Named simulators. ``clean``: the exact vectors. ``pvnet-like``: the default, calibrated to published
#: PVNet accuracy (:class:`SimulatorConfig`). ``network``: fitted to the fields of the shipped end-to-end
#: SSPE-ours network (cpu-e2e recipe, holepuncher) on both test splits by ``make results-fields``
#: (:mod:`sspe.experiments.field_stats`; ``book/results/field_stats``, whose ``fitted`` entry a test
#: holds these values to): much larger, smooth errors, as a network trained on 2 cores makes them.
SIMULATORS: dict[str, SimulatorConfig] = {
    "clean": SimulatorConfig(noise_deg=0.0, outlier_fraction=0.0, correlated_deg=0.0),
    "pvnet-like": SimulatorConfig(),
    "network": SimulatorConfig(noise_deg=(2.7, 4.3), outlier_fraction=(0.07, 0.17), correlated_deg=(5.5, 45.5)),
}
#: The path of :func:`simulator_level`: level 0, 1, 2.
LEVELS = ("clean", "pvnet-like", "network")


def simulator_level(level: float) -> SimulatorConfig:
    """A simulator on the path clean (level 0) -> pvnet-like (1) -> network (2): each range end
    interpolated linearly between the two named simulators the level lies between.

    >>> simulator_level(1.5).noise_deg
    (1.85, 3.65)
    """
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0 <= level <= len(LEVELS) - 1:
        raise ValueError(f"expected a level in [0, {len(LEVELS) - 1}], got {level!r}")
    i = min(int(level), len(LEVELS) - 2)
    a, b, f = SIMULATORS[LEVELS[i]], SIMULATORS[LEVELS[i + 1]], float(level) - i
    mix = {name: tuple(round((1 - f) * x + f * y, 6) for x, y in zip(getattr(a, name), getattr(b, name)))
           for name in ("noise_deg", "outlier_fraction", "correlated_deg")}
    return SimulatorConfig(**mix, correlated_cells=a.correlated_cells)


@dataclass(frozen=True)
class ImageNoise:
    """The draws shared by the dense and the sparse simulation of one image.

    Attributes:
        noise_rad: sigma_n of this image, radians.
        outlier_fraction: rho of this image.
        correlated_rad: sigma_c of this image, radians.
        grid: (n, cells + 1, cells + 1) offset angles at the grid nodes, radians.
        outliers: (h, w) bool outlier flags of the pixels of the box.
        box: (x0, y0, x1, y1) the mask's bounding box in pixels, exclusive ends.
    """

    noise_rad: float
    outlier_fraction: float
    correlated_rad: float
    grid: np.ndarray
    outliers: np.ndarray
    box: tuple


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Bounding box (x0, y0, x1, y1), exclusive ends, of a (H, W) bool mask; None if it is empty."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return None
    y0, y1 = np.flatnonzero(rows)[[0, -1]]
    x0, x1 = np.flatnonzero(cols)[[0, -1]]
    return int(x0), int(y0), int(x1) + 1, int(y1) + 1


def _check(mask, kpts_2d, cfg) -> tuple[np.ndarray, np.ndarray]:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"expected mask of shape (H, W), got {mask.shape}")
    kpts = np.asarray(kpts_2d, dtype=np.float64)
    if kpts.ndim != 2 or kpts.shape[1] != 2 or len(kpts) == 0:
        raise ValueError(f"expected kpts_2d of shape (n, 2) with n >= 1, got {kpts.shape}")
    if not np.isfinite(kpts).all():
        raise ValueError("expected finite kpts_2d, got non-finite values")
    if not isinstance(cfg, SimulatorConfig):
        raise ValueError(f"expected cfg a SimulatorConfig, got {type(cfg).__name__}")
    return mask.astype(bool, copy=False), kpts


def draw_image_noise(mask: np.ndarray, n: int, rng: np.random.Generator, cfg: SimulatorConfig) -> ImageNoise:
    """Draw an image's noise levels, offset grid and outlier flags (the shared first draws).

    Args:
        mask: (H, W) bool non-empty mask.
        n: number of keypoints.
        rng: the random generator.
        cfg: the simulator's parameters.
    """
    box = mask_box(mask)
    if box is None:
        raise ValueError("expected a non-empty mask, got one without pixels")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"expected rng a numpy.random.Generator, got {type(rng).__name__}")
    sigma_n = math.radians(rng.uniform(*cfg.noise_deg))
    rho = rng.uniform(*cfg.outlier_fraction)
    sigma_c = math.radians(rng.uniform(*cfg.correlated_deg))
    nodes = cfg.correlated_cells + 1
    grid = rng.standard_normal((n, nodes, nodes)) * sigma_c  # (n, c+1, c+1) radians
    x0, y0, x1, y1 = box
    outliers = rng.random((y1 - y0, x1 - x0)) < rho  # (h, w)
    return ImageNoise(sigma_n, rho, sigma_c, grid, outliers, box)


def _offsets(grid: np.ndarray, box: tuple, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of the (n, g, g) node grid at pixels (xs, ys), each (n, P) -> (n, P)."""
    x0, y0, x1, y1 = box
    cells = grid.shape[1] - 1
    gx = (xs - x0) / max(x1 - 1 - x0, 1) * cells  # node coordinates in [0, cells]
    gy = (ys - y0) / max(y1 - 1 - y0, 1) * cells
    ix = np.clip(np.floor(gx).astype(np.int64), 0, cells - 1)
    iy = np.clip(np.floor(gy).astype(np.int64), 0, cells - 1)
    fx, fy = gx - ix, gy - iy
    k = np.arange(grid.shape[0])[:, None]  # (n, 1)
    top = grid[k, iy, ix] * (1 - fx) + grid[k, iy, ix + 1] * fx
    bottom = grid[k, iy + 1, ix] * (1 - fx) + grid[k, iy + 1, ix + 1] * fx
    return top * (1 - fy) + bottom * fy


def offset_basis(box: tuple, xs: np.ndarray, ys: np.ndarray, cells: int) -> np.ndarray:
    """The correlated offset as a linear map: (P, (cells + 1)^2) weights B with ``c(p) = B @ grid.ravel()``.

    The bilinear interpolation of step 3 at pixels (xs, ys), each (P,), over the box's node grid
    (row-major nodes), so that an offset field can be fitted to measured errors by least squares.
    """
    xs, ys = np.asarray(xs, np.float64).reshape(1, -1), np.asarray(ys, np.float64).reshape(1, -1)
    if xs.shape != ys.shape:
        raise ValueError(f"expected xs and ys of one length, got {xs.shape[1]} and {ys.shape[1]}")
    if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
        raise ValueError(f"expected cells a positive int, got {cells!r}")
    nodes = (cells + 1) ** 2
    unit = np.eye(nodes).reshape(nodes, cells + 1, cells + 1)  # one grid per node
    return _offsets(unit, box, np.repeat(xs, nodes, 0), np.repeat(ys, nodes, 0)).T  # (P, nodes)


def _perturb(kpts: np.ndarray, xs: np.ndarray, ys: np.ndarray, angle: np.ndarray, outlier: np.ndarray,
             outlier_angle: np.ndarray) -> np.ndarray:
    """The simulated vectors at pixels (xs, ys), each (n, P): (n, P, 2) float64 (see module docstring).

    ``angle`` is eps + c_i(p) (radians), ``outlier`` the pixel's flag, ``outlier_angle`` phi.
    """
    dx = kpts[:, 0:1] - xs  # (n, P) ground truth, as sspe.data.targets
    dy = kpts[:, 1:2] - ys
    norm = np.sqrt(dx * dx + dy * dy)
    scale = np.where(norm > 0, 1.0 / np.maximum(norm, 1e-12), 0.0)
    dx, dy = dx * scale, dy * scale
    c, s = np.cos(angle), np.sin(angle)
    vx, vy = c * dx - s * dy, s * dx + c * dy  # rotate by the error angle
    vx = np.where(outlier, np.cos(outlier_angle), vx)
    vy = np.where(outlier, np.sin(outlier_angle), vy)
    return np.stack([vx, vy], axis=-1)


def simulate_crop(mask: np.ndarray, kpts_2d: np.ndarray, rng: np.random.Generator,
                  cfg: SimulatorConfig = SimulatorConfig()) -> tuple[np.ndarray, tuple]:
    """The simulated field on the mask's bounding box only (what the experiments use).

    Args:
        mask: (H, W) bool non-empty object mask.
        kpts_2d: (n, 2) projected keypoints in pixels (x, y) of the same image.
        rng: the random generator (see the module docstring for the order of the draws).
        cfg: the simulator's parameters.

    Returns:
        (field, box): (n, 2, h, w) float32 vectors on the box ``(x0, y0, x1, y1)`` (exclusive ends,
        h = y1 - y0, w = x1 - x0), zero outside the mask. Pasted into a zero (n, 2, H, W) array at
        the box it is :func:`simulate_field`'s result.
    """
    mask, kpts = _check(mask, kpts_2d, cfg)
    n = len(kpts)
    noise = draw_image_noise(mask, n, rng, cfg)
    x0, y0, x1, y1 = noise.box
    h, w = y1 - y0, x1 - x0
    eps = rng.standard_normal((n, h, w)) * noise.noise_rad
    phi = rng.uniform(0.0, 2 * math.pi, (n, h, w))
    ys, xs = np.mgrid[y0:y1, x0:x1]
    xs = np.broadcast_to(xs.reshape(1, -1).astype(np.float64), (n, h * w))  # (n, P)
    ys = np.broadcast_to(ys.reshape(1, -1).astype(np.float64), (n, h * w))
    angle = eps.reshape(n, -1) + _offsets(noise.grid, noise.box, xs, ys)
    outlier = np.broadcast_to(noise.outliers.reshape(1, -1), (n, h * w))
    vec = _perturb(kpts, xs, ys, angle, outlier, phi.reshape(n, -1))  # (n, P, 2)
    inside = mask[y0:y1, x0:x1].reshape(1, -1, 1)
    field = np.where(inside, vec, 0.0).reshape(n, h, w, 2).transpose(0, 3, 1, 2)
    return np.ascontiguousarray(field, dtype=np.float32), noise.box


def simulate_field(mask: np.ndarray, kpts_2d: np.ndarray, rng: np.random.Generator,
                   cfg: SimulatorConfig = SimulatorConfig()) -> np.ndarray:
    """A simulated PVNet vector field for one object (dense, full image).

    Args:
        mask: (H, W) bool object mask (the pixels the network would segment).
        kpts_2d: (n, 2) projected keypoints in pixels (x, y).
        rng: the random generator.
        cfg: the simulator's parameters; with every range at 0 the result equals
            :func:`sspe.data.targets.vector_field_targets` (up to float32 rounding).

    Returns:
        (n, 2, H, W) float32 vectors (dx, dy), zero outside the mask (all zero for an empty mask,
        which draws nothing from ``rng``).
    """
    mask, kpts = _check(mask, kpts_2d, cfg)
    out = np.zeros((len(kpts), 2, *mask.shape), np.float32)
    if not mask.any():
        return out
    crop, (x0, y0, x1, y1) = simulate_crop(mask, kpts, rng, cfg)
    out[:, :, y0:y1, x0:x1] = crop
    return out


def simulate_at(mask: np.ndarray, kpts_2d: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                rng: np.random.Generator, cfg: SimulatorConfig = SimulatorConfig()) -> np.ndarray:
    """The simulated vectors at given mask pixels only (the fast path of head training).

    Args:
        mask: (H, W) bool non-empty object mask.
        kpts_2d: (n, 2) projected keypoints in pixels (x, y).
        xs, ys: (n, m) integer pixel coordinates (column, row) for each keypoint, inside the mask.
        rng: the random generator (shares its first draws with :func:`simulate_crop`).
        cfg: the simulator's parameters.

    Returns:
        (n, m, 2) float32 vectors (dx, dy) for keypoint i at pixel (xs[i, k], ys[i, k]).
    """
    mask, kpts = _check(mask, kpts_2d, cfg)
    n = len(kpts)
    xs, ys = np.asarray(xs), np.asarray(ys)
    if xs.shape != ys.shape or xs.ndim != 2 or xs.shape[0] != n:
        raise ValueError(f"expected xs and ys of shape ({n}, m), got {xs.shape} and {ys.shape}")
    if not (np.issubdtype(xs.dtype, np.integer) and np.issubdtype(ys.dtype, np.integer)):
        raise ValueError(f"expected integer pixel coordinates, got {xs.dtype} and {ys.dtype}")
    H, W = mask.shape
    inside = (xs >= 0) & (xs < W) & (ys >= 0) & (ys < H)
    if not inside.all() or not mask[ys, xs].all():
        raise ValueError("expected every (xs, ys) pixel inside the mask")
    noise = draw_image_noise(mask, n, rng, cfg)
    x0, y0 = noise.box[:2]
    m = xs.shape[1]
    eps = rng.standard_normal((n, m)) * noise.noise_rad
    phi = rng.uniform(0.0, 2 * math.pi, (n, m))
    xf, yf = xs.astype(np.float64), ys.astype(np.float64)
    angle = eps + _offsets(noise.grid, noise.box, xf, yf)
    outlier = noise.outliers[ys - y0, xs - x0]
    return _perturb(kpts, xf, yf, angle, outlier, phi).astype(np.float32)


def angular_errors_deg(vectors: np.ndarray, mask: np.ndarray, kpts_2d: np.ndarray) -> np.ndarray:
    """Angle between a field's vectors and the ground-truth directions, on the mask's pixels.

    Measures a simulated or a predicted field alike (e.g. to compare a trained PVNet's errors with
    the simulator's parameters).

    Args:
        vectors: (n, 2, H, W) vectors (any length; zero vectors give NaN).
        mask: (H, W) bool pixels to measure.
        kpts_2d: (n, 2) keypoints in pixels (x, y).

    Returns:
        (n, P) angles in degrees in [0, 180] for the P mask pixels in row-major order (NaN where a
        vector or the ground-truth direction is zero).
    """
    return np.abs(signed_angular_errors_deg(vectors, mask, kpts_2d))


def signed_angular_errors_deg(vectors: np.ndarray, mask: np.ndarray, kpts_2d: np.ndarray) -> np.ndarray:
    """:func:`angular_errors_deg` with its sign: the angle in (-180, 180] that rotates the true
    direction onto the vector, positive as the simulator's error angle (step 2: +eps turns d from x
    towards y), so that a simulated inlier's value is exactly its eps + c_i(p)."""
    mask = np.asarray(mask, dtype=bool)
    kpts = np.asarray(kpts_2d, dtype=np.float64)
    vectors = np.asarray(vectors, dtype=np.float64)
    if mask.ndim != 2 or kpts.ndim != 2 or kpts.shape[1] != 2 or vectors.shape != (len(kpts), 2, *mask.shape):
        raise ValueError(f"expected vectors (n, 2, H, W), mask (H, W), kpts_2d (n, 2); got "
                         f"{vectors.shape}, {mask.shape}, {kpts.shape}")
    ys, xs = np.nonzero(mask)
    dx, dy = kpts[:, 0:1] - xs, kpts[:, 1:2] - ys  # (n, P)
    vx, vy = vectors[:, 0, ys, xs], vectors[:, 1, ys, xs]
    cross, dot = dx * vy - dy * vx, dx * vx + dy * vy
    with np.errstate(invalid="ignore"):
        angle = np.degrees(np.arctan2(cross, dot))
    zero = (np.hypot(dx, dy) == 0) | (np.hypot(vx, vy) == 0)
    return np.where(zero, np.nan, angle)
