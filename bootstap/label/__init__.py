"""`bootstap label`: a labeled evaluation set from your own footage, in a local page.

`clips` cuts the clips from the input, `points` is one labeled point, `propose` tracks it from its
keyframes, `session` holds the edits and their sidecar, `export` writes the TAP-Vid set, `cvat` reads and
writes CVAT for video 1.1 tracks, `server` is the page's Flask app (files in `static/`).
"""
