"""Head-training samples drawn a batch at a time (Study A): :class:`BatchedSampler`.

What :class:`sspe.experiments.head_training.TrainingSampler` draws (steps 1-4 of that module), for B
samples at once. ``pose_update`` "exact" only: "pnp" solves PnP per sample, and :func:`make_sampler`
then returns the numpy ``TrainingSampler``. Per batch:

1. B usable instances, uniformly; theta ~ U(augment.rotate_deg), s ~ U(augment.scale_range).
2. The pose and homography of :func:`sspe.data.augment.warp_sample` (shift 0, scale_mode "depth"). The
   mask is not warped as an image: each target pixel inside H(polygon around the mask) maps back
   through H^-1 and reads the source pixel it rounds to, as ``cv2.warpPerspective`` INTER_NEAREST
   does (a tie at exactly half a pixel may round the other way). Target pixels lie in row segments of
   :data:`CHUNK` pixels held as bit masks: a batch costs its own pixels, not B times the largest box.
   A warp that leaves no pixel keeps the instance as it is (as ``TrainingSampler``).
3. Random erasing, :func:`sspe.data.augment.random_erase`'s rule on the warped mask's box.
4. m pixels per keypoint among the n_b left: ranks in [0, n_b) mapped to pixels through the segments'
   cumulative count and a bit select. n_b >= 4 m: m uniform ranks, a row with a repeat replaced by
   the first m distinct of m + e fresh ones (drawn again if fewer): an ordered uniform m-subset;
   m <= n_b < 4 m: the m smallest of n_b uniform keys; 0 < n_b < m: with replacement; n_b = 0:
   ``valid`` False and u = 0.
5. :mod:`sspe.simulate`'s vectors there and u = [x_n, y_n, dx, dy] in the full image's K. A pixel's
   outlier flag compares rho with a uniform hashed (splitmix64) from the pixel and a per-batch draw,
   so keypoints that draw the same pixel share it, as in ``simulate_at``.

The per-pixel work is torch; the bookkeeping of samples, rows and segments is numpy (5x cheaper per
call on such small arrays). A ``torch.Generator`` seeded from (seed, obj_id) makes a fixed number of
draws per batch, the data-dependent ones of step 4 come from a second one (streams of variants that
erase differently stay paired). Same seed, bit-identical batches; they differ from
``TrainingSampler``'s draw by draw, not in distribution.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from sspe.config import Config
from sspe.experiments.head_training import HeadOptions, TrainingSampler
from sspe.experiments.instances import Instances, ObjectModel
from sspe.simulate import SimulatorConfig

__all__ = ["BatchedSampler", "make_sampler", "CHUNK"]

CHUNK = 32  #: target pixels per row segment of the warped masks (the bits of one word)
ASPECT = (0.3, 3.3)  # random_erase's default aspect range (height / width)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_PACK = np.uint64(0x0102040810204080)  # x * _PACK >> 56: the low bits of x's 8 bytes (0 or 1) as one byte
_BITS = (np.arange(1 << 16, dtype=np.int32)[:, None] >> np.arange(16)) & 1  # (65536, 16) bits of each word
_POP16 = _BITS.sum(1).astype(np.int64)  # set bits of a 16-bit word
_SEL16 = np.zeros((1 << 16, 16), np.uint8)  # _SEL16[w, q]: position of the q-th set bit of w
_SEL16[np.nonzero(_BITS)[0], (np.cumsum(_BITS, 1) - 1)[_BITS > 0]] = np.nonzero(_BITS)[1]
_SEL16 = _SEL16.ravel()
del _BITS


def make_sampler(obj: ObjectModel, instances: Instances, config: Config, options: HeadOptions,
                 sim: SimulatorConfig, seed: int):
    """The sampler of ``options``: :class:`BatchedSampler` for ``sampler`` "batched" with
    ``pose_update`` "exact", else the numpy :class:`~sspe.experiments.head_training.TrainingSampler`."""
    if options.sampler == "batched" and options.pose_update == "exact":
        return BatchedSampler(obj, instances, config, options, sim, seed)
    return TrainingSampler(obj, instances, config, options, sim, seed)


def _select(bits: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Position of the q-th (from 0) set bit of each 32-bit word ``bits`` (int64, same shapes)."""
    low = bits & 0xFFFF
    c = _POP16[low]
    up = q >= c  # in the high half
    return _SEL16[np.where(up, bits >> 16, low) * 16 + np.where(up, q - c, q)] + up * 16


