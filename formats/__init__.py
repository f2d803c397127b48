"""The tool's files: one module per file format, each with its constants, its reader and its writer.

Every file is read through :mod:`.files` (regular files only, UTF-8, bounded sizes,
YAML limits) and written through its atomic writer. Readers return what the file
says, checked row by row; what the numbers mean (the stereo rig, the marker, a
pose track) is built by ``vision`` and ``robot`` from them.

This package imports numpy, scipy, PyYAML and OpenCV, and of this project only
``calib.errors`` (the error every package raises) and ``calib.transforms`` (the
pose-vector conversions and the rigid-transform check, numpy and scipy only).
"""
