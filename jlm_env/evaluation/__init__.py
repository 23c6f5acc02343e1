"""The evaluation harness: trackers over clips (batched or streaming), kinematic and MuJoCo physical
metrics, resumable run folders, figures, videos and an offline HTML report.

Modules: :mod:`~jlm_env.evaluation.harness` (prediction, head alignment, scoring, :func:`evaluate_clips`),
:mod:`~jlm_env.evaluation.results` (run folder, metrics.json / per_clip.csv / summary.md),
:mod:`~jlm_env.evaluation.plots`, :mod:`~jlm_env.evaluation.render` and :mod:`~jlm_env.evaluation.video`
(figures, stick-figure frames, MP4/GIF), :mod:`~jlm_env.evaluation.report` (report.html) and
:mod:`~jlm_env.evaluation.cli` (``jlm-env evaluate | render | demo``; :func:`run_evaluation`).
"""
