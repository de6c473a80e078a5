"""Seeing the tracker: the Fig. 2 colour code (:mod:`.colours`) and the rerun viewer (:mod:`.rerun_viewer`).

``rerun-sdk`` is imported only by :mod:`.rerun_viewer` (the ``viewer`` extra).
"""
