"""Tests of sspe.viz.features: reading Study C's files, their numbers, tables, claims and figures."""

import matplotlib

matplotlib.use("Agg")

import json  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from sklearn.metrics import silhouette_score  # noqa: E402

from sspe.config import make_config  # noqa: E402
from sspe.experiments import study_c  # noqa: E402
from sspe.scale.studies import SCALES  # noqa: E402
from sspe.results import Estimate, Table, claims  # noqa: E402
from sspe.scale import TsneSettings  # noqa: E402
from sspe.viz import features as vf  # noqa: E402

N_KPT, PER_IMAGE, IMAGES = 4, 6, 2
SMALL = TsneSettings(per_keypoint=5, max_iter=250)


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def source(seed, spread):
    """A FeatureSource: N_KPT keypoints x IMAGES images x PER_IMAGE features around one direction each."""

    def make():
        rng = np.random.default_rng(seed)
        centres = np.eye(16)[:N_KPT] + 0.1
        labels = np.tile(np.repeat(np.arange(N_KPT), PER_IMAGE), IMAGES)
        features = centres[labels] + spread * rng.normal(size=(len(labels), 16))
        return features, labels, np.repeat(np.arange(IMAGES), N_KPT * PER_IMAGE)

    return make


def write(root, seeds=(0, 1, 2), dataset="synthetic-test-simulated", subdir=None, spreads=(1.0, 0.1)):
    """Study C files written by the study's own writer: SSPE-r (spread 1) clusters worse than SSPE-ours."""
    ctx = SimpleNamespace(study_dir=lambda study: root / study / "tiny", scale=SCALES["tiny"],
                          run_provenance=lambda: {"command": "test", "date": "2026-01-01",
                                                  "git": {"commit": "0123456789abcdef", "dirty": False}})
    configs = {v: make_config(v, "tiny").to_dict() for v in study_c.VARIANTS}
    for s in seeds:
        sources = {v: source(s + 10 * i, spread) for i, (v, spread) in enumerate(zip(study_c.VARIANTS, spreads))}
        study_c.clustering_study(ctx, "holepuncher", 12, np.arange(3 * IMAGES).reshape(IMAGES, 3), "test_lm", s,
                                 sources, dataset, configs, "test features", subdir=subdir)
    return root / "study_c" / "tiny"


@pytest.fixture
def folder(tmp_path):
    out = write(tmp_path)
    write(tmp_path, seeds=(0,), dataset="synthetic-test", subdir=study_c.END_TO_END, spreads=(0.1, 1.0))
    return out


@pytest.fixture
def studies(folder):
    return {"heads": vf.load_study(folder), "end to end": vf.load_study(folder, end_to_end=True)}


# --------------------------------------------------------------------------- settings and loading


def test_load_study(folder, studies):
    head, e2e = studies["heads"], studies["end to end"]
    assert head.seeds == (0, 1, 2) and e2e.seeds == (0,)
    assert head.dataset == "synthetic-test-simulated" and e2e.dataset == "synthetic-test"
    assert head.n_keypoints == N_KPT and e2e.folder == folder / study_c.END_TO_END
    f = head.features[1]["SSPE-ours"]
    per = SCALES["tiny"].feature_per_keypoint
    assert f["features"].shape == (N_KPT * per, 16) and np.bincount(f["labels"]).tolist() == [per] * N_KPT
    assert head.metric(1, "SSPE-ours", "silhouette") == head.results[1].payload["silhouette"]["SSPE-ours"]


def test_load_study_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="make results-c"):
        vf.load_study(tmp_path / "nothing")
    out = write(tmp_path, seeds=(0,))
    with pytest.raises(FileNotFoundError, match="make results-b"):
        vf.load_study(out, end_to_end=True)
    assert vf.load_study(out, end_to_end=True, missing_ok=True) is None
    (out / "features_holepuncher_SSPE-r_seed0.npz").unlink()
    with pytest.raises(FileNotFoundError, match="features_holepuncher_SSPE-r_seed0.npz"):
        vf.load_study(out)


def test_load_study_bad_files(tmp_path):
    out = write(tmp_path, seeds=(0,))
    write(tmp_path, seeds=(1,), dataset="another")
    with pytest.raises(ValueError, match="one dataset"):
        vf.load_study(out)
    path = out / "feature_clustering_holepuncher_seed1.json"
    payload = json.loads(path.read_text())
    payload["study"] = "something else"
    path.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match="feature_clustering study"):
        vf.load_study(out)


