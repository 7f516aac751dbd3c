"""Video files and image folders: opening and decoding (PyAV), damaged-stream recovery, image headers, and the video clip source."""
