"""``anchorhoi-sim batch``: a whole dataset of clips through the pipeline, resumable and failure-isolated.

* :mod:`~anchorhoi_sim.batch.manifest`: the manifest (CSV or JSON, one clip per row) and the command lines
  of one clip (``compose -> contacts -> track -> check``, shared with the real-clip suite);
* :mod:`~anchorhoi_sim.batch.clip`: one clip in one process, staged beside its output and renamed into
  place when complete, so a finished clip is recognisable and a killed one leaves nothing half-written;
* :mod:`~anchorhoi_sim.batch.backends`: where the clips run: Ray tasks (optional extra ``batch``) or a
  local process pool;
* :mod:`~anchorhoi_sim.batch.summary`: the per-clip summary table (printed and ``summary.csv``).

Nothing here is imported by ``import anchorhoi_sim``; Ray is imported only when the Ray backend runs.
"""
