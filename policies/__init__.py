"""Trackers: sparse signals (headset + two controllers) -> 22-joint SMPL poses, the torch side.

Each tracker is one module ending in one registration (``REGISTRATION``), declared as an entry point of
group ``jlm_env.trackers`` in ``pyproject.toml``: ``tpose`` (:mod:`policies.tpose`), ``avatarposer``,
``agrol-mlp`` and ``jlm`` (``jlm:small``, ``jlm:paper``). Build one with
:func:`jlm_env.trackers.make_tracker`; :mod:`policies.registration` holds the learned-tracker registration
and weight files, :mod:`policies.train` the training loop. Importing this package imports no torch.
"""
