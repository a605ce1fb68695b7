"""Sinks: where a rendered panorama goes, strip by strip — TIFF (:mod:`.strips`, with the sink
interface), Deep Zoom pyramids (:mod:`.pyramid`, their names and levels in :mod:`.tiling`), a photo
sphere's cube faces (:mod:`.cube`), the viewer pages (:mod:`.viewer_page`) — and a whole panorama
written by its suffix (:mod:`.output`).  Imports only the layers below (read, write)."""