# --------------------------------------------------------------------------- numbers


def test_recompute_metrics_match_the_files_and_sklearn(studies):
    head = studies["heads"]
    again = vf.recompute_metrics(head)
    for s in head.seeds:
        for v in study_c.VARIANTS:
            for m in vf.METRICS:
                assert again[s][v][m] == pytest.approx(head.metric(s, v, m), abs=1e-9)
            f = head.features[s][v]
            assert again[s][v]["silhouette"] == pytest.approx(
                silhouette_score(f["features"].astype(np.float64), f["labels"], metric="cosine"), abs=1e-4)


def test_differences(studies):
    head = studies["heads"]
    d = vf.differences(head, "knn_purity")
    expect = [head.metric(s, "SSPE-ours", "knn_purity") - head.metric(s, "SSPE-r", "knn_purity") for s in head.seeds]
    np.testing.assert_allclose(d, expect)
    assert (vf.differences(head) > 0).all()  # the fixture's SSPE-ours features are tighter
    with pytest.raises(ValueError, match="expected metric"):
        vf.differences(head, "accuracy")


def test_metrics_table(studies):
    head = studies["heads"]
    table = vf.metrics_table(head)
    assert isinstance(table, Table) and len(table.rows) == len(head.seeds) * len(study_c.VARIANTS)
    row = table.row("SSPE-ours, seed 2")
    assert row["silhouette (file)"] == pytest.approx(row["silhouette (npz)"])
    assert row["k-NN purity (file)"] == head.metric(2, "SSPE-ours", "knn_purity")
    assert "<table" in table.to_html()


def test_summary_table(studies):
    table = vf.summary_table(studies)
    assert len(table.rows) == 2 * (len(study_c.VARIANTS) + 1)
    head = studies["heads"]
    first = table.rows[0]  # heads, SSPE-r
    est = first[table.columns.index("silhouette")]
    values = [head.metric(s, "SSPE-r", "silhouette") for s in head.seeds]
    assert isinstance(est, Estimate) and est.mean == pytest.approx(np.mean(values))
    assert est.std == pytest.approx(np.std(values, ddof=1))
    diff = table.rows[2][table.columns.index("k-NN purity")]
    assert diff.mean == pytest.approx(vf.differences(head, "knn_purity").mean())
    assert table.rows[-1][3].std is None  # one end-to-end seed: no spread
    with pytest.raises(ValueError, match="FeatureStudy"):
        vf.summary_table({"none": None})


def test_sources_table(studies):
    table = vf.sources_table(studies)
    assert table.columns == ["", "heads", "end to end"]
    assert table.row("seeds")["heads"] == "0, 1, 2" and table.row("dataset")["end to end"] == "synthetic-test"
    assert table.row("commit")["heads"] == "0123456789"


def test_claim_rows_and_verdict(folder, studies):
    table = claims(folder)
    rows = vf.claim_rows(table)
    assert len(rows.rows) == 2 and rows.columns[0] == "setting"
    assert not set(vf._DROPPED) & set(rows.columns) and "verdict" in rows.columns
    assert len(vf.claim_rows(table, "synthetic-test").rows) == 1
    assert vf.verdict_of(table, "synthetic-test-simulated") == "reproduced"  # 3 seeds, all positive
    assert vf.verdict_of(table, "synthetic-test") == "inconclusive"  # one seed: no interval
    assert vf.verdict_of(table, "lm") == "no data"
    # a study's whole setting selects its row, as the claims table names it
    for st in studies.values():
        (row,) = vf.claim_rows(table, st.setting).rows
        assert row[0] == st.setting and vf.verdict_of(table, st.setting) == vf.verdict_of(table, st.dataset)
    with pytest.raises(ValueError, match="sspe.results.claims"):
        vf.claim_rows(Table("x", ["a"], []))


def test_reading(studies):
    head, e2e = studies["heads"], studies["end to end"]
    text = vf.reading(head, "reproduced")
    assert "synthetic-test-simulated" in text and "3 seeds" in text and "positive in 3 of 3" in text
    assert "cluster by keypoint better" in text
    assert "One seed" in vf.reading(e2e, "inconclusive") and "positive in 0 of 1" in vf.reading(e2e, "inconclusive")
    assert "not reproduced here" in vf.reading(e2e, "not reproduced")
    assert "intervals include zero" in vf.reading(head, "inconclusive")
    assert "opposite directions" in vf.reading(head, "contradictory: the two metrics disagree")
    assert vf.reading(head, "weakly reproduced: one metric reproduced, the other inconclusive").count("One score decides")
    with pytest.raises(ValueError, match="expected a verdict"):
        vf.reading(head, "maybe")


