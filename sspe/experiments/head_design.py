"""The head-design study: what each change of the pose head does, one change at a time.

The paper leaves open how Phi_g's outputs become a pose and in which coordinates the head reads its
inputs. Its literal reading - absolute normalised camera coordinates in, a quaternion in the camera
frame and a translation about a fixed reference depth out - learns little at a CPU budget
(``book/paper_vs_code.md``). The library's default head (:mod:`sspe.nn.pose_head`) differs in four
places (inputs, translation, rotation frame, 6D rotation) and its pose loss is in mm; this study
trains, in Study A's setting, the default head of SSPE-r, SSPE-lc and SSPE-ours beside heads that undo
one change each (and all of them: ``previous``), an option the default does not take (the pair's line
intersection as an input), for SSPE-ours the unit of the pose loss (which sets lambda_p L_p against
lambda_t L_t) and batch-hard triplet mining, and a narrower head (the cost of a head is mostly Phi_s on
n x m inputs).

Rows are ``<variant>/<change>``; each is compared with ``<variant>/default`` on the same object and
seed. Output: ``<out>/head_design/<scale>/<object>/<variant>_<change>_<split>_seed<s>.json``
(methods ``"<variant> [<change>]"``), by the machinery of :mod:`sspe.experiments.study_d`.
"""

from __future__ import annotations

from collections import defaultdict

from sspe.results import Estimate, Table
from sspe.experiments import study_d
from sspe.experiments.study_d import Option, OptionStudy

__all__ = ["STUDY", "CHANGES", "OPTIONS", "HEAD_DESIGN", "run", "table", "TRIPLET_STUDY", "TRIPLET_CHANGES",
           "TRIPLET_OPTIONS", "TRIPLET", "run_triplet", "triplet_table"]

STUDY = "head_design"

_PREVIOUS = {"model.input_norm": "none", "model.translation": "centre_logdepth", "model.rotation_frame": "camera",
             "model.rotation": "quaternion", "loss.pose_unit_mm": 1000.0}

