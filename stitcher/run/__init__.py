"""The run: :mod:`.pipeline` (``stitch()``, ``compose()`` as one list of stage calls) and
:mod:`.files` (``stitch_to_files()``), where its work runs — :mod:`.parallel` (the thread pool that reads, detects and
verifies pairs as soon as each can start) and :mod:`.cluster` (a Dask cluster's tasks) — and
:mod:`.ordering` (a canonical order, so that any input order gives the same panorama)."""
