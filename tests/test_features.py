"""Tests of sspe.features against sklearn and plain loops."""

import math

import numpy as np
import pytest
from sklearn.metrics import silhouette_score

from sspe.features import (chance_purity, cosine_separation, keypoint_similarity, knn_purity, silhouette_cosine,
                           tsne_embedding)


def cosine_distance(a, b):
    return 1.0 - float(a @ b) / (math.sqrt(float(a @ a)) * math.sqrt(float(b @ b)))


def loop_silhouette(f, y):
    scores = []
    for j in range(len(f)):
        same = [cosine_distance(f[j], f[i]) for i in range(len(f)) if i != j and y[i] == y[j]]
        if not same:
            scores.append(0.0)
            continue
        a = sum(same) / len(same)
        b = min(np.mean([cosine_distance(f[j], f[i]) for i in range(len(f)) if y[i] == c])
                for c in set(y.tolist()) - {y[j]})
        scores.append((b - a) / max(a, b))
    return float(np.mean(scores))


def loop_purity(f, y, k):
    total = 0
    for j in range(len(f)):
        d = sorted((cosine_distance(f[j], f[i]), i) for i in range(len(f)) if i != j)
        total += sum(y[i] == y[j] for _, i in d[:k])
    return total / (len(f) * k)


@pytest.fixture
def clustered():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(4, 6))
    y = rng.integers(0, 4, size=70)
    f = centres[y] + 0.8 * rng.normal(size=(70, 6))
    return f, y


def test_silhouette_matches_sklearn_and_loop(clustered):
    f, y = clustered
    got = silhouette_cosine(f, y)
    assert got == pytest.approx(silhouette_score(f, y, metric="cosine"), abs=1e-10)
    assert got == pytest.approx(loop_silhouette(f, y), abs=1e-10)
    assert silhouette_cosine(f, y, chunk=7) == pytest.approx(got, abs=1e-12)


def test_silhouette_singleton_label_scores_zero():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(9, 3))
    y = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2])
    assert silhouette_cosine(f, y) == pytest.approx(loop_silhouette(f, y), abs=1e-10)
    assert silhouette_cosine(f, y) == pytest.approx(silhouette_score(f, y, metric="cosine"), abs=1e-10)


def test_knn_purity_matches_loop(clustered):
    f, y = clustered
    for k in (1, 5, 12):
        assert knn_purity(f, y, k=k) == pytest.approx(loop_purity(f, y, k), abs=1e-12)
    assert knn_purity(f, y, k=5, chunk=9) == knn_purity(f, y, k=5)


def test_perfect_clusters_score_one():
    directions = np.eye(5)[:3] + 0.1  # three distinct directions
    y = np.repeat(np.arange(3), 8)
    f = directions[y] * np.linspace(1, 3, len(y))[:, None]  # length does not matter for cosine
    assert silhouette_cosine(f, y) == pytest.approx(1.0, abs=1e-9)
    assert knn_purity(f, y, k=7) == 1.0


def test_random_labels_near_chance():
    rng = np.random.default_rng(2)
    f = rng.normal(size=(600, 16))
    y = rng.integers(0, 9, size=600)
    assert abs(silhouette_cosine(f, y)) < 0.05
    assert abs(knn_purity(f, y, k=10) - 1 / 9) < 0.03


def test_tsne_embedding_shape_and_determinism(clustered):
    f, _ = clustered
    a = tsne_embedding(f[:30].astype(np.float16), seed=3, max_iter=250)
    b = tsne_embedding(f[:30].astype(np.float16), seed=3, max_iter=250)
    assert a.shape == (30, 2) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert tsne_embedding(f[:5], seed=0, max_iter=250).shape == (5, 2)  # perplexity lowered


@pytest.mark.parametrize("features, labels, match", [
    (np.ones((5,)), np.zeros(5, int), r"shape \(N, D\)"),
    (np.ones((5, 2)), np.zeros(4, int), "integer labels of shape"),
    (np.ones((5, 2)), np.zeros(5), "integer labels"),
    (np.r_[np.ones((4, 2)), np.zeros((1, 2))], np.arange(5) % 2, "non-zero features"),
    (np.full((4, 2), np.nan), np.arange(4) % 2, "finite"),
    (np.random.default_rng(0).normal(size=(4, 2)), np.zeros(4, int), "distinct labels"),
])
def test_bad_inputs(features, labels, match):
    with pytest.raises(ValueError, match=match):
        silhouette_cosine(features, labels)