def _polygon(mask: np.ndarray, x0: int, y0: int, sides: int = 16) -> np.ndarray:
    """(sides, 2) vertices (x, y), full-image px, of a convex polygon holding a crop's pixel squares: the
    crossings of consecutive support lines in ``sides`` directions (16 add ~1 % to a disc's area)."""
    rows = np.flatnonzero(mask.any(1))
    first, last = mask[rows].argmax(1), mask.shape[1] - 1 - mask[rows, ::-1].argmax(1)
    pts = np.concatenate([np.stack([x + d, rows + e], 1) for x, d in ((first, -0.5), (last, 0.5))
                          for e in (-0.5, 0.5)]) + (x0, y0)
    a = 2 * np.pi * np.arange(sides) / sides
    n = np.stack([np.cos(a), np.sin(a)], 1)  # outward normals
    h = (pts @ n.T).max(0)  # support values: n_i . p <= h_i
    return np.linalg.solve(np.stack([n, np.roll(n, -1, 0)], 1), np.stack([h, np.roll(h, -1)], 1)[..., None])[..., 0]


def _zoom(s: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(B, 3, 3) zooms by s (B,) about c (B, 2): [[s, 0, (1 - s) c_x], [0, s, (1 - s) c_y], [0, 0, 1]]."""
    S = np.zeros((len(s), 3, 3))
    S[:, 0, 0] = S[:, 1, 1] = s
    S[:, :2, 2], S[:, 2, 2] = (1 - s)[:, None] * c, 1
    return S


class BatchedSampler:
    """Draws training batches of direction vectors for one object, B samples at once (module docstring).

    Args:
        obj: the object; ``kpts_3d`` (n, 3) mm with n = ``config.model.n_keypoints``.
        instances: its training instances (those with empty masks are skipped).
        config: the variant's config (``model.m_vectors``, ``augment``).
        options: head-training options (``pose_augment``; ``pose_update`` must be "exact").
        sim: the simulator's parameters.
        seed: non-negative int; with ``obj.obj_id`` it seeds the generators.
    """

    def __init__(self, obj: ObjectModel, instances: Instances, config: Config, options: HeadOptions,
                 sim: SimulatorConfig, seed: int) -> None:
        for name, value, kind in (("obj", obj, ObjectModel), ("instances", instances, Instances),
                                  ("config", config, Config), ("options", options, HeadOptions),
                                  ("sim", sim, SimulatorConfig)):
            if not isinstance(value, kind):
                raise ValueError(f"expected {name} a {kind.__name__}, got {type(value).__name__}")
        kpts = np.asarray(obj.kpts_3d, np.float64)
        for bad, what in ((options.pose_update != "exact", f"options.pose_update 'exact' (TrainingSampler does "
                           f"the others), got {options.pose_update!r}"),
                          (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0,
                           f"seed a non-negative int, got {seed!r}"),
                          (kpts.shape != (config.model.n_keypoints, 3) or not np.isfinite(kpts).all(),
                           f"obj.kpts_3d finite of shape ({config.model.n_keypoints}, 3), got {kpts.shape}"),
                          (instances.obj_id != obj.obj_id,
                           f"instances of object {obj.obj_id}, got object {instances.obj_id}")):
            if bad:
                raise ValueError(f"expected {what}")
        self.obj, self.config, self.options, self.sim = obj, config, options, sim
        self.usable = u = instances.nonempty()
        if len(u) == 0:
            raise ValueError(f"no training instance of object {obj.name} has a visible pixel")
        self.n, self.m, N = len(kpts), config.model.sampled_vectors, len(u)
        self.K, R, self.t = (np.asarray(a, np.float64)[u] for a in (instances.K, instances.R, instances.t))
        c_m = 0.5 * (kpts.min(0) + kpts.max(0))  # model-frame centre c_m, mm
        self.X_c = R @ c_m + self.t  # (N, 3) the centre in the camera frame, mm
        if not (self.X_c[:, 2] > 0).all():
            raise ValueError("expected the object centre in front of the camera in every usable instance")
        k = self.X_c / np.linalg.norm(self.X_c, axis=1, keepdims=True)  # the viewing ray R_c turns about
        k_x = np.zeros((N, 3, 3))  # [k]x, the cross-product matrix
        k_x[:, [2, 0, 1], [1, 2, 0]], k_x[:, [1, 2, 0], [2, 0, 1]] = k, -k
        k_x2, K_inv, Rc, eye = k_x @ k_x, np.linalg.inv(self.K), R @ c_m, np.broadcast_to(np.eye(3), (N, 3, 3))
        # R_c = I + sin(theta) [k]x + (1 - cos(theta)) [k]x^2 (Rodrigues), so R' = R_c R, R' c_m,
        # K R_c K^-1 and K R_c^T K^-1 are L[0] + sin(theta) L[1] + (1 - cos(theta)) L[2]
        parts = [[R, Rc, eye, eye], [k_x @ R, k_x @ Rc[..., None], self.K @ k_x @ K_inv, -self.K @ k_x @ K_inv],
                 [k_x2 @ R, k_x2 @ Rc[..., None], self.K @ k_x2 @ K_inv, self.K @ k_x2 @ K_inv]]
        self.lin = np.stack([np.concatenate([a.reshape(N, -1) for a in row], 1) for row in parts])  # (3, N, 30)
        p = (self.K @ self.X_c[..., None])[..., 0]
        self.c = p[:, :2] / p[:, 2:]  # projected centre c, px
        self.box = np.asarray(instances.boxes, np.int64)[u]  # (N, 4) x0, y0, x1, y1
        pads = [np.pad(np.asarray(instances.masks[i], bool), 1) for i in u]  # a zero border: reads outside
        size = np.array([a.shape for a in pads], np.int64)
        if size.prod(1).sum() >= 2 ** 31:
            raise ValueError("expected the training masks to hold fewer than 2^31 pixels in all")
        offset = np.cumsum(size.prod(1)) - size.prod(1)  # flat start of each padded crop
        self.limits = np.stack([size[:, 1] - 1, size[:, 0] - 1, offset], 1).astype(np.int32)
        self.src = torch.from_numpy(np.concatenate([a.ravel() for a in pads]).astype(np.uint8))
        self.polygon = np.stack([_polygon(np.asarray(instances.masks[i], bool), *self.box[j, :2])
                                 for j, i in enumerate(u)])  # (N, 16, 2)
        self.kpts = kpts
        state = np.random.SeedSequence([int(seed), int(obj.obj_id)]).generate_state(2, np.uint64) >> 1
        self.generator = torch.Generator().manual_seed(int(state[0]))  # the fixed draws of a batch
        self.redraws = torch.Generator().manual_seed(int(state[1]))  # the data-dependent ones
        self._work: dict[str, torch.Tensor] = {}

    def _buffer(self, name: str, shape: tuple, dtype: torch.dtype) -> torch.Tensor:
        """A reused work array (fresh large allocations page-fault: they cost more than the maths)."""
        numel, buf = math.prod(shape), self._work.get(name)
        if buf is None or buf.numel() < numel:
            buf = self._work[name] = torch.empty(numel * 3 // 2 + 64, dtype=dtype)
        return buf[:numel].view(shape)

    def _uniform(self, *shape: int) -> np.ndarray:  # the data-dependent draws
        return torch.rand(*shape, generator=self.redraws, dtype=torch.float64).numpy()

    def _pose(self, pick: np.ndarray, theta_deg: np.ndarray, s: np.ndarray):
        """Step 2's pose: (R' (B, 3, 3), t' (B, 3) mm, H and H^-1 (B, 3, 3): source -> target pixel)."""
        th = np.deg2rad(theta_deg)[:, None]
        L = self.lin[:, pick]
        X = L[0] + np.sin(th) * L[1] + (1 - np.cos(th)) * L[2]
        R_new, Rc_new = X[:, :9].reshape(-1, 3, 3), X[:, 9:12]  # R' = R_c R and R' c_m
        KRK, KRK_inv = X[:, 12:21].reshape(-1, 3, 3), X[:, 21:].reshape(-1, 3, 3)  # K R_c K^-1, K R_c^T K^-1
        same = ((theta_deg == 0) & (s == 1))[:, None]  # not augmented: t exactly
        # t' = (R' c_m + R_c t) / s - R' c_m = X_c / s - R' c_m: R_c keeps X_c, on its axis
        t_new = np.where(same, self.t[pick], self.X_c[pick] / s[:, None] - Rc_new)
        c = self.c[pick]
        return R_new, t_new, _zoom(s, c) @ KRK, KRK_inv @ _zoom(1 / s, c)  # H = S K R_c K^-1

    def _warp(self, pick: np.ndarray, H: np.ndarray, H_inv: np.ndarray) -> dict:
        """Step 2's mask: the nearest-neighbour warped masks as S row segments of CHUNK target pixels.

        Returns:
            dict: ``origin`` (B, 2) target box corner (x, y) px, ``size`` (B, 2) its width and height;
            ``first``/``per`` (B,) the sample's first segment and their number; ``a0``, ``j`` (S,) the
            segment's first column and row in the box; ``bits`` (S,) int64 its pixels (bit k: column
            a0 + k); ``M`` (S CHUNK,) uint8 torch, the pixels.
        """
        B = len(pick)
        poly = self.polygon[pick]
        q = poly @ H[:, :, :2].transpose(0, 2, 1) + H[:, None, :, 2]
        v = q[..., :2] / q[..., 2:]  # the polygon, warped: holds every target pixel centre of the mask
        o = np.floor(v.min(1))  # target box with 1 px margins
        W, Ht = (np.floor(v.max(1)) + 2 - o).astype(np.int64).T
        # each row's span of the polygon: its edges' half-planes n . p <= h bound x on the row
        n = (np.roll(v, -1, 1) - v)[..., ::-1] * (1.0, -1.0)
        n = np.where(((n * (v.mean(1, keepdims=True) - v)).sum(2) > 0)[..., None], -n, n)  # outward
        side = np.sign(n[..., 0]) * (np.abs(n[..., 0]) > 1e-9)  # -1: bounds x from below, 1: above
        nx = np.where(side != 0, n[..., 0], 1.0)
        icpt, slope = (n * v).sum(2) / nx, -n[..., 1] / nx  # x <= or >= icpt + slope Y
        coef = np.stack([np.where(side < 0, icpt, -np.inf), np.where(side < 0, slope, 0.0),
                         np.where(side > 0, icpt, np.inf), np.where(side > 0, slope, 0.0)]).astype(np.float32)
        coef = coef.transpose(0, 2, 1)  # (4, sides, B)
        rs = np.repeat(np.arange(B), Ht)  # sample of each target row
        j_r = np.arange(len(rs)) - np.repeat(np.cumsum(Ht) - Ht, Ht)  # row in its box
        c, o_r = np.repeat(coef, Ht, 2), np.repeat(o, Ht, 0)  # (4, sides, R), (R, 2)
        Y = (o_r[:, 1] + j_r).astype(np.float32)
        lo = np.maximum(np.floor((c[0] + c[1] * Y).max(0)) - o_r[:, 0], 0).astype(np.int64)
        hi = np.floor((c[2] + c[3] * Y).min(0)) + 2 - o_r[:, 0]
        nc = np.maximum(np.ceil((hi - lo) / CHUNK), j_r == 0).astype(np.int64)  # segments, >= 1 per sample
        row = np.repeat(np.arange(len(rs)), nc)
        a0 = lo[row] + (np.arange(len(row)) - np.repeat(np.cumsum(nc) - nc, nc)) * CHUNK
        j, S = j_r[row], len(row)
        per = np.bincount(rs, nc, B).astype(np.int64)
        # G: target (a, j) in its box -> padded-crop position + 0.5, G = T(1.5 - x0, 1.5 - y0) H^-1 T(o)
        G = H_inv.copy()
        G[:, :, 2] += (G[:, :, :2] @ o[..., None])[..., 0]
        G[:, :2] += (1.5 - self.box[pick, :2])[..., None] * G[:, 2:]
        g = np.repeat(G.transpose(1, 2, 0), per, 2).astype(np.float32)  # (3, 3, S)
        const = torch.from_numpy((g[:, 0] * a0 + g[:, 1] * j + g[:, 2]).astype(np.float32))  # (3, S)
        num = self._buffer("num", (3, S, CHUNK), torch.float32)
        cols = torch.arange(CHUNK, dtype=torch.float32)
        for r, slope in enumerate(torch.from_numpy(g[:, 0])):  # [n_x, n_y, d] = G [a0 + a, j, 1], a < CHUNK
            torch.mul(slope[:, None], cols, out=num[r]).add_(const[r, :, None])
        num[:2].div_(num[2:3])  # source position (x, y) - (x0, y0) + 1.5
        idx = self._buffer("idx", (2, S, CHUNK), torch.int32)
        idx.copy_(num[:2]).clamp_min_(0)  # truncation: round to the nearest pixel; < 0 reads the border
        lim = torch.from_numpy(np.repeat(self.limits[pick], per, 0))  # (S, 3): pw - 1, ph - 1, offset
        torch.minimum(idx[0], lim[:, 0:1], out=idx[0])
        torch.minimum(idx[1], lim[:, 1:2], out=idx[1])
        flat = idx[1].mul_(lim[:, 0:1] + 1).add_(idx[0]).add_(lim[:, 2:3]).view(-1)
        M = torch.index_select(self.src, 0, flat, out=self._buffer("mask", (S * CHUNK,), torch.uint8))
        byte = ((M.numpy().view(np.uint64) * _PACK) >> np.uint64(56)).reshape(S, 4)  # 8 pixels -> 8 bits
        bits = (byte[:, 0] | byte[:, 1] << np.uint64(8) | byte[:, 2] << np.uint64(16) | byte[:, 3] << np.uint64(24))
        return {"origin": o.astype(np.int64), "size": np.stack([W, Ht], 1), "first": np.cumsum(per) - per,
                "per": per, "a0": a0, "j": j, "bits": bits.astype(np.int64), "M": M}

    def _extent(self, w: dict, lo: np.ndarray, hi: np.ndarray):
        """Pixels and bounding box of each mask, leaving out columns [lo, hi) of each segment (S,).

        Returns:
            (n_b (B,), box (B, 4) (x0, y0, x1, y1) in the target box, exclusive ends, and per
            segment the kept pixels as bits (S,) and their number (S,)).
        """
        bits = w["bits"] & ~((1 << hi) - (1 << lo))
        low, high = bits & 0xFFFF, bits >> 16
        cl, ch = _POP16[low], _POP16[high]
        kept, up, dn = cl + ch, ch > 0, cl == 0
        x_first = w["a0"] + _SEL16[np.where(dn, high, low) * 16] + dn * 16  # its lowest set bit
        x_last = w["a0"] + _SEL16[np.maximum(np.where(up, high * 16 + ch, low * 16 + cl) - 1, 0)] + up * 16
        on, f = kept > 0, w["first"]
        box = np.stack([np.minimum.reduceat(np.where(on, x_first, 1 << 40), f),
                        np.minimum.reduceat(np.where(on, w["j"], 1 << 40), f),
                        np.maximum.reduceat(np.where(on, x_last, -1), f) + 1,
                        np.maximum.reduceat(np.where(on, w["j"], -1), f) + 1], 1)
        return np.add.reduceat(kept, f), box, bits, kept

    def _erase(self, box: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Step 3, random_erase's rule: (B, 4) rectangles (x0, y0, x1, y1) in the target box (empty: none).

        ``u`` (5, B) uniforms: apply (< erase_prob), fraction, aspect, column, row.
        """
        aug = self.config.augment
        bw, bh = (box[:, 2:] - box[:, :2]).T.astype(np.float64)
        frac = aug.erase_fraction[0] + (aug.erase_fraction[1] - aug.erase_fraction[0]) * u[1]
        area = frac * bw * bh  # the rectangle's area: a fraction of the box's
        f_lo, f_hi = frac * bh / bw, bh / (np.maximum(frac, 1e-12) * bw)  # aspects h / w that fit the box
        r_lo, r_hi = np.maximum(f_lo, ASPECT[0]), np.minimum(f_hi, ASPECT[1])
        near = np.where(f_hi < ASPECT[0], f_hi, f_lo)  # no overlap: the feasible aspect nearest the range
        r_lo, r_hi = np.where(r_lo > r_hi, near, r_lo), np.where(r_lo > r_hi, near, r_hi)
        r = np.exp(np.log(r_lo) + (np.log(r_hi) - np.log(r_lo)) * u[2])  # log-uniform aspect
        h_e = np.minimum(np.maximum(np.round(np.sqrt(area * r)), 1), bh)
        w_e = np.minimum(np.maximum(np.round(area / h_e), 1), bw)
        x0 = box[:, 0] + (u[3] * (bw - w_e + 1)).astype(np.int64)  # uniform placement inside the box
        y0 = box[:, 1] + (u[4] * (bh - h_e + 1)).astype(np.int64)
        rect = np.stack([x0, y0, x0 + w_e.astype(np.int64), y0 + h_e.astype(np.int64)], 1)
        return np.where((u[0] < aug.erase_prob)[:, None], rect, 0)

    def _ranks(self, n_b: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Step 4: (B, n, m) ranks in [0, n_b) from uniforms ``u`` (B, n, m) (zeros where n_b = 0).

        n_b >= 4 m: a row of ``u``'s ranks is kept if it has no repeat (so it is a uniform ordered
        m-subset), else replaced as the module docstring says.
        """
        m = self.m
        k = (u * n_b[:, None, None]).astype(np.int64)  # with replacement (0 < n_b < m)
        keyed = (n_b >= m) & (n_b < 4 * m)  # the m smallest of n_b uniform keys
        if keyed.any():
            L = int(n_b[keyed].max())
            keys = self._uniform(int(keyed.sum()), self.n, L)
            keys[np.broadcast_to(np.arange(L) >= n_b[keyed][:, None, None], keys.shape)] = 2.0
            k[keyed] = np.argsort(keys, 2)[..., :m]
        sorted_k = np.sort(k, 2)
        redo = np.flatnonzero(((n_b >= 4 * m)[:, None] & (sorted_k[..., 1:] == sorted_k[..., :-1]).any(2)).ravel())
        if len(redo):  # repeated ranks: the first m distinct of m + e fresh ones, drawn again if fewer
            limit, e, rows = n_b.repeat(self.n)[redo, None], m // 4 + 8, k.reshape(-1, m)
            while len(redo):
                cand = (self._uniform(len(redo), m + e) * limit).astype(np.int64)
                order = np.argsort(cand, 1, kind="stable")
                s = np.take_along_axis(cand, order, 1)
                again = np.zeros(cand.shape, bool)
                np.put_along_axis(again, order[:, 1:], s[:, 1:] == s[:, :-1], 1)  # later copies of a rank
                keep = ~again & (np.cumsum(~again, 1) <= m)
                full = keep.sum(1) == m
                rows[redo[full]] = cand[full][keep[full]].reshape(-1, m)
                redo, limit = redo[~full], limit[~full]
        return k

    def batch(self, size: int) -> dict:
        """``size`` samples, as ``TrainingSampler.batch``.

        Returns:
            dict: ``u`` (B, n, m, 4) float32 [x_n, y_n, dx, dy]; ``R`` (B, 3, 3) and ``t`` (B, 3) mm
            float32, the augmented pose; ``valid`` (B,) bool, some pixel left; ``few`` (B,) bool,
            fewer than m pixels left.
        """
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"expected size a positive int, got {size!r}")
        B, n, m, gen, aug, sim = int(size), self.n, self.m, self.generator, self.config.augment, self.sim
        pick = torch.randint(len(self.usable), (B,), generator=gen).numpy()
        U = torch.rand(10, B, generator=gen, dtype=torch.float64).numpy()
        u_rank = torch.rand(B, n, m, generator=gen, dtype=torch.float64).numpy()
        nodes = sim.correlated_cells + 1
        normal = torch.randn(B, n, nodes * nodes + m, generator=gen)
        phi = torch.rand(B, n, m, generator=gen) * (2 * math.pi)  # outlier directions, U[0, 2 pi)
        salt = np.uint64(torch.randint(1 << 62, (), generator=gen).item())
        theta = aug.rotate_deg[0] + (aug.rotate_deg[1] - aug.rotate_deg[0]) * U[0]  # theta ~ U(rotate_deg)
        scale = aug.scale_range[0] + (aug.scale_range[1] - aug.scale_range[0]) * U[1]  # s ~ U(scale_range)
        if not self.options.pose_augment:
            theta, scale = np.zeros(B), np.ones(B)
        R, t, w, n_b, box = self.augment(pick, theta, scale)
        rect, a0, j = self._erase(box, U[2:7]), w["a0"], w["j"]
        r = np.repeat(rect, w["per"], 0)  # the segment's columns inside the rectangle: [lo, hi)
        inside = (j >= r[:, 1]) & (j < r[:, 3])
        lo = np.where(inside, np.clip(r[:, 0] - a0, 0, CHUNK), 0)
        hi = np.maximum(np.where(inside, np.clip(r[:, 2] - a0, 0, CHUNK), 0), lo)
        n_b, box, bits, kept = self._extent(w, lo, hi)  # after erasing
        P = np.cumsum(kept)  # remaining pixels in the segments up to each
        g = (P - kept)[w["first"], None, None] + self._ranks(n_b, u_rank)  # rank among all remaining pixels
        g = np.where(n_b[:, None, None] > 0, g, 0)  # (any pixel where none is left: u is 0 there)
        s = np.r_[np.repeat(np.arange(len(P)), kept), len(P) - 1][g]  # its segment
        col = _select(bits[s], g - (P - kept)[s])  # the segment's pixel of that rank
        xl, yl = a0[s] + col, j[s]  # (B, n, m) in the target box
        h = (s * CHUNK + col).astype(np.uint64) * _GOLDEN + salt  # a uniform per pixel: splitmix64 of
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)  # its index and a draw, so the
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)  # keypoints drawing one pixel
        flag = ((h ^ (h >> np.uint64(31))) >> np.uint64(40)).astype(np.float32) / 2.0 ** 24  # share its flag
        # step 5, per image: sigma_n, rho, sigma_c ~ U(range); the grid spans the final mask's box
        lvl = [torch.from_numpy(a + (b - a) * v).float()[:, None, None] for v, (a, b) in
               zip(U[7:], (sim.noise_deg, sim.outlier_fraction, sim.correlated_deg))]
        cells, span = sim.correlated_cells, np.maximum(box[:, 2:] - 1 - box[:, :2], 1)
        gx = torch.from_numpy((xl - box[:, 0, None, None]) / span[:, 0, None, None] * cells).float()
        gy = torch.from_numpy((yl - box[:, 1, None, None]) / span[:, 1, None, None] * cells).float()
        ix, iy = gx.long().clamp_(0, cells - 1), gy.long().clamp_(0, cells - 1)  # gx, gy >= 0: floor
        fx, fy = gx - ix, gy - iy
        grid = normal[..., :nodes * nodes] * torch.deg2rad(lvl[2])  # N(0, sigma_c^2) at the nodes
        node = lambda dy, dx: torch.gather(grid, 2, (iy + dy) * nodes + ix + dx)  # noqa: E731
        offset = ((node(0, 0) * (1 - fx) + node(0, 1) * fx) * (1 - fy) +
                  (node(1, 0) * (1 - fx) + node(1, 1) * fx) * fy)  # c_i(p), bilinear
        K = self.K[pick]
        p = (self.kpts @ R.transpose(0, 2, 1) + t[:, None]) @ K.transpose(0, 2, 1)  # (B, n, 3)
        X, Y = xl + w["origin"][:, 0, None, None], yl + w["origin"][:, 1, None, None]  # the pixel centre
        dx = torch.from_numpy(p[..., 0, None] / p[..., 2, None] - X).float()  # k_i - p, k_i projected
        dy = torch.from_numpy(p[..., 1, None] / p[..., 2, None] - Y).float()  # under the new pose
        norm = torch.sqrt(dx * dx + dy * dy)
        inv = torch.where(norm > 0, 1 / norm.clamp_min(1e-12), 0.0)  # d = (k_i - p) / |k_i - p|, or 0
        angle = normal[..., nodes * nodes:] * torch.deg2rad(lvl[0]) + offset  # eps ~ N(0, sigma_n^2) + c_i(p)
        c, sn = torch.cos(angle), torch.sin(angle)
        outlier = torch.from_numpy(flag) < lvl[1]
        vx = torch.where(outlier, torch.cos(phi), (c * dx - sn * dy) * inv)  # R(eps + c_i(p)) d
        vy = torch.where(outlier, torch.sin(phi), (sn * dx + c * dy) * inv)
        xn = (X - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]  # x_n = (x - c_x) / f_x
        yn = (Y - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
        valid = torch.from_numpy(n_b > 0)
        u = torch.stack([torch.from_numpy(xn).float(), torch.from_numpy(yn).float(), vx, vy], -1)
        return {"u": u * valid[:, None, None, None], "R": torch.from_numpy(R).float(),
                "t": torch.from_numpy(t).float(), "valid": valid, "few": torch.from_numpy(n_b < m)}

    def augment(self, pick: np.ndarray, theta_deg: np.ndarray, scale: np.ndarray):
        """Step 2 for the usable instances ``pick`` (B,) (rows of ``usable``), rotations and zooms (B,).

        Returns:
            (R' (B, 3, 3), t' (B, 3) mm, the warped masks (``_warp``'s dict), n_b (B,) their pixels,
            box (B, 4) their bounding boxes (x0, y0, x1, y1) in the target box).
        """
        R, t, H, H_inv = self._pose(pick, theta_deg, scale)
        w = self._warp(pick, H, H_inv)
        zero = np.zeros(len(w["a0"]), np.int64)
        n_b, box, *_ = self._extent(w, zero, zero)
        if (n_b == 0).any():  # nothing left: that instance unchanged, as TrainingSampler
            return self.augment(pick, np.where(n_b == 0, 0.0, theta_deg), np.where(n_b == 0, 1.0, scale))
        return R, t, w, n_b, box
