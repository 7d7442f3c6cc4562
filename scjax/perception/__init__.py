"""The toolkit's own perception model and the builder of the AP lookup tables.

Synthetic highway BEV scenes (:mod:`.scenes`), a camera-like sensor model with ray-cast
occlusion (:mod:`.sensor`), a variable-rate modulated-autoencoder codec (:mod:`.codec`), a
small fusion CNN (:mod:`.fusion`), OpenCOOD-convention AP (:mod:`.evaluate`), the table
builder (``python -m scjax.perception.build_table``) and the OpenCOOD importer
(:mod:`.opencood`). Training needs the ``perception`` extra (optax); the sweeps only read
the cached table through :mod:`scjax.ap_table`.
"""
