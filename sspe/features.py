"""How well local features cluster by keypoint: the paper's Figure 2, quantified (Section 3.3).

The paper shows t-SNE plots of the SSPE-r local features (Phi_s of single vectors) and the SSPE-ours
pairwise features (Phi_s of pairs, Eq. 1) for holepuncher, coloured by keypoint, and notes "much better
clustering" for the pairwise features. A 2D embedding is a picture, not a measurement (t-SNE distorts
distances and cluster sizes), so the claim is measured on the features themselves:

* :func:`silhouette_cosine`: the mean silhouette of the keypoint labels under the cosine distance
  ``1 - cos(f, g)`` (the triplet term of Eq. 2 works with cosine similarities, Eq. 3), in [-1, 1];
  1 means every feature is closer to all features of its keypoint than to any other keypoint's.
* :func:`cosine_separation`: the mean cosine between two features of the same keypoint minus the
  mean cosine between features of different keypoints; 0 for collapsed features (all parallel, or
  no structure by keypoint), up to 2 for perfectly separated ones.
* :func:`knn_purity`: the mean fraction of each feature's k nearest neighbours (cosine distance,
  itself excluded) that belong to the same keypoint, in [0, 1]; chance level is about 1 / n.

:func:`tsne_embedding` makes the picture (sklearn's t-SNE, cosine metric, PCA initialisation).
"""

from __future__ import annotations

import numpy as np

__all__ = ["silhouette_cosine", "cosine_separation", "knn_purity", "chance_purity", "keypoint_similarity",
           "tsne_embedding", "check_labels"]


def _check(features, labels=None) -> tuple[np.ndarray, np.ndarray | None]:
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] < 2 or f.shape[1] < 1:
        raise ValueError(f"expected features of shape (N, D) with N >= 2, got {f.shape}")
    if not np.isfinite(f).all():
        raise ValueError("expected finite features, got NaN or inf")
    norms = np.linalg.norm(f, axis=1)
    if (norms == 0).any():
        raise ValueError(f"expected non-zero features (cosine distance), got {int((norms == 0).sum())} "
                         "zero vectors")
    if labels is None:
        return f, None
    return f, check_labels(labels, f.shape[0])


def check_labels(labels, n: int | None = None) -> np.ndarray:
    """``labels`` as an integer array of shape (n,) (any N >= 2 when ``n`` is None); ValueError else."""
    y = np.asarray(labels)
    if y.ndim != 1 or len(y) < 2 or not np.issubdtype(y.dtype, np.integer) or (n is not None and len(y) != n):
        raise ValueError(f"expected integer labels of shape ({n if n is not None else 'N >= 2'},), got "
                         f"{y.shape} {y.dtype}")
    return y


def chance_purity(labels) -> float:
    """Expected k-NN purity of neighbours drawn at random: sum_c n_c (n_c - 1) / (N (N - 1)); ~1/n if balanced."""
    _, counts = np.unique(check_labels(labels), return_counts=True)
    N = counts.sum()
    return float((counts * (counts - 1)).sum() / (N * (N - 1)))


def keypoint_similarity(features, labels) -> np.ndarray:
    """(C, C) mean cosine similarity (Eq. 3) between features of label a and label b (a feature not with itself).

    Args:
        features: (N, D) non-zero features. labels: (N,) integer labels, C distinct, each at least twice.
    """
    f, y = _check(features, labels)
    _, idx, counts = np.unique(y, return_inverse=True, return_counts=True)
    if (counts < 2).any():
        raise ValueError(f"expected at least 2 features per label, got counts {counts.tolist()}")
    u = _unit(f)
    onehot = np.eye(len(counts))[idx]  # (N, C)
    sums = onehot.T @ (u @ u.T) @ onehot  # (C, C) sums of S over the label blocks
    sums[np.diag_indices_from(sums)] -= counts  # drop S_jj = 1
    pairs = np.outer(counts, counts) - np.diag(counts)
    return sums / pairs


def _unit(f: np.ndarray) -> np.ndarray:
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def silhouette_cosine(features, labels, chunk: int = 2048) -> float:
    """Mean silhouette coefficient of ``labels`` under the cosine distance.

    For feature j with label a: ``a_j`` = mean distance to the other features labelled a, ``b_j`` =
    the smallest mean distance to the features of another label, ``s_j = (b_j - a_j) / max(a_j, b_j)``
    (0 for a feature alone in its label, as sklearn). Returns the mean of s_j.

    Args:
        features: (N, D) non-zero features.
        labels: (N,) integer labels (keypoint indices), at least 2 distinct values.
        chunk: rows of the distance matrix computed at once (memory: chunk x N floats).

    Returns:
        The silhouette score in [-1, 1].
    """
    f, y = _check(features, labels)
    classes, y_idx = np.unique(y, return_inverse=True)
    if not 2 <= len(classes) <= len(y) - 1:
        raise ValueError(f"expected 2 to N - 1 distinct labels, got {len(classes)} for N = {len(y)}")
    u = _unit(f)
    onehot = np.zeros((len(y), len(classes)))
    onehot[np.arange(len(y)), y_idx] = 1.0
    counts = onehot.sum(axis=0)  # (C,)
    scores = np.empty(len(y))
    for start in range(0, len(y), chunk):
        stop = min(start + chunk, len(y))
        dist = np.clip(1.0 - u[start:stop] @ u.T, 0.0, 2.0)  # (c, N) cosine distances
        sums = dist @ onehot  # (c, C) total distance to each label
        own = y_idx[start:stop]
        rows = np.arange(stop - start)
        n_own = counts[own] - 1  # the feature itself is at distance ~0, excluded below
        a = (sums[rows, own] - dist[rows, np.arange(start, stop)]) / np.maximum(n_own, 1)
        mean_other = sums / counts  # (c, C)
        mean_other[rows, own] = np.inf
        b = mean_other.min(axis=1)
        s = (b - a) / np.maximum(np.maximum(a, b), 1e-300)
        scores[start:stop] = np.where(n_own > 0, s, 0.0)
    return float(scores.mean())


