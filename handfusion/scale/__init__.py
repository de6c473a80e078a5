"""Scale-out: independent pieces of work (sessions, shards of training frames, recordings) run
in-process, on a local Dask cluster or on a running multi-node one, with the same results.

- :mod:`.runner`: :func:`~.runner.run_pieces`, the one way pieces are run, retried and reported.
- :mod:`.store`: dataset folders of pieces with a manifest (the format: :mod:`handfusion.io.datasets`),
  built by :func:`~.store.build_dataset`.
- :mod:`.sessions`, :mod:`.frames`, :mod:`.wearings`: simulated sessions, depth training frames and
  glove wearings as such datasets (the estimators read the last two back:
  ``sensors.depth.prepared_frames``, ``sensors.glove.prepared_wearings``); :mod:`.cli` their commands.

See ``docs/cluster.md``.
"""
