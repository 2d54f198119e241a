"""``tilegen batch``: capture a whole photo collection, resumably, on a local process pool or a Ray cluster.

Every capture of a batch goes through the one capture pipeline (:func:`tilegen_mi.capture.pipeline.run_capture`)
into its own folder ``DIR/NAME`` (one atomic swap); the batch adds the planning, the scheduling and the summary:

* :mod:`.plan`: the captures of a folder of photos or a manifest (:func:`~.plan.find_items`) and the
  fingerprint that makes a re-run skip what is done (:func:`~.plan.fingerprint`);
* :mod:`.worker`: one capture in a worker (each generator loaded once per worker);
* :mod:`.pool` (local processes) and :mod:`.ray_pool` (Ray actors): the same interface for :mod:`.run`;
* :mod:`.run`: dispatch, retries of a killed worker's capture, progress lines, Ctrl-C;
* :mod:`.summary`: ``DIR/summary.json``, ``DIR/index.html`` and ``DIR/contact.png``;
* :mod:`.cli`: the command. See ``docs/batch.md``.
"""
