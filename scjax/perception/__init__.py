"""The toolkit's own perception model and the builder of the AP lookup tables.

Synthetic highway BEV scenes (:mod:`.scenes`), a camera-like sensor model with ray-cast
occlusion and an optional localisation error (:mod:`.sensor`), a variable-rate
modulated-autoencoder codec (:mod:`.codec`), a small fusion CNN (:mod:`.fusion`), AP exactly
as OpenCOOD computes it, in its per-frame and its global convention (:mod:`.evaluate`), and
the table builder (``python -m scjax.perception.build_table``: command line and
orchestration, with the cells in :mod:`.cells`, the join validation in :mod:`.validation`,
the provenance in :mod:`.provenance` and the figures in :mod:`.table_figures`), plus the
OpenCOOD importer (:mod:`.opencood`). Training needs the ``perception`` extra (optax); the
sweeps only read the cached table through :mod:`scjax.ap_table`.
"""
