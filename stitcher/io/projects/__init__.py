"""Projects: other programs' project files read and written (Hugin's and PTGui's ``.pto``).
The top layer of :mod:`stitcher.io`: it may import every layer below."""