def test_bad_k_and_perplexity(clustered):
    f, y = clustered
    with pytest.raises(ValueError, match="expected k"):
        knn_purity(f, y, k=70)
    with pytest.raises(ValueError, match="expected k"):
        knn_purity(f, y, k=0)
    with pytest.raises(ValueError, match="perplexity"):
        tsne_embedding(f, perplexity=0)


def test_cosine_separation_matches_a_loop_over_pairs(clustered):
    f, y = clustered
    within, between = [], []
    for a in range(len(f)):
        for b in range(a + 1, len(f)):
            (within if y[a] == y[b] else between).append(1.0 - cosine_distance(f[a], f[b]))
    assert cosine_separation(f, y) == pytest.approx(np.mean(within) - np.mean(between), abs=1e-10)


def test_cosine_separation_per_group_matches_a_loop_over_pairs_of_each_group(clustered):
    f, y = clustered
    groups = np.arange(len(f)) % 3
    per_group = []
    for g in range(3):  # plain loop over the pairs of each group
        within, between = [], []
        idx = np.flatnonzero(groups == g)
        for i, a in enumerate(idx):
            for b in idx[i + 1:]:
                (within if y[a] == y[b] else between).append(1.0 - cosine_distance(f[a], f[b]))
        per_group.append(np.mean(within) - np.mean(between))
    assert cosine_separation(f, y, groups=groups) == pytest.approx(np.mean(per_group), abs=1e-10)


def test_cosine_separation_per_group_sees_what_pooling_hides():
    # each image separates its keypoints, but keypoint 0 of one image looks like keypoint 1 of the other
    f = np.array([[1.0, 0], [1.0, 0.01], [0, 1.0], [0.01, 1.0]] * 2)
    y = np.array([0, 0, 1, 1, 1, 1, 0, 0])
    images = np.repeat([0, 1], 4)
    assert cosine_separation(f, y, groups=images) > 0.9 and cosine_separation(f, y) < 0
    with pytest.raises(ValueError, match="integer groups"):
        cosine_separation(f, y, groups=np.zeros(3, int))
    with pytest.raises(ValueError, match="a group with"):
        cosine_separation(f, y, groups=np.arange(8))  # one feature per group


def test_cosine_separation_is_zero_for_collapsed_features_and_two_for_opposite_clusters():
    y = np.array([0, 0, 0, 1, 1, 1])
    collapsed = np.ones((6, 4)) + 1e-9 * np.arange(24).reshape(6, 4)
    assert abs(cosine_separation(collapsed, y)) < 1e-6
    opposite = np.array([[1.0, 0]] * 3 + [[-1.0, 0]] * 3)
    assert cosine_separation(opposite, y) == pytest.approx(2.0)
    with pytest.raises(ValueError, match=">= 2 labels"):
        cosine_separation(np.ones((3, 2)), np.array([0, 0, 0]))
    with pytest.raises(ValueError, match="labels of shape"):
        cosine_separation(np.ones((3, 2)), np.array([0, 1]))


def test_chance_purity_against_a_loop():
    labels = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    loop = np.mean([(np.sum(labels == y) - 1) / (len(labels) - 1) for y in labels])
    assert chance_purity(labels) == pytest.approx(loop)
    assert chance_purity(np.repeat(np.arange(9), 200)) == pytest.approx(1 / 9, abs=1e-3)
    with pytest.raises(ValueError, match="integer labels"):
        chance_purity(np.array([0.5, 1.0]))


def test_keypoint_similarity_against_a_loop():
    rng = np.random.default_rng(0)
    f, y = rng.normal(size=(15, 5)), np.array([2, 0, 1] * 5)
    u = f / np.linalg.norm(f, axis=1, keepdims=True)
    loop = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            loop[a, b] = np.mean([u[i] @ u[j] for i in np.flatnonzero(y == a) for j in np.flatnonzero(y == b)
                                  if i != j])
    np.testing.assert_allclose(keypoint_similarity(f, y), loop, atol=1e-12)
    with pytest.raises(ValueError, match="at least 2 features per label"):
        keypoint_similarity(f[:4], np.array([0, 0, 1, 2]))
    with pytest.raises(ValueError, match="non-zero"):
        keypoint_similarity(np.zeros((4, 2)), np.array([0, 0, 1, 1]))
    with pytest.raises(ValueError, match=r"shape \(15,\)"):
        keypoint_similarity(f, y[:10])


# --------------------------------------------------------------------------- tables and claims
