"""The SSPE pose estimator: local features, aggregation, pose regression (Section 2, Eqs. 1, 4, 5).

Input: for each keypoint i, m direction vectors u_ik = [x, y, dx, dy] (see :mod:`sspe.nn.sampling`
for the coordinates: x, y normalised camera coordinates of the pixel, dx, dy the unit vector read
there). Four steps; the defaults go beyond the paper where measurement showed the paper's literal
reading does not learn at a CPU budget (``book/paper_vs_code.md``), each with the paper's choice as
an option:

0. Input normalisation (``input_norm``). ``"centroid"`` (default): with c the centroid and s the RMS
   radius of all n*m sampled pixels of the sample, the head sees x' = (x - c) / s, so that an object
   of 0.1 normalised units and one pixel of 0.002 give inputs of order 1; c and log s go to Phi_g.
   ``"none"``: the paper's raw [x, y, dx, dy].
1. Local features. A shared MLP Phi_s (Linear layers on the last dimension, equivalently SSPE's 1x1
   convolutions; LeakyReLU(0.1) between layers, none after the last, no batch norm, as SSPE) maps
   - single vectors (SSPE-m, -r, -rp): f_ik = Phi_s(u_ik), n x m features, or
   - pairs (SSPE-lc, -ours), Eq. (1): f_ih = Phi_s([u_ik, u_il]), k = 2h - 1, l = 2h, i.e.
     consecutive disjoint pairs of the random sample: n x m/2 features of dimension D.
     ``pair_features`` (beyond the paper, which lets Phi_s learn it) also feeds the intersection
     point X of the pair's two lines and ``|sin|`` of the angle between them (11 inputs).
2. Aggregation, Eq. (4): g_i = Lambda({f_i1, ..., f_ih}) with Lambda = max (SSPE) or mean (ours),
   per keypoint, so the result does not depend on the order of the sampled vectors (or pairs).
3. Pose, Eq. (5): [r, p] = Phi_g([g_1, ..., g_n] (, c, log s)), an MLP with a rotation output r and
   3 translation parameters p.

Rotation (``rotation``, ``rotation_frame``). r is a quaternion (w, x, y, z) (4 outputs, the paper's)
or Zhou et al.'s continuous 6D representation (6 outputs: two columns, Gram-Schmidt). In the
``"allocentric"`` frame (default) r is the rotation relative to the viewing ray of the predicted
translation: R = R_ray(t) R_r, with R_ray the smallest rotation taking the optical axis to t / |t|,
so that an object that moves across the image without turning keeps its target (an apparent
rotation is a function of where the object is); ``"camera"`` regresses R itself.

Translation (``translation``), t in mm:

* ``"size"`` (default): (a, b) = c + s (p_0, p_1) and z = (k / s) exp(p_2), t = z [a, b, 1]: the
  centre starts at the pixels' centroid and the depth at the apparent-size estimate k / s, where k
  (buffer ``size_prior_mm``, mm) is a per-object constant - about the object's RMS radius as seen
  by the sampled pixels - set from the training split by :func:`estimate_size_prior` and stored
  with the weights.
* ``"centre_logdepth"``: (a, b) = (p_0, p_1), z = z_ref exp(p_2) - the object's projected centre
  in normalised coordinates and a log-depth about ``depth_ref_mm``.
* ``"direct"``: t = z_ref p, as SSPE regresses t itself.
* ``"keypoints"`` (beyond the paper): no translation output; t is solved from the head's rotation R
  and the keypoints voted from the vectors (:func:`sspe.nn.keypoint_vote.translation_from_keypoints`:
  the t that best reprojects the object's 3D keypoints, buffer ``keypoints_mm``, onto them), and the
  allocentric frame's ray is the one through the voted keypoints' centroid. Depth then comes from
  the keypoints' geometry, as in PnP, instead of from a regressed correction of the apparent size.
  R enters the solve without its gradient: t has no parameter of the head behind it, and the pose
  loss trains R only through R P. (With R's gradient through t, measured in the head-design study on
  holepuncher, the rotation drifts to explain translation errors: about 50 deg, recall 0-4 %.) End
  to end, t's gradient reaches the network's vectors through the vote.

Anchor (``anchor``, beyond the paper). ``"pixels"`` (default): c and s above are the sampled pixels'
centroid and RMS radius. ``"keypoints"``: a differentiable voting layer
(:func:`sspe.nn.keypoint_vote.vote_keypoints`) estimates each keypoint's 2D position X_i from its m
vectors, and c, s become the centroid and RMS radius of the n voted keypoints: where the vectors
point, which occlusion does not move, instead of where the visible pixels are, which it does (and
k of the ``"size"`` translation is then the training poses' median z s of the true projected
keypoints). ``keypoint_inputs`` also gives Phi_g the n voted keypoints in that frame, (X_i - c) / s
(2n inputs).

The exponents are clamped to [-10, 10] so that exp cannot overflow, with the gradient passed
through the clamp (:func:`clamp_through`): a plain clamp has no gradient outside its range, so a
head whose exponent was once pushed below -10 would predict z = e^-10 k / s (about 0) for ever. (An
end-to-end run did that: ``sspe.config``'s ``cpu-e2e``.) At initialisation every head
predicts the identity (relative) rotation and (p_0, p_1, p_2) ~ 0.

The head works alone (the experiments train heads on simulated vector fields): :meth:`PoseHead.forward`
takes sampled direction vectors (B, n, m, 4); :meth:`PoseHead.forward_dense` takes dense fields
(B, n, 2, H, W), a mask and K, samples and gathers itself.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from sspe.geometry import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from sspe.nn.keypoint_vote import translation_from_keypoints, vote_keypoints
from sspe.nn.pose_parts import clamp_through, ray_rotation, rotation_6d_to_matrix
from sspe.nn.sampling import gather_direction_vectors, sample_pixels

__all__ = ["PoseHead", "mlp", "INPUT_NORMS", "TRANSLATIONS", "ROTATIONS", "ROTATION_FRAMES", "ANCHORS", "anchor_frame",
           "normalise_inputs", "pair_intersections", "estimate_size_prior"]

INPUT_NORMS = ("centroid", "none")
TRANSLATIONS = ("size", "centre_logdepth", "direct", "keypoints")
ROTATIONS = ("6d", "quaternion")
ROTATION_FRAMES = ("allocentric", "camera")
ANCHORS = ("pixels", "keypoints")
_MIN_RADIUS = 1e-6  # normalised units; guards the empty (all-zero) input of an invalid sample


def mlp(widths: list[int], last_activation: bool = False) -> nn.Sequential:
    """Linear layers ``widths[0] -> ... -> widths[-1]`` with LeakyReLU(0.1) between them."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2 or last_activation:
            layers.append(nn.LeakyReLU(0.1))
    return nn.Sequential(*layers)


