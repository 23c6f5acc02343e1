"""Motion data: importers (BVH, ASF/AMC, AMASS), retargeting onto SMPL-22, resampling, floor and
contacts, converted datasets and the train/test protocols. Formats, protocols and data sources are each
registered once (:func:`~jlm_env.data.importers.register_importer`,
:func:`~jlm_env.data.protocols.register_protocol`, :func:`~jlm_env.data.protocols.register_source`).

Import from the modules themselves (``jlm_env.data.dataset.load_split``): the package imports nothing, so
that using one part does not load the others.
"""
