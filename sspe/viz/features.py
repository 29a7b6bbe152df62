"""The feature space of Figure 2, quantified (Section 3.3; features of Eq. 1, compared by Eq. 3).

Figure 2 shows t-SNE plots of SSPE-r's local features ``Phi_s(u_ik)`` and SSPE-ours' pairwise features
``Phi_s([u_ik, u_il])`` (Eq. 1) for holepuncher, coloured by keypoint. Study C (:mod:`sspe.experiments.study_c`)
stores such features and scores them in feature space (:mod:`sspe.features`). This module reads its files
(:func:`load_study`: Study A's heads, or Study B's end-to-end models under ``end_to_end/``), recomputes and
tabulates the scores, picks the claim "pairwise features cluster better" from :func:`sspe.results.claims`
and words it (:func:`reading`), and draws the t-SNE panels, the keypoint similarity matrices and the scores
per seed. The t-SNE sizes per scale are :attr:`sspe.scale.BookScale.tsne`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from threadpoolctl import threadpool_limits

from sspe.scale.studies import SCALES
from sspe.experiments.study_c import END_TO_END, VARIANTS, balanced_subsample, clustering_metrics, load_features
from sspe.features import chance_purity, check_labels, cosine_separation, keypoint_similarity, tsne_embedding
from sspe.results import Estimate, Table, load_results, preset_label
from sspe.scale import TsneSettings
from sspe.viz.constraints import keypoint_colours
from sspe.viz.style import WIDTH_IN, panels

__all__ = ["COMMANDS", "CLAIM", "METRICS", "FeatureStudy",
           "load_study", "recompute_metrics", "differences",
           "metrics_table", "summary_table", "collapse_table", "sources_table", "claim_rows", "verdict_of", "reading", "embed",
           "plot_embedding", "plot_tsne", "plot_similarity", "plot_metrics"]

#: The commands (run from the repository root) that write the head-only and end-to-end files.
COMMANDS = {"head": "make results-c", "end_to_end": "make results-b"}
#: The name of the clustering claim's rows in :func:`sspe.results.claims`.
CLAIM = "pairwise features cluster better"
#: The metrics of the result files: payload key -> name in tables and figures.
METRICS = {"silhouette": "silhouette", "knn_purity": "k-NN purity"}
_FEATURES = {"SSPE-r": r"local $\Phi_s(u_{ik})$", "SSPE-ours": r"pairwise $\Phi_s([u_{ik}, u_{il}])$"}
_VERDICTS = ("reproduced", "not reproduced", "inconclusive", "contradictory", "no data")
_DROPPED = ("claim", "comparison", "levels (%)", "evidence")  # claims columns that claim_rows leaves out


@dataclass(frozen=True)
class FeatureStudy:
    """The Study C files of one folder.

    Attributes:
        folder: where they were read. object: the object's name.
        results: {seed: the feature-clustering result (:class:`sspe.results.StudyResult`)}.
        features: {seed: {variant: :func:`sspe.experiments.study_c.load_features` dict}}.
    """

    folder: Path
    object: str
    results: dict
    features: dict

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted(self.results))

    @property
    def dataset(self) -> str:
        return self.results[self.seeds[0]].dataset

    @property
    def setting(self) -> str:
        """``dataset/split/preset``, as the claims table names the setting of its clustering rows."""
        r = self.results[self.seeds[0]]
        return "/".join((r.dataset, r.split or "?", preset_label(r)))

    @property
    def n_keypoints(self) -> int:
        return 1 + max(int(f["labels"].max()) for per in self.features.values() for f in per.values())

    def metric(self, seed: int, variant: str, metric: str) -> float:
        """The value of ``metric`` (a key of :data:`METRICS`) stored in the results file."""
        return float(self.results[seed].payload[metric][variant])


def load_study(folder: str | os.PathLike, obj: str = SCALES["cpu"].feature_object, end_to_end: bool = False,
               missing_ok: bool = False) -> FeatureStudy | None:
    """Read the feature-clustering files of ``obj`` in ``folder`` (``study_c/<scale>``) or its ``end_to_end/``.

    Args:
        folder: the study's folder, e.g. ``Path("results") / "study_c" / "cpu"`` from ``book/``.
        obj: the object of the files. end_to_end: read Study B's sub-folder instead of Study A's files.
        missing_ok: return None when there are no clustering files (instead of raising).

    Raises:
        FileNotFoundError: no clustering file (the message names the command that writes them), or a
            features file named by one is missing.
        ValueError: a file of another study, another object, mixed datasets, or inconsistent arrays.
    """
    where = Path(folder) / END_TO_END if end_to_end else Path(folder)
    command = COMMANDS["end_to_end" if end_to_end else "head"]
    paths = sorted(where.glob(f"feature_clustering_{obj}_seed*.json")) if where.is_dir() else []
    if not paths:
        if missing_ok:
            return None
        raise FileNotFoundError(f"no feature-clustering results feature_clustering_{obj}_seed*.json in {where}; "
                                f"write them with `{command}` (from the repository root)")
    results, features = {}, {}
    for path in paths:
        r = load_results(path)
        if r.kind != "study" or r.study != "feature_clustering" or r.object != obj:
            raise ValueError(f"{path}: expected a feature_clustering study of {obj!r}, got "
                             f"{r.kind} {getattr(r, 'study', None)!r} of {r.object!r}")
        files = r.payload.get("features_files", {})
        if not set(VARIANTS) <= set(files) or not set(VARIANTS) <= set(r.payload.get("silhouette", {})):
            raise ValueError(f"{path}: expected results and features files of {VARIANTS}, got {sorted(files)}")
        seed, per = int(r.seed), {}
        for v in VARIANTS:
            p = where / files[v]
            if not p.is_file():
                raise FileNotFoundError(f"features file {p} named by {path} does not exist; rewrite with `{command}`")
            f = load_features(p)
            n = len(f["features"])
            if f["variant"] != v or f["object"] != obj or f["labels"].shape != (n,) or f["features"].ndim != 2:
                raise ValueError(f"{p}: expected (N, D) features of {v} {obj} with (N,) labels, got "
                                 f"{f['variant']} {f['object']} {f['features'].shape} {f['labels'].shape}")
            per[v] = f
        results[seed], features[seed] = r, per
    datasets = sorted({r.dataset for r in results.values()})
    if len(datasets) != 1:
        raise ValueError(f"{where}: expected files of one dataset, got {datasets}")
    return FeatureStudy(where, obj, results, features)


# --------------------------------------------------------------------------- numbers


def recompute_metrics(study: FeatureStudy) -> dict:
    """{seed: {variant: {"silhouette", "knn_purity"}}} recomputed from the npz features (k of the file)."""
    return {s: {v: clustering_metrics(f["features"], f["labels"].astype(np.int64), study.results[s].payload["k"])
                for v, f in study.features[s].items()} for s in study.seeds}


def differences(study: FeatureStudy, metric: str = "silhouette") -> np.ndarray:
    """(S,) paired differences SSPE-ours − SSPE-r of ``metric`` over the seeds (file values)."""
    if metric not in METRICS:
        raise ValueError(f"expected metric in {list(METRICS)}, got {metric!r}")
    return np.array([study.metric(s, "SSPE-ours", metric) - study.metric(s, "SSPE-r", metric) for s in study.seeds])


# --------------------------------------------------------------------------- tables and claims


def metrics_table(study: FeatureStudy) -> Table:
    """Per seed and variant: the metrics stored in the results file beside those recomputed from the npz."""
    again = recompute_metrics(study)
    rows = [[f"{v}, seed {s}"] + [x for m in METRICS for x in (study.metric(s, v, m), again[s][v][m])]
            for s in study.seeds for v in VARIANTS]
    cols = ["model"] + [f"{name} ({src})" for name in METRICS.values() for src in ("file", "npz")]
    return Table(f"Feature clustering of {study.object} on {study.dataset}", cols, rows, digits=3)


def summary_table(studies: Mapping[str, FeatureStudy]) -> Table:
    """Mean ± sample std over seeds of each metric per variant, and of the paired difference SSPE-ours − SSPE-r."""
    rows = []
    for label, st in _studies(studies).items():
        for v in VARIANTS:
            rows.append([label, v, len(st.seeds)] + [Estimate.of([st.metric(s, v, m) for s in st.seeds], digits=3)
                                                     for m in METRICS])
        rows.append([label, "SSPE-ours − SSPE-r", len(st.seeds)]
                    + [Estimate.of(differences(st, m), digits=3) for m in METRICS])
    return Table("Clustering by keypoint, over seeds", ["features of", "model", "seeds", *METRICS.values()], rows,
                 ["mean ± sample std over seeds (the value alone for one seed); file values"])


def collapse_table(studies: Mapping[str, FeatureStudy]) -> Table:
    """The collapse measure per model: within- minus between-keypoint mean cosine
    (:func:`sspe.features.cosine_separation`) over the features of all images and within each image
    (averaged), as stored in the file ('–' in files written before it was recorded) and recomputed
    from the npz features. 0 means collapsed (or no structure)."""
    rows = []
    for label, st in _studies(studies).items():
        for s in st.seeds:
            for v in VARIANTS:
                f = st.features[s][v]
                payload = st.results[s].payload
                feats, labels = np.asarray(f["features"], np.float32), f["labels"].astype(np.int64)
                row = [label, f"{v}, seed {s}"]
                for key, groups in (("cosine_separation", None),
                                    ("cosine_separation_per_image", f["images"].astype(np.int64))):
                    row += [payload.get(key, {}).get(v), cosine_separation(feats, labels, groups=groups)]
                rows.append(row)
    return Table("Collapse: within- minus between-keypoint mean cosine of the features",
                 ["features of", "model", "all images: file", "npz", "per image: file", "npz"], rows,
                 ["0: the features of different keypoints are as similar as those of one keypoint "
                  "(collapsed, or no structure by keypoint); larger is better separated. 'per image' "
                  "compares features of the same image only, as the triplet term of Eq. (2) does."], digits=3)


def sources_table(studies: Mapping[str, FeatureStudy]) -> Table:
    """Where each study's features come from: data, scale, seeds, training, sizes and the code's commit."""
    studies = _studies(studies)
    fields = {}
    for label, st in studies.items():
        r = st.results[st.seeds[0]]
        model = r.config["models"]["SSPE-ours"]
        git = r.provenance.git or {}
        fields[label] = {
            "dataset": st.dataset, "object, split": f"{st.object}, {r.split}",
            "scale (preset)": f"{r.experiment.get('scale', '?')} ({r.config.get('preset', '?')})",
            "seeds": ", ".join(map(str, st.seeds)), "training steps": model["train"]["max_steps"],
            "m (vectors per keypoint)": model["model"]["m_vectors"], "triplet mining": model["loss"]["mining"],
            "features per model": ", ".join(f"{v} {n}" for v, n in r.payload["n_features"].items()),
            "k (k-NN purity)": r.payload["k"],
            "commit": f"{str(git.get('commit', '?'))[:10]}{' (dirty)' if git.get('dirty') else ''}",
        }
    keys = list(next(iter(fields.values())))
    rows = [[k] + [fields[label][k] for label in studies] for k in keys]
    return Table("The features' provenance", ["", *studies], rows)


def claim_rows(claims: Table, dataset: str | None = None) -> Table:
    """The rows of :data:`CLAIM` of a :func:`sspe.results.claims` table (of ``dataset`` only, if given:
    a dataset label or a whole setting, :attr:`FeatureStudy.setting`), without the columns that are
    the same for all of them or concern recalls (:data:`_DROPPED`)."""
    if not isinstance(claims, Table) or not {"claim", "setting", "verdict"} <= set(claims.columns):
        raise ValueError(f"expected the Table of sspe.results.claims, got {type(claims).__name__}")
    keep = [i for i, c in enumerate(claims.columns) if c not in _DROPPED]
    c, s = claims.columns.index("claim"), claims.columns.index("setting")
    rows = [[r[i] for i in keep] for r in claims.rows
            if r[c] == CLAIM and (dataset is None or dataset in (r[s], r[s].split("/")[0]))]
    note = ("our effect: mean over seeds of the silhouette and the k-NN purity differences SSPE-ours − "
            "SSPE-r, ± sample std, [95 % t-interval]; each is 'reproduced' with its interval above 0, and the "
            "verdict combines the two (sspe.results.combine_verdicts)")
    return Table(f"Claim: {CLAIM}", [claims.columns[i] for i in keep], rows, [note], show_ci=True)


def verdict_of(claims: Table, dataset: str) -> str:
    """The verdict of :data:`CLAIM` on ``dataset`` (a dataset label or a setting) in a claims table
    (``"no data"`` if it has no row)."""
    table = claim_rows(claims, dataset)
    return table.rows[0][table.columns.index("verdict")] if table.rows else "no data"


def reading(study: FeatureStudy, verdict: str) -> str:
    """A sentence that states what the study's numbers and the claim's ``verdict`` say (the verdict of
    :func:`sspe.results.claims`: the silhouette's and the purity's combined by
    :func:`sspe.results.combine_verdicts`)."""
    base = verdict.removeprefix("weakly ").split(":")[0].removesuffix(" (one metric)")
    if base not in _VERDICTS:
        raise ValueError(f"expected a verdict of {_VERDICTS} (or their combination), got {verdict!r}")
    n = len(study.seeds)
    parts = []
    for m, name in METRICS.items():
        d = differences(study, m)
        parts.append(f"{name} SSPE-ours − SSPE-r {Estimate.of(d, digits=3).format(ci=False)} "
                     f"(positive in {int((d > 0).sum())} of {n} seed{'s' if n > 1 else ''})")
    text = (f"{study.dataset}, {study.object}, {n} seed{'s' if n > 1 else ''}: " + "; ".join(parts)
            + f". Verdict, silhouette and purity combined: {verdict}. ")
    if verdict.startswith("weakly"):
        text += "One score decides and the other is inconclusive: "
    return text + {
        "reproduced": "Here the pairwise features cluster by keypoint better than the local ones, as the "
                      "paper reads its Figure 2.",
        "not reproduced": "The local features of SSPE-r cluster by keypoint better than the pairwise ones: the "
                          "paper's reading of its Figure 2 is not reproduced here.",
        "inconclusive": ("One seed gives no interval: the sign of the difference is one draw, not a finding."
                         if n < 2 else "The 95 % intervals include zero: the seeds do not agree on a difference, "
                         "so the paper's reading is neither reproduced nor contradicted here."),
        "contradictory": "The two scores point in opposite directions: by one the pairwise features cluster "
                         "better, by the other worse, so the paper's reading of its Figure 2 is not established "
                         "here in either direction.",
        "no data": "The claims table has no row for these files.",
    }[base]


# --------------------------------------------------------------------------- figures


def _studies(studies: Mapping[str, FeatureStudy]) -> dict:
    out = {k: v for k, v in dict(studies).items() if v is not None}
    if not out or not all(isinstance(v, FeatureStudy) for v in out.values()):
        raise ValueError(f"expected a mapping label -> FeatureStudy with at least one study, got {studies!r}")
    return out


def _seed(study: FeatureStudy, seed: int | None) -> int:
    if seed is not None and seed not in study.features:
        raise ValueError(f"expected seed in {study.seeds}, got {seed!r}")
    return study.seeds[0] if seed is None else seed


def embed(features, labels, settings: TsneSettings) -> tuple[np.ndarray, np.ndarray]:
    """t-SNE of a balanced subsample of ``settings.per_keypoint`` features per label.

    Returns:
        ((N', 2) float32 coordinates, (N',) their labels).
    """
    if not isinstance(settings, TsneSettings):
        raise ValueError(f"expected TsneSettings, got {type(settings).__name__}")
    f = np.asarray(features)
    y = check_labels(labels, len(f))
    keep = (np.arange(len(y)) if settings.per_keypoint is None  # all of them
            else balanced_subsample(y, settings.per_keypoint, np.random.default_rng(settings.seed)))
    with threadpool_limits(settings.threads):
        coords = tsne_embedding(f[keep], seed=settings.seed, perplexity=settings.perplexity,
                                max_iter=settings.max_iter)
    return coords, y[keep]


def plot_embedding(ax: Axes, coords, labels, n_keypoints: int | None = None, title: str | None = None) -> Axes:
    """Scatter (N, 2) ``coords`` coloured by keypoint label (the palette of the other chapters)."""
    xy = np.asarray(coords, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"expected coords of shape (N, 2), got {xy.shape}")
    y = check_labels(labels, len(xy))
    n = int(y.max()) + 1 if n_keypoints is None else int(n_keypoints)
    if y.min() < 0 or y.max() >= n:
        raise ValueError(f"expected labels in [0, {n}), got [{y.min()}, {y.max()}]")
    for i, colour in enumerate(keypoint_colours(n)):
        ax.scatter(*xy[y == i].T, s=7, color=colour, alpha=0.75, linewidths=0, label=f"keypoint {i}")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_aspect("equal", "datalim")
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def _grid(studies: dict, height: float = 3.9) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(len(studies), len(VARIANTS), figsize=(WIDTH_IN, height * len(studies)), squeeze=False)
    for ax, label in zip(axes[:, 0], studies):
        ax.set_ylabel(label, fontsize=10)
    return fig, axes


def plot_tsne(studies: Mapping[str, FeatureStudy], settings: TsneSettings, seed: int | None = None) -> Figure:
    """t-SNE panels, a row per study and a column per variant; ``seed`` None: each study's first seed."""
    studies = _studies(studies)
    n = max(st.n_keypoints for st in studies.values())
    fig, axes = _grid(studies)
    for row, st in zip(axes, studies.values()):
        s = _seed(st, seed)
        for ax, v in zip(row, VARIANTS):
            coords, y = embed(st.features[s][v]["features"], st.features[s][v]["labels"], settings)
            title = (f"{v}: {_FEATURES[v]}, seed {s}\nsilhouette {st.metric(s, v, 'silhouette'):.3f}, "
                     f"k-NN purity {st.metric(s, v, 'knn_purity'):.3f}")
            plot_embedding(ax, coords, y, n, title)
    handles = [Line2D([], [], ls="", marker="o", color=c, label=str(i)) for i, c in enumerate(keypoint_colours(n))]
    fig.legend(handles=handles, loc="lower center", ncol=n, title="keypoint", fontsize=9)
    fig.tight_layout(rect=(0, 0.1 / len(studies), 1, 1))
    return fig