# --------------------------------------------------------------------------- figures


def test_embed(studies):
    f = studies["heads"].features[0]["SSPE-ours"]
    coords, labels = vf.embed(f["features"], f["labels"], SMALL)
    assert coords.shape == (N_KPT * SMALL.per_keypoint, 2) and np.isfinite(coords).all()
    assert np.bincount(labels).tolist() == [SMALL.per_keypoint] * N_KPT
    again, _ = vf.embed(f["features"], f["labels"], SMALL)
    np.testing.assert_allclose(coords, again)  # seeded
    with pytest.raises(ValueError, match="TsneSettings"):
        vf.embed(f["features"], f["labels"], {"per_keypoint": 5})
    with pytest.raises(ValueError, match="labels"):
        vf.embed(f["features"], f["labels"][:-1], SMALL)


def test_plot_embedding():
    fig, ax = plt.subplots()
    coords, labels = np.random.default_rng(0).normal(size=(12, 2)), np.arange(12) % 3
    assert isinstance(vf.plot_embedding(ax, coords, labels, 4, "t"), Axes)
    assert len(ax.collections) == 4 and ax.get_title() == "t"
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        vf.plot_embedding(ax, np.zeros((12, 3)), labels)
    with pytest.raises(ValueError, match="labels in"):
        vf.plot_embedding(ax, coords, labels, n_keypoints=2)


def test_plot_tsne(studies):
    fig = vf.plot_tsne(studies, SMALL)
    assert isinstance(fig, Figure) and len(fig.axes) == 2 * len(study_c.VARIANTS)
    assert "silhouette" in fig.axes[0].get_title() and fig.axes[0].get_ylabel() == "heads"
    with pytest.raises(ValueError, match="expected seed"):
        vf.plot_tsne(studies, SMALL, seed=7)
    with pytest.raises(ValueError, match="FeatureStudy"):
        vf.plot_tsne({}, SMALL)


def test_plot_similarity(studies):
    fig = vf.plot_similarity({"heads": studies["heads"], "absent": None})
    assert isinstance(fig, Figure) and len(fig.axes) == 2 * len(study_c.VARIANTS)  # a panel and a colour bar each
    assert fig.axes[0].images[0].get_array().shape == (N_KPT, N_KPT)


def test_plot_metrics(studies):
    fig = vf.plot_metrics(studies)
    assert isinstance(fig, Figure) and len(fig.axes) == len(vf.METRICS)
    ax = fig.axes[0]
    seeds = len(studies["heads"].seeds) + len(studies["end to end"].seeds)
    assert len(ax.collections) == 2 * len(study_c.VARIANTS)  # one scatter per study and variant
    assert len(ax.lines) == seeds + 2 * len(study_c.VARIANTS) + 2  # seed lines, mean bars, chance lines
    with pytest.raises(ValueError, match="FeatureStudy"):
        vf.plot_metrics({"x": object()})


def test_collapse_table_reads_the_file_and_recomputes_from_the_npz(studies):
    from sspe.features import cosine_separation

    table = vf.collapse_table(studies)
    assert len(table.rows) == (3 + 1) * len(study_c.VARIANTS)
    for label, model, stored, again, stored_img, again_img in table.rows:
        st = studies[label]
        v, seed = model.split(", seed ")
        f = st.features[int(seed)][v]
        feats, labels = f["features"].astype(np.float64), f["labels"].astype(int)
        assert again == pytest.approx(cosine_separation(feats, labels), abs=1e-5)
        assert again_img == pytest.approx(cosine_separation(feats, labels, groups=f["images"].astype(int)), abs=1e-5)
        assert stored == pytest.approx(again, abs=1e-6)  # the file holds what its features give
        assert stored_img == pytest.approx(again_img, abs=1e-6)
    heads = {r[1]: r[3] for r in table.rows if r[0] == "heads"}
    assert heads["SSPE-ours, seed 0"] > heads["SSPE-r, seed 0"]  # spread 0.1 separates better than 1.0