def cosine_separation(features, labels, groups=None) -> float:
    """Within-keypoint minus between-keypoint mean cosine similarity (the collapse measure).

    Means over unordered pairs of distinct features: W = mean cos(f_a, f_b) over pairs with the same
    label, B = mean over pairs with different labels; returns W - B. Computed from per-label sums of
    unit vectors, ||sum_a u_a||^2 = N + 2 sum_{a<b} cos(u_a, u_b), in O(N D).

    With ``groups`` (e.g. the image each feature comes from), W - B is computed within each group
    and averaged over the groups where it is defined: the separation that the triplet term of
    Eq. (2) asks for, whose positives and negatives come from the same image. Without, features of
    different images are compared too (what a picture of all the features shows).

    Args:
        features: (N, D) non-zero features. labels: (N,) integer labels, at least two labels and a
            label with two features (within at least one group, with ``groups``).
        groups: optional (N,) integer group of each feature.
    """
    f, y = _check(features, labels)
    if groups is not None:
        g = np.asarray(groups)
        if g.shape != y.shape or not np.issubdtype(g.dtype, np.integer):
            raise ValueError(f"expected integer groups of shape {y.shape}, got {g.shape} {g.dtype}")
        values = []
        for group in np.unique(g):
            yi = y[g == group]
            counts = np.unique(yi, return_counts=True)[1]
            if len(counts) >= 2 and counts.max() >= 2:
                values.append(cosine_separation(f[g == group], yi))
        if not values:
            raise ValueError("expected a group with >= 2 labels and a label with >= 2 features")
        return float(np.mean(values))
    u = _unit(f)
    labels_, inverse = np.unique(y, return_inverse=True)
    counts = np.bincount(inverse)
    if len(labels_) < 2 or counts.max() < 2:
        raise ValueError(f"expected >= 2 labels and a label with >= 2 features, got counts {counts.tolist()}")
    sums = np.zeros((len(labels_), u.shape[1]))
    np.add.at(sums, inverse, u)  # S_l = sum of the unit features of label l
    within_pairs = (counts * (counts - 1) / 2).sum()
    within = ((sums ** 2).sum(1) - counts).sum() / 2  # sum over same-label pairs of cos
    total_sum = sums.sum(0)
    all_pairs = len(u) * (len(u) - 1) / 2
    everything = (total_sum @ total_sum - len(u)) / 2  # sum over all pairs of cos
    between_pairs = all_pairs - within_pairs
    return float(within / within_pairs - (everything - within) / between_pairs)


def knn_purity(features, labels, k: int = 10, chunk: int = 2048) -> float:
    """Mean fraction of the k nearest neighbours (cosine distance) sharing the feature's label.

    Args:
        features: (N, D) non-zero features.
        labels: (N,) integer labels.
        k: neighbours per feature (itself excluded), 1 <= k <= N - 1.
        chunk: rows of the distance matrix computed at once.

    Returns:
        Purity in [0, 1]. Ties in distance are broken by the lower index.
    """
    f, y = _check(features, labels)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= len(y) - 1:
        raise ValueError(f"expected k an int in [1, {len(y) - 1}], got {k!r}")
    u = _unit(f)
    hits = 0
    for start in range(0, len(y), chunk):
        stop = min(start + chunk, len(y))
        dist = 1.0 - u[start:stop] @ u.T  # (c, N)
        dist[np.arange(stop - start), np.arange(start, stop)] = np.inf  # not its own neighbour
        order = np.argsort(dist, axis=1, kind="stable")[:, :k]  # (c, k)
        hits += int((y[order] == y[start:stop, None]).sum())
    return hits / (len(y) * k)


def tsne_embedding(features, seed: int = 0, perplexity: float = 30.0, max_iter: int = 1000) -> np.ndarray:
    """2D t-SNE embedding of features for plotting (cosine metric, PCA initialisation).

    Args:
        features: (N, D) non-zero features (float16 from the result files is fine).
        seed: random state of t-SNE.
        perplexity: t-SNE perplexity, lowered to (N - 1) / 3 for small N.
        max_iter: optimisation iterations (sklearn's minimum is 250).

    Returns:
        (N, 2) float32 coordinates.
    """
    from sklearn.manifold import TSNE

    f, _ = _check(features)
    if not perplexity > 0:
        raise ValueError(f"expected perplexity > 0, got {perplexity!r}")
    perp = min(float(perplexity), max((len(f) - 1) / 3.0, 1.0))
    tsne = TSNE(n_components=2, perplexity=perp, metric="cosine", init="pca", random_state=int(seed),
                max_iter=int(max_iter))
    return tsne.fit_transform(f.astype(np.float32)).astype(np.float32)
