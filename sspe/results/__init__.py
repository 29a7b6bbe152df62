"""Result files, the paper's published numbers, and the paper's tables (Section 3.3, Tables 1 and 2).

Result file schema ``"sspe-results/2"`` (JSON, one file per trained model x evaluation set, or per
study), validated by :func:`validate_results` on write and on load:

* ``schema``: ``"sspe-results/2"`` (files of version 1 load as version 2,
  :func:`sspe.results.schema.upgrade`); ``kind``: ``"evaluation"`` or ``"study"``.
* ``config``: dict, the full training/evaluation config (its ``preset`` key, when present, labels the
  scale in the tables); ``provenance``: dict from :func:`sspe.provenance.provenance` plus
  ``wall_time_s`` (number >= 0).
* evaluation files: ``variant`` (the trained model, e.g. ``"SSPE-ours"``), ``object`` (name),
  ``obj_id`` (int), ``dataset`` (``"synthetic-cpu"``, ``"lm"``, ``"lmo"``, ...), ``split`` (e.g.
  ``"test_lmo"``), ``seed`` (int) and ``methods``: ``{name: {"summary": ..., "per_image": [...]}}``.
  The learned pose head is keyed by the variant's name; ``"voting"`` (:data:`VOTING`) is RANSAC
  voting + PnP on the same network's vectors (``"PVNet"`` in version 1).

  - ``summary``: ``add_recall`` (%, ADD or ADD-S at 0.1 d as ``metric`` says), ``proj2d_recall``
    (% at 5 px, or None), ``metric`` (``"ADD"`` | ``"ADD-S"``), ``n_images``, ``n_invalid``,
    ``mean_rot_err_deg``, ``mean_trans_err_mm`` (over valid images, or None), ``time_per_image_s``
    (or None); optional ``diameter_mm``, ``diameter_source``, ``add_threshold``,
    ``proj2d_threshold_px``, and the BOP challenge's average recalls ``ar_mssd``, ``ar_mspd`` and
    their mean ``ar_mssd_mspd`` (%, :mod:`sspe.metrics.bop`); where the split has depth images also
    ``ar_vsd`` and ``ar_bop`` (the mean of the three). Recalls count invalid images as failures.
  - ``per_image``: one record per test instance: ``scene_id``, ``im_id``, ``gt_id`` (int),
    ``visib_fract``, ``add_error_mm`` (the ADD or ADD-S error used), ``proj2d_px``, ``rot_err_deg``,
    ``trans_err_mm`` (numbers, None where invalid: JSON has no inf or NaN) and ``valid`` (bool);
    optional ``depth_err_mm`` and ``lateral_err_mm``, the translation error along and across the
    true viewing ray (valid records of files written since they were recorded); optional
    ``mssd_mm``, ``mspd_px`` (BOP's errors), ``R_est`` (9 numbers, row-major), ``t_est_mm`` (3
    numbers) and ``score`` (the estimate, as the BOP results file writes it: :mod:`sspe.results.bop`);
    optional ``vsd`` (BOP's VSD errors, one per tau of :data:`sspe.metrics.bop.VSD_TAUS`).
    ``len(per_image) == n_images`` and ``n_invalid`` counts the records with ``valid`` false.

* study files: ``study`` (str) and ``payload`` (dict); ``variant``, ``object``, ``obj_id``,
  ``dataset``, ``split``, ``seed`` optional (checked when present). The feature-clustering study
  (``study == "feature_clustering"``) has ``payload["silhouette"] = {variant: silhouette score}``
  (SSPE-r local features vs SSPE-ours pairwise features, grouped by keypoint).

Readers get typed results (:class:`Evaluation`, :class:`StudyResult`; ``r.methods[name].summary.add_recall``)
with ``to_json`` / ``from_json`` round trips. The package: :mod:`sspe.results.schema` (this schema,
the typed results, reading and writing), :mod:`sspe.results.paper`
(the paper's numbers and claims, :data:`PAPER`, :data:`CLAIMS`), :mod:`sspe.results.bop` (the BOP
challenge's results file, :func:`write_bop_csv`), :mod:`sspe.results.tables` (:class:`Estimate`,
:class:`Table`, Tables 1 and 2) and :mod:`sspe.results.verdicts` (the claims table: evidence, budget,
verdicts, what the seeds resolve). Everything is importable from here.
"""

from sspe.results.bop import BOP_COLUMNS, bop_rows, write_bop_csv
from sspe.results.verdicts import (AT_THE_FLOOR, EVIDENCE, FLOOR_RECALL, POWER, budget, claims, combine_verdicts,
                                 detectable_effect, evidence_kind, seed_differences, seeds_needed, tally, verdict)
from sspe.results.paper import CLAIMS, PAPER, SYMMETRIC, Claim
from sspe.results.schema import (KINDS, SCHEMA, VOTING, Evaluation, ImageRecord, Method, Provenance, Result,
                                 StudyResult, Summary, as_results, from_json, load_results, load_results_dir, upgrade,
                                 validate_results, write_results)
from sspe.results.tables import (Estimate, Table, evaluation_window, is_occluded, preset_label, table1, table2)

__all__ = ["BOP_COLUMNS", "bop_rows", "write_bop_csv", "SCHEMA", "KINDS", "VOTING", "upgrade", "Evaluation", "StudyResult", "Result", "Method", "Summary",
           "ImageRecord", "Provenance", "from_json", "as_results", "PAPER", "SYMMETRIC", "Claim", "CLAIMS",
           "validate_results", "write_results", "load_results", "load_results_dir", "Estimate", "Table",
           "is_occluded", "evaluation_window", "preset_label", "seed_differences", "table1", "table2", "verdict",
           "combine_verdicts", "claims", "tally", "EVIDENCE", "evidence_kind", "budget", "detectable_effect",
           "seeds_needed", "POWER", "FLOOR_RECALL", "AT_THE_FLOOR"]