#: change -> (description, overrides, variants it applies to).
CHANGES = {
    "default": ("the library's head (centroid / RMS-radius inputs, size-based translation, "
                "allocentric 6D rotation, pose loss in mm)", {}, ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "input_norm=none": ("raw normalised camera coordinates as inputs (the paper's [x, y, dx, dy])",
                        {"model.input_norm": "none"}, ("SSPE-r", "SSPE-lc")),
    "translation=centre_logdepth": ("translation: projected centre and log-depth about 1 m",
                                    {"model.translation": "centre_logdepth"}, ("SSPE-r", "SSPE-lc")),
    "rotation_frame=camera": ("rotation regressed in the camera frame", {"model.rotation_frame": "camera"},
                              ("SSPE-r", "SSPE-lc")),
    "rotation=quaternion": ("the paper's quaternion instead of the 6D rotation (Zhou et al. 2019)",
                            {"model.rotation": "quaternion"}, ("SSPE-r", "SSPE-lc")),
    "pair_features": ("pairs: + the lines' intersection and |sin| of their angle (beyond the paper)",
                      {"model.pair_features": True}, ("SSPE-lc",)),
    "narrow": ("Phi_s 64-64-64 and Phi_g 256-128 instead of SSPE's 128-128-128 and 512-256 (about 4x "
               "cheaper at m = 16)", {"model.local_widths": (64, 64, 64), "model.global_widths": (256, 128)},
               ("SSPE-r", "SSPE-lc")),
    "anchor=keypoints": ("inputs and translation anchored on the keypoints that a differentiable voting layer "
                         "finds from the vectors, instead of on the visible pixels (beyond the paper)",
                         {"model.anchor": "keypoints"}, ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "anchor=keypoints+keypoint_inputs": ("the keypoint anchor, and the voted keypoints also as Phi_g's inputs "
                                         "(beyond the paper)",
                                         {"model.anchor": "keypoints", "model.keypoint_inputs": True},
                                         ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "translation=keypoints": ("no translation output: t solved from the head's rotation and the keypoints a "
                              "differentiable voting layer finds from the vectors (beyond the paper)",
                              {"model.translation": "keypoints"}, ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "translation=keypoints+keypoint_inputs": ("t solved from the voted keypoints, and the voted keypoints also as "
                                              "Phi_g's inputs (beyond the paper)",
                                              {"model.translation": "keypoints", "model.keypoint_inputs": True},
                                              ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "translation=keypoints+keypoint_inputs+vote_vectors=64": (
        "t solved from keypoints voted from 64 vectors per keypoint (Phi_s still reads m), the voted keypoints "
        "also as Phi_g's inputs (beyond the paper)",
        {"model.translation": "keypoints", "model.keypoint_inputs": True, "model.vote_vectors": 64},
        ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "translation=keypoints+keypoint_inputs+pose_split": (
        "t solved from the voted keypoints, the voted keypoints as Phi_g's inputs, and the pose loss split so "
        "that R learns from its own error with the true t (beyond the paper)",
        {"model.translation": "keypoints", "model.keypoint_inputs": True, "loss.pose_split": True},
        ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "translation=keypoints+keypoint_inputs+pose_split+vote_vectors=64": (
        "t solved from keypoints voted from 64 vectors per keypoint (Phi_s still reads m), the voted keypoints as "
        "Phi_g's inputs, and the split pose loss (beyond the paper)",
        {"model.translation": "keypoints", "model.keypoint_inputs": True, "model.vote_vectors": 64,
         "loss.pose_split": True},
        ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "previous": ("every change undone: raw inputs, centre + log-depth, camera-frame quaternion, pose "
                 "loss in m (the head before them)", _PREVIOUS, ("SSPE-r", "SSPE-lc", "SSPE-ours")),
    "pose_unit=m": ("pose loss in m instead of mm (lambda_p L_p 1000x smaller against lambda_t L_t)",
                    {"loss.pose_unit_mm": 1000.0}, ("SSPE-ours",)),
    "pose_unit=cm": ("pose loss in cm instead of mm (lambda_p L_p 10x smaller against lambda_t L_t)",
                     {"loss.pose_unit_mm": 10.0}, ("SSPE-ours",)),
    "triplet=hardest": ("triplet: batch-hard instead of a random positive and negative", {"loss.mining": "hardest"},
                      ("SSPE-ours",)),
}

#: The rows: ``<variant>/<change>``.
OPTIONS: dict[str, Option] = {
    f"{variant}/{change}": Option(description, overrides, variant=variant,
                                  baseline=None if change == "default" else f"{variant}/default")
    for variant in ("SSPE-r", "SSPE-lc", "SSPE-ours")
    for change, (description, overrides, variants) in CHANGES.items() if variant in variants
}

HEAD_DESIGN = OptionStudy(STUDY, "Head design", OPTIONS, objects_field="design_objects",
                          seeds_field="design_seeds", what="one change of the pose head at a time",
                          baseline_word="default", labels=("change better", "default better"), head="pixels")


def run(ctx, workers: int = 1, *, objects=None, seeds=None, variants=None) -> list[str]:
    """Run the head-design study (resumable) and return the files written (``variants``: its rows)."""
    return study_d.run(ctx, workers, objects=objects, seeds=seeds, variants=variants, study=HEAD_DESIGN)


def table(results, split: str = "test_lm", metric: str = "add_recall"):
    """The study's summary table (:func:`sspe.experiments.study_d.study_d_table`)."""
    return study_d.study_d_table(results, split, metric, study=HEAD_DESIGN)


TRIPLET_STUDY = "triplet"

#: change -> (description, overrides) of SSPE-ours in the triplet study. The weights are the paper's
#: (lambda_p = 0.01, lambda_t = 0.1) unless the row changes them; the pose loss is in mm unless it
#: says m. Every file of ``test_lm`` records how the features cluster (``feature_clustering``).
TRIPLET_CHANGES = {
    "default": ("the library's SSPE-ours: random mining, lambda_t = 0.1, pose loss in mm", {}),
    "lambda_t=0": ("no triplet term (the pose loss alone shapes the pairwise features)", {"loss.lambda_t": 0.0}),
    "lambda_t=10": ("lambda_t = 10 (100x), random mining", {"loss.lambda_t": 10.0}),
    "pose_unit=m": ("pose loss in m and random mining (the authors' code's balance)", {"loss.pose_unit_mm": 1000.0}),
    "mining=hardest": ("batch-hard mining", {"loss.mining": "hardest"}),
    "lambda_t=1,hardest": ("lambda_t = 1 (10x), batch-hard", {"loss.lambda_t": 1.0, "loss.mining": "hardest"}),
    "lambda_t=10,hardest": ("lambda_t = 10 (100x), batch-hard", {"loss.lambda_t": 10.0, "loss.mining": "hardest"}),
    "pose_unit=m,hardest": ("pose loss in m, batch-hard", {"loss.pose_unit_mm": 1000.0, "loss.mining": "hardest"}),
}

TRIPLET_OPTIONS: dict[str, Option] = {
    f"SSPE-ours/{change}": Option(description, overrides, variant="SSPE-ours",
                                  baseline=None if change == "default" else "SSPE-ours/default")
    for change, (description, overrides) in TRIPLET_CHANGES.items()
}

#: What sets the collapse of SSPE-ours' pairwise features: the weight of the triplet term against the
#: pose loss (lambda_t, the pose loss's unit) and the mining, one change at a time.
TRIPLET = OptionStudy(TRIPLET_STUDY, "Triplet term", TRIPLET_OPTIONS, objects_field="design_objects",
                      seeds_field="design_seeds", what="SSPE-ours with one change of the triplet term's balance",
                      baseline_word="default", labels=("change better", "default better"), feature_split="test_lm",
                      head="pixels")


def run_triplet(ctx, workers: int = 1, *, objects=None, seeds=None, variants=None) -> list[str]:
    """Run the triplet study (resumable) and return the files written (``variants``: its rows)."""
    return study_d.run(ctx, workers, objects=objects, seeds=seeds, variants=variants, study=TRIPLET)


_TRIPLET_METRICS = {"cosine_separation": "separation, all images", "cosine_separation_per_image": "separation, per image"}


def triplet_table(results) -> Table:
    """The triplet study per row, mean ± sample std over seeds: ADD(-S) recall on both test splits,
    the collapse measure of the head's ``test_lm`` features over all images and within each image
    (:func:`sspe.features.cosine_separation`), and the final triplet term over its margin (1: at
    the margin, the hinge of every anchor active; the value of a collapsed head).

    Args:
        results: the study's evaluation files (:func:`sspe.results.load_results_dir`).
    """
    cells = defaultdict(lambda: defaultdict(list))  # option -> column -> values over seeds
    for r in results:
        option = r.experiment.get("option")
        if r.experiment.get("study") != TRIPLET_STUDY or option not in TRIPLET_OPTIONS:
            continue
        cells[option][r.split].append(r.methods[r.variant].summary.add_recall)
        clustering = r.experiment.get("feature_clustering")
        if clustering:
            for key in _TRIPLET_METRICS:
                if key in clustering:
                    cells[option][key].append(clustering[key])
            final = r.experiment["training"]["final_loss"].get("triplet")
            if final is not None:
                cells[option]["triplet"].append(final / r.config["loss"]["margin"])
    if not cells:
        raise ValueError("expected files of the triplet study (python -m sspe.experiments triplet)")

    def est(values, digits):
        return Estimate.of(values, digits=digits) if values else None

    rows = []
    for option in TRIPLET_OPTIONS:
        if option in cells:
            c = cells[option]
            seeds = max(len(v) for v in c.values())
            rows.append([option.partition("/")[2], TRIPLET_OPTIONS[option].description, seeds,
                         est(c["test_lm"], 1), est(c["test_lmo"], 1),
                         *(est(c[k], 3) for k in _TRIPLET_METRICS), est(c["triplet"], 2)])
    return Table("SSPE-ours: the triplet term's balance and the collapse of its features",
                 ["row", "what", "seeds", "ADD(-S) test_lm %", "ADD(-S) test_lmo %", *_TRIPLET_METRICS.values(),
                  "final L_t / alpha"], rows,
                 ["mean ± sample std over seeds; separation: mean cosine of two features of one keypoint minus "
                  "that of two keypoints' features, on the test_lm fields (0: collapsed); 'per image' compares "
                  "features of the same image only, as Eq. (2) does."])