def normalise_inputs(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Step 0: pixel coordinates relative to the sample's centroid, in units of its RMS radius.

    Args:
        u: (B, n, m, 4) direction vectors [x, y, dx, dy].

    Returns:
        (u', c, s): u' (B, n, m, 4) with x' = (x - c) / s, y' likewise, dx, dy unchanged;
        c (B, 2) the centroid of the n*m pixels; s (B,) their RMS distance to c (>= 1e-6).
    """
    xy = u[..., :2]
    c = xy.mean(dim=(1, 2))  # (B, 2): c = 1/(nm) sum_ik p_ik
    s = (xy - c[:, None, None]).square().sum(-1).mean(dim=(1, 2)).sqrt().clamp_min(_MIN_RADIUS)  # (B,)
    xy_n = (xy - c[:, None, None]) / s[:, None, None, None]  # x' = (x - c) / s
    return torch.cat([xy_n, u[..., 2:]], dim=-1), c, s


def anchor_frame(u_n: torch.Tensor, c: torch.Tensor, s: torch.Tensor):
    """The keypoint anchor: the frame of the voted keypoints instead of the pixels' (``anchor``).

    Args:
        u_n: (B, n, m, 4) inputs in the pixels' frame (:func:`normalise_inputs`); c (B, 2), s (B,)
            that frame's centroid and RMS radius in normalised camera coordinates.

    Returns:
        (u_k, c_k, s_k, X_k): the inputs in the keypoints' frame, x'' = (x' - c') / s' with c', s'
        the centroid and RMS radius of the n voted keypoints X' (pixel frame); c_k = c + s c' and
        s_k = s s' in normalised camera coordinates; X_k (B, n, 2) the voted keypoints in the
        keypoints' frame.
    """
    X = vote_keypoints(u_n)  # (B, n, 2) voted keypoints, pixel frame
    c_v = X.mean(dim=1)  # (B, 2): their centroid
    s_v = (X - c_v[:, None]).square().sum(-1).mean(dim=1).sqrt().clamp_min(1e-3)  # (B,): their RMS radius
    xy = (u_n[..., :2] - c_v[:, None, None]) / s_v[:, None, None, None]  # x'' = (x' - c') / s'
    X_k = (X - c_v[:, None]) / s_v[:, None, None]
    return torch.cat([xy, u_n[..., 2:]], dim=-1), c + s[:, None] * c_v, s * s_v, X_k


def pair_intersections(pairs: torch.Tensor, limit: float = 4.0) -> torch.Tensor:
    """The intersection point of each pair's two lines and ``|sin|`` of their angle (``pair_features``).

    Line k passes through p_k with direction d_k. Solving p_k + a d_k = p_l + b d_l gives
    a = cross(p_l - p_k, d_l) / cross(d_k, d_l). Near-parallel pairs put X far away; each coordinate
    is clamped to [-limit, limit] (in the input's units: RMS radii under ``input_norm="centroid"``,
    where the keypoints lie within a few radii of the centroid).

    Args:
        pairs: (..., 8) [x_k, y_k, dx_k, dy_k, x_l, y_l, dx_l, dy_l].

    Returns:
        (..., 3): X_x, X_y and ``|sin| = |cross(d_k, d_l)| / (|d_k| |d_l|)`` (0 for a zero vector).
    """
    p_k, d_k, p_l, d_l = pairs[..., 0:2], pairs[..., 2:4], pairs[..., 4:6], pairs[..., 6:8]

    def cross(a, b):
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    den = cross(d_k, d_l)  # (...)
    safe = torch.where(den.abs() < 1e-6, torch.full_like(den, 1e-6), den.abs()) * torch.where(den < 0, -1.0, 1.0)
    a = cross(p_l - p_k, d_l) / safe
    X = (p_k + a[..., None] * d_k).clamp(-limit, limit)  # X = p_k + a d_k
    norms = torch.linalg.vector_norm(d_k, dim=-1) * torch.linalg.vector_norm(d_l, dim=-1)
    sin = den.abs() / norms.clamp_min(1e-12)
    return torch.cat([X, sin[..., None]], dim=-1)


class PoseHead(nn.Module):
    """SSPE pose estimator on direction vectors.

    Args:
        n_keypoints: n, groups of direction vectors (one per keypoint).
        m_vectors: m, vectors sampled per keypoint by :meth:`forward_dense` (even for pairs).
        pairwise: pairs [u_ik, u_il] (Eq. 1) instead of single vectors.
        aggregator: ``"max"`` or ``"mean"`` (Lambda, Eq. 4).
        local_widths: Phi_s widths after the 4, 8 or 11 inputs; D = local_widths[-1].
        global_widths: Phi_g hidden widths; input n*D (+ 3 with ``input_norm="centroid"``).
        translation: one of :data:`TRANSLATIONS` (see the module docstring).
        depth_ref_mm: z_ref of ``"centre_logdepth"`` and ``"direct"``, mm.
        input_norm: one of :data:`INPUT_NORMS`.
        rotation: one of :data:`ROTATIONS`. rotation_frame: one of :data:`ROTATION_FRAMES`.
        pair_features: feed the pair's line intersection and ``|sin|`` to Phi_s (pairs only).
        size_prior_mm: initial k of ``"size"`` (mm); :func:`estimate_size_prior` gives an object's.
        anchor: one of :data:`ANCHORS` (see the module docstring; ``"keypoints"`` needs
            ``input_norm="centroid"``). keypoint_inputs: the voted keypoints as Phi_g inputs.

    >>> head = PoseHead(n_keypoints=9, local_widths=(32, 32), global_widths=(64,))
    >>> out = head(torch.randn(2, 9, 200, 4))
    >>> tuple(out["features"].shape), tuple(out["translation"].shape)
    ((2, 9, 100, 32), (2, 3))
    """

    def __init__(
        self,
        n_keypoints: int = 9,
        m_vectors: int = 200,
        pairwise: bool = True,
        aggregator: str = "mean",
        local_widths: tuple = (128, 128, 128),
        global_widths: tuple = (512, 256),
        translation: str = "size",
        depth_ref_mm: float = 1000.0,
        input_norm: str = "centroid",
        rotation: str = "6d",
        rotation_frame: str = "allocentric",
        pair_features: bool = False,
        size_prior_mm: float = 50.0,
        anchor: str = "pixels",
        keypoint_inputs: bool = False,
        vote_vectors: int = 0,
    ) -> None:
        super().__init__()
        for name, value, choices in (("aggregator", aggregator, ("max", "mean")),
                                     ("translation", translation, TRANSLATIONS),
                                     ("input_norm", input_norm, INPUT_NORMS), ("rotation", rotation, ROTATIONS),
                                     ("rotation_frame", rotation_frame, ROTATION_FRAMES),
                                     ("anchor", anchor, ANCHORS)):
            if value not in choices:
                raise ValueError(f"expected {name} in {choices}, got {value!r}")
        if n_keypoints < 1 or m_vectors < 1 or (pairwise and m_vectors % 2):
            raise ValueError(f"expected n_keypoints >= 1 and m_vectors >= 1 (even for pairs), got {n_keypoints}, {m_vectors}")
        if not (depth_ref_mm > 0 and size_prior_mm > 0):
            raise ValueError(f"expected depth_ref_mm > 0 and size_prior_mm > 0, got {depth_ref_mm}, {size_prior_mm}")
        if pair_features and not pairwise:
            raise ValueError("pair_features needs pairwise=True (single vectors have no pair to intersect)")
        if (anchor == "keypoints" or keypoint_inputs or translation == "keypoints") and input_norm != "centroid":
            raise ValueError("anchor='keypoints', keypoint_inputs and translation='keypoints' need "
                             f"input_norm='centroid', got {input_norm!r}")
        votes = anchor == "keypoints" or keypoint_inputs or translation == "keypoints"
        if not (isinstance(vote_vectors, int) and (vote_vectors == 0 or (votes and vote_vectors >= m_vectors))):
            raise ValueError(f"expected vote_vectors 0, or >= m_vectors = {m_vectors} with a voting layer, "
                             f"got {vote_vectors!r}")
        self.n_keypoints, self.m_vectors, self.vote_vectors = n_keypoints, m_vectors, int(vote_vectors)
        self.sampled_vectors = self.vote_vectors or m_vectors  # M: the vectors per keypoint forward() reads
        self.anchor, self.keypoint_inputs = anchor, bool(keypoint_inputs)
        self.pairwise, self.aggregator, self.pair_features = pairwise, aggregator, pair_features
        self.translation, self.depth_ref_mm = translation, float(depth_ref_mm)
        self.input_norm, self.rotation, self.rotation_frame = input_norm, rotation, rotation_frame
        self.register_buffer("size_prior_mm", torch.tensor(float(size_prior_mm)))
        if translation == "keypoints":  # the object's 3D keypoints (mm), set from its model before training
            self.register_buffer("keypoints_mm", torch.zeros(n_keypoints, 3))
        in_dim = (8 + 3 * pair_features) if pairwise else 4
        self.feature_dim = int(local_widths[-1])
        self.rot_dim = 6 if rotation == "6d" else 4
        global_in = (n_keypoints * self.feature_dim + (3 if input_norm == "centroid" else 0)
                     + 2 * n_keypoints * self.keypoint_inputs)
        self.phi_s = mlp([in_dim, *local_widths])
        self.phi_g = mlp([global_in, *global_widths, self.rot_dim + 3 * (translation != "keypoints")])
        last = self.phi_g[-1]
        with torch.no_grad():  # start at the identity (relative) rotation and p = 0
            last.bias.zero_()
            if rotation == "6d":
                last.bias[0] = last.bias[4] = 1.0  # columns (1, 0, 0) and (0, 1, 0)
            else:
                last.bias[0] = 1.0  # q = (1, 0, 0, 0)
            if translation == "direct":
                last.bias[self.rot_dim + 2] = 1.0  # t = (0, 0, z_ref)

    @classmethod
    def from_config(cls, config) -> "PoseHead":
        """The head of a :class:`sspe.config.ModelConfig` (the one place a config becomes a head)."""
        if not config.pose_head:
            raise ValueError("model.pose_head is False: this config has no pose head")
        return cls(n_keypoints=config.n_keypoints, m_vectors=config.m_vectors, pairwise=config.pairwise,
                   aggregator=config.aggregator, local_widths=config.local_widths,
                   global_widths=config.global_widths, translation=config.translation,
                   depth_ref_mm=config.depth_ref_mm, input_norm=config.input_norm, rotation=config.rotation,
                   rotation_frame=config.rotation_frame, pair_features=config.pair_features,
                   size_prior_mm=config.size_prior_mm, anchor=config.anchor,
                   keypoint_inputs=config.keypoint_inputs, vote_vectors=config.vote_vectors)

    def forward(self, u: torch.Tensor) -> dict[str, torch.Tensor]:
        """Pose from sampled direction vectors.

        Args:
            u: (B, n, m, 4) direction vectors [x_n, y_n, dx, dy]; m even for pairs. With
                ``vote_vectors`` M, u holds M vectors per keypoint: the voting layer and the input
                frame read all of them, Phi_s the first ``m_vectors``.

        Returns:
            dict with ``features`` (B, n, h, D) local features (h = m/2 for pairs, m for single),
            ``quaternion`` (B, 4) unit (w, x, y, z), ``R`` (B, 3, 3), ``translation`` (B, 3) mm
            (the pose in float32 at least, also under mixed precision).
        """
        if u.dim() != 4 or u.shape[1] != self.n_keypoints or u.shape[3] != 4:
            raise ValueError(f"expected vectors of shape (B, {self.n_keypoints}, m, 4), got {tuple(u.shape)}")
        B, n, m, _ = u.shape
        if self.vote_vectors and m != self.vote_vectors:
            raise ValueError(f"expected {self.vote_vectors} vectors per keypoint (vote_vectors), got {m}")
        if self.pairwise and m % 2:
            raise ValueError(f"expected an even number of vectors m for pairs, got {m}")
        u_n, c, s = normalise_inputs(u)  # step 0
        if self.anchor == "keypoints" or self.keypoint_inputs or self.translation == "keypoints":
            u_k, c_k, s_k, X_k = anchor_frame(u_n, c, s)
            X_cam = c_k[:, None] + s_k[:, None, None] * X_k  # (B, n, 2) normalised camera coordinates
            if self.anchor == "keypoints":
                u_n, c, s = u_k, c_k, s_k
            else:  # the voted keypoints in the pixels' frame
                X_k = (X_k * (s_k / s)[:, None, None] + ((c_k - c) / s[:, None])[:, None])
        x = u_n if self.input_norm == "centroid" else u
        if self.vote_vectors:  # Phi_s reads the first m of the M vectors (a random subset: the draw's order)
            x, m = x[:, :, :self.m_vectors], self.m_vectors
        if self.pairwise:
            x = x.reshape(B, n, m // 2, 8)  # Eq. (1): [u_ik, u_il], k = 2h-1, l = 2h
            if self.pair_features:
                x = torch.cat([x, pair_intersections(x)], dim=-1)  # (B, n, h, 11)
        features = self.phi_s(x)  # (B, n, h, D)
        if self.aggregator == "max":  # Eq. (4)
            groups = features.amax(dim=2)  # (B, n, D)
        else:
            groups = features.mean(dim=2)  # (B, n, D)
        g = groups.reshape(B, n * self.feature_dim)
        if self.input_norm == "centroid":
            g = torch.cat([g, c.to(g.dtype), s.log()[:, None].to(g.dtype)], dim=1)  # (B, nD + 3)
        if self.keypoint_inputs:
            g = torch.cat([g, X_k.reshape(B, 2 * n).to(g.dtype)], dim=1)  # (B, nD + 3 + 2n)
        out = self.phi_g(g)  # Eq. (5): (B, rot_dim + 3)
        dtype = torch.promote_types(out.dtype, torch.float32)  # pose maths in >= fp32 (AMP)
        out, c, s = out.to(dtype), c.to(dtype), s.to(dtype)
        r, p = out[:, :self.rot_dim], out[:, self.rot_dim:]
        R = rotation_6d_to_matrix(r) if self.rotation == "6d" else quaternion_to_rotation_matrix(r)
        if self.translation == "keypoints":  # t from R and the voted keypoints; the ray through their centroid
            ray = torch.cat([X_cam.mean(1), torch.ones_like(X_cam[:, :1, 0])], dim=1).to(dtype)
            R = ray_rotation(ray) @ R if self.rotation_frame == "allocentric" else R
            t = translation_from_keypoints(R.detach(), X_cam.to(dtype), self._keypoints())
        else:
            t = self._translation(p, c, s)
            R = ray_rotation(t) @ R if self.rotation_frame == "allocentric" else R  # R = R_ray(t) R_allo
        if self.rotation == "quaternion" and self.rotation_frame == "camera":
            quaternion = r / torch.linalg.vector_norm(r, dim=-1, keepdim=True)
        else:
            quaternion = rotation_matrix_to_quaternion(R)
        return {"features": features, "quaternion": quaternion, "R": R, "translation": t}

    def _keypoints(self) -> torch.Tensor:
        if not bool(self.keypoints_mm.abs().sum() > 0):
            raise ValueError("translation='keypoints' needs the object's 3D keypoints: set head.keypoints_mm "
                             "((n, 3) mm, e.g. head.keypoints_mm.copy_(torch.as_tensor(obj.kpts_3d))) before use")
        return self.keypoints_mm

    def _translation(self, p: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """t (B, 3) mm from Phi_g's 3 translation outputs p (see the module docstring)."""
        if self.translation == "direct":
            return self.depth_ref_mm * p  # t = z_ref p
        if self.translation == "size":
            ab = c + s[:, None] * p[:, :2]  # (a, b) = c + s (p_0, p_1)
            z = self.size_prior_mm.to(p.dtype) / s[:, None] * torch.exp(clamp_through(p[:, 2:3], 10.0))  # z = k/s e^p2
        else:
            ab = p[:, :2]
            z = self.depth_ref_mm * torch.exp(clamp_through(p[:, 2:3], 10.0))  # z = z_ref e^p2
        return torch.cat([ab * z, z], dim=1)  # t = z [a, b, 1]

    def forward_dense(
        self,
        vectors: torch.Tensor,
        mask: torch.Tensor,
        K: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """Sample m pixels per keypoint from ``mask``, gather u_ik from ``vectors``, predict the pose.

        Args:
            vectors: (B, n, 2, H, W) vector fields (predicted or simulated).
            mask: (B, H, W) bool mask to sample from.
            K: (B, 3, 3) camera matrices of the image the fields belong to.
            generator: optional torch.Generator for the pixel draw.

        Returns:
            :meth:`forward`'s dict plus ``pixels`` (B, n, m) flat indices and ``valid`` (B,) bool
            (False for an empty mask: that sample's pose is meaningless and losses skip it).
        """
        if vectors.dim() != 5 or tuple(vectors.shape[1:3]) != (self.n_keypoints, 2):
            raise ValueError(f"expected vectors of shape (B, {self.n_keypoints}, 2, H, W), got {tuple(vectors.shape)}")
        B, _, _, H, W = vectors.shape
        if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != (B, H, W):
            shape = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise ValueError(f"expected mask of shape ({B}, {H}, {W}), got {shape}")
        pixels, valid = sample_pixels(mask, self.n_keypoints, self.sampled_vectors, generator)
        out = self.forward(gather_direction_vectors(vectors, pixels, K))
        out.update(pixels=pixels, valid=valid)
        return out


def estimate_size_prior(xy: list, depths_mm) -> float:
    """k of the ``"size"`` translation: the median over training instances of z * s.

    Args:
        xy: per instance, (P, 2) normalised camera coordinates of its visible mask pixels
            (instances with fewer than 2 pixels are skipped).
        depths_mm: (N,) the instances' depths t_z, mm.

    Returns:
        k in mm: z = k / s is then the depth of an object whose pixels have RMS radius s.
    """
    depths = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
    if len(xy) != len(depths) or len(xy) == 0:
        raise ValueError(f"expected as many pixel sets as depths (>= 1), got {len(xy)} and {len(depths)}")
    values = []
    for p, z in zip(xy, depths):
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"expected pixel sets of shape (P, 2), got {p.shape}")
        if len(p) < 2 or not z > 0:
            continue
        s = np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())  # RMS radius, as normalise_inputs
        if s > 0:
            values.append(z * s)
    if not values:
        raise ValueError("no instance with at least 2 pixels and a positive depth to estimate k from")
    return float(np.median(values))
