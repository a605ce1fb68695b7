"""The geometry core: homographies and their robust estimation, the rotating-camera model, the
shared least-squares machinery and bundle adjustment, and the projections a panorama is laid out
on.  Written here in NumPy; nothing in it reads or draws an image."""
