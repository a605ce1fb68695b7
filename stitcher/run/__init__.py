"""The run: :mod:`.pipeline` (``stitch()``, ``compose()``, ``stitch_to_files()`` as one list of
stage calls), where its work runs — :mod:`.parallel` (the thread pool that reads, detects and
verifies pairs as soon as each can start) and :mod:`.cluster` (a Dask cluster's tasks) — and
:mod:`.ordering` (a canonical order, so that any input order gives the same panorama)."""
