"""The evaluation harness: trackers over clips (batched or streaming), kinematic and MuJoCo physical
metrics, resumable run folders, figures, videos and an offline HTML report.

Modules: :mod:`~jlm_env.evaluation.harness` (prediction, head alignment, scoring, :func:`evaluate_clips`),
:mod:`~jlm_env.evaluation.results` (run folder, metrics.json / per_clip.csv / summary.md),
:mod:`~jlm_env.evaluation.parallel` (clips scored in worker processes or on a Ray cluster),
:mod:`~jlm_env.evaluation.plots` and :mod:`~jlm_env.evaluation.video` (figures; MP4/GIF of the humanoid
drawn by :class:`jlm_env.envs.render.BodyRenderer`), :mod:`~jlm_env.evaluation.report` (report.html) and
:mod:`~jlm_env.evaluation.cli` (``jlm-env evaluate | render | demo``; :func:`run_evaluation`).
"""
