"""Live tracking: a headset and two controllers stream in over a WebSocket, a body streams out
(docs/live.md). Torch-free: the tracker comes from the catalogue (:func:`jlm_env.trackers.make_tracker`).

Modules, one job each: :mod:`~jlm_env.live.conventions` (coordinate conventions of both directions),
:mod:`~jlm_env.live.protocol` (messages, parsed and checked), :mod:`~jlm_env.live.session` (one client's
stream: resampling by timestamp, hand loss, clock jumps), :mod:`~jlm_env.live.server` (``jlm-env serve``),
:mod:`~jlm_env.live.client` (``jlm-env stream``), :mod:`~jlm_env.live.cli` (the two commands) and
``viewer/`` (the live view page)."""