def plot_similarity(studies: Mapping[str, FeatureStudy], seed: int | None = None) -> Figure:
    """Mean cosine similarity between keypoints' features (:func:`keypoint_similarity`), laid out as plot_tsne."""
    studies = _studies(studies)
    fig, axes = _grid(studies, height=3.6)
    for row, st in zip(axes, studies.values()):
        s = _seed(st, seed)
        for ax, v in zip(row, VARIANTS):
            sim = keypoint_similarity(st.features[s][v]["features"], st.features[s][v]["labels"].astype(np.int64))
            off = sim[~np.eye(len(sim), dtype=bool)]
            image = ax.imshow(sim, cmap="viridis")
            fig.colorbar(image, ax=ax, shrink=0.8, label="mean cosine similarity")
            ax.set_title(f"{v}: {_FEATURES[v]}, seed {s}\nwithin − between keypoints "
                         f"{np.diag(sim).mean() - off.mean():.3f}", fontsize=10)
            ax.set_xticks(range(len(sim)))
            ax.set_yticks(range(len(sim)))
            ax.set_xlabel("keypoint")
    fig.tight_layout()
    return fig


def plot_metrics(studies: Mapping[str, FeatureStudy]) -> Figure:
    """Silhouette and k-NN purity per seed (dots; a line joins a seed's two models) with chance levels."""
    studies = _studies(studies)
    fig, axes = panels(len(METRICS), cols=1, height=3.3)
    labels = list(studies)
    ticks = [3 * j + i for j in range(len(studies)) for i in range(len(VARIANTS))]
    for j, st in enumerate(studies.values()):
        xs = ticks[len(VARIANTS) * j:len(VARIANTS) * (j + 1)]
        for ax, m in zip(axes, METRICS):
            values = np.array([[st.metric(s, v, m) for v in VARIANTS] for s in st.seeds])  # (S, V)
            for seed_values in values:
                ax.plot(xs, seed_values, color="0.6", lw=1, zorder=1)
            for i, v in enumerate(VARIANTS):
                ax.scatter([xs[i]] * len(values), values[:, i], color=f"C{i}", zorder=2, s=30)
                ax.plot([xs[i] - 0.3, xs[i] + 0.3], [values[:, i].mean()] * 2, color=f"C{i}", lw=2.5)
            chance = 0.0 if m == "silhouette" else chance_purity(st.features[st.seeds[0]][VARIANTS[0]]["labels"])
            ax.plot([xs[0] - 0.5, xs[-1] + 0.5], [chance] * 2, color="k", ls=":", lw=1)
            ax.text(np.mean(xs), -0.13, labels[j], transform=ax.get_xaxis_transform(), ha="center", va="top")
    for ax, name in zip(axes, METRICS.values()):
        ax.set_xticks(ticks, list(VARIANTS) * len(studies))
        ax.set_xlim(ticks[0] - 0.8, ticks[-1] + 0.8)
        ax.set_title(f"{name} (dots: seeds, bars: mean, dotted: no structure)", fontsize=10)
        ax.tick_params(axis="x", labelsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig
