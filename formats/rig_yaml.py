"""``rig.yaml``: the stereo calibration, as OpenCV FileStorage YAML, with its reader and writer.

``rig.yaml`` is OpenCV FileStorage YAML as written after ``cv2.stereoCalibrate``
(see ``session-format.md``): ``image_width``, ``image_height``, ``K1``, ``D1``,
``K2``, ``D2``, ``R``, ``T`` (``M1``/``M2`` are accepted for ``K1``/``K2``), and
for rectified sessions ``R1``, ``P1``, ``P2``. Both the ``%YAML 1.2`` header of
OpenCV 5 and the ``%YAML:1.0`` header of OpenCV 4 are read, since both go
through ``cv2.FileStorage``. A matrix may be an ``opencv-matrix`` or a plain
list of numbers or rows.

The reader checks the file and its nodes (types, sizes) and returns the
numbers; ``vision.rig.load_rig`` checks what they mean (a camera matrix, a
rotation, a baseline in metres) and computes the rectification.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from irhandeye.calib.errors import HandeyeError
from irhandeye.formats.files import (MAX_YAML_BYTES, MAX_YAML_DEPTH, check_output_path, read_input_text,
                                     write_text_atomic, yaml_flow_depth)

__all__ = ["read_rig_yaml", "write_rig_yaml"]

#: Most rows, columns or list entries of a matrix node (the largest, P1 and P2, are 3x4).
_MAX_MATRIX_ELEMENTS = 16


def _read_node(fs, names):
    for n in names:
        node = fs.getNode(n)
        if not node.empty() and not node.isNone():
            return n, node
    return names[0], None


def _node_number(node, where: str) -> float:
    if not (node.isReal() or node.isInt()):
        raise HandeyeError(f"{where} must hold numbers, got {_node_kind(node)}")
    return node.real()


def _node_kind(node) -> str:
    if node.isString():
        return f"the text {node.string()[:30]!r}"
    if node.isSeq():
        return "a list"
    if node.isMap():
        return "a mapping"
    return "an empty value"


def _node_matrix(node, where: str) -> np.ndarray:
    """A matrix node (an opencv-matrix, a list of numbers or of rows, a number) as an array."""
    import cv2

    if node.isSeq():  # a plain YAML list (of numbers or rows)
        if node.size() > _MAX_MATRIX_ELEMENTS:
            raise HandeyeError(f"{where} must be a small matrix, got a list of {node.size()} entries")
        vals = []
        for i in range(node.size()):
            sub = node.at(i)
            if sub.isSeq():
                if sub.size() > _MAX_MATRIX_ELEMENTS:
                    raise HandeyeError(f"{where} must be a small matrix, got a row of {sub.size()} entries")
                vals.append([_node_number(sub.at(j), where) for j in range(sub.size())])
            else:
                vals.append(_node_number(sub, where))
        try:
            return np.array(vals, dtype=float)
        except ValueError:
            raise HandeyeError(f"{where} must be a matrix, got ragged rows") from None
    if node.isReal() or node.isInt():
        return np.array(node.real(), dtype=float)
    if not node.isMap():
        raise HandeyeError(f"{where} must be an opencv-matrix or a list of numbers, got {_node_kind(node)}")
    # an opencv-matrix: check its size against its data before OpenCV allocates rows x cols
    rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
    if not (rows.isInt() and cols.isInt() and data.isSeq()):
        raise HandeyeError(f"{where} must be an opencv-matrix (rows, cols, dt, data) or a list of numbers")
    r, c, n = int(rows.real()), int(cols.real()), data.size()
    if not (1 <= r <= _MAX_MATRIX_ELEMENTS and 1 <= c <= _MAX_MATRIX_ELEMENTS and r * c == n):
        raise HandeyeError(f"{where}: an opencv-matrix of {r}x{c} needs {r * c} values in data, got {n}")
    for i in range(n):
        _node_number(data.at(i), where)
    try:
        m = node.mat()
    except cv2.error as exc:
        raise HandeyeError(f"{where} is not a readable opencv-matrix ({_cv_message(exc)})") from None
    if m is None:
        raise HandeyeError(f"{where} must be an opencv-matrix or a list of numbers")
    return np.asarray(m, dtype=float)


def _cv_message(exc) -> str:
    """What an OpenCV error says, without its version and source location."""
    import re

    text = " ".join(str(exc).split())
    text = re.sub(r"^OpenCV\([^)]*\)\s*\S*:\d+: error: \((-?\d+):([^)]*)\)\s*", r"\2: ", text)
    return text[:160]


def read_rig_yaml(path) -> dict:
    """Read ``rig.yaml`` (OpenCV FileStorage YAML): its numbers, each node checked for type and size.

    Returns
    -------
    dict
        The keyword arguments of ``vision.rig.make_rig`` as the file gives them, not yet checked
        for what they mean: ``image_size`` (width, height), ``K1, D1, K2, D2, R, T`` (arrays of
        the file's shapes; ``T`` in metres), and ``R1, P1, P2`` (None where the file has none).

    Parameters
    ----------
    path : str or Path
        The rig file.

    Raises
    ------
    HandeyeError
        One line naming the file and key: missing or unparseable file, missing
        key, a node that is not numbers or is too large.
    """
    import cv2

    path = Path(path)
    src = str(path)
    text = read_input_text(path, "rig file", MAX_YAML_BYTES)  # a FIFO, /dev/zero, binary: one line
    if not text.strip():
        raise HandeyeError(f"{src}: empty file, expected the OpenCV FileStorage YAML of a stereo calibration")
    depth = yaml_flow_depth(text)
    if depth > MAX_YAML_DEPTH:
        raise HandeyeError(f"{src}: nests {depth} levels of [ or {{: not a rig file (a matrix needs 2)")
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    except Exception as exc:  # cv2 raises SystemError/cv2.error on a parse failure
        detail = exc.__cause__ or exc.__context__ or exc  # SystemError wraps the cv2.error that says where
        msg = _cv_message(detail).replace("parse in function ", "")
        raise HandeyeError(f"{src}: not readable as OpenCV FileStorage YAML ({msg})") from None
    if not fs.isOpened():
        raise HandeyeError(f"{src}: not readable as OpenCV FileStorage YAML")
    try:
        if not fs.root().isMap():
            raise HandeyeError(f"{src}: expected a mapping of image_width, image_height, K1, D1, K2, D2, R, T")
        values = {}
        for canon, names in (
            ("K1", ("K1", "M1")), ("D1", ("D1",)), ("K2", ("K2", "M2")), ("D2", ("D2",)),
            ("R", ("R",)), ("T", ("T",)), ("R1", ("R1",)), ("P1", ("P1",)), ("P2", ("P2",)),
        ):
            name, node = _read_node(fs, names)
            if node is None:
                if canon in ("R1", "P1", "P2"):
                    values[canon] = None
                    continue
                alt = " (or " + "/".join(names[1:]) + ")" if len(names) > 1 else ""
                raise HandeyeError(f"{src}: missing {canon}{alt}")
            values[canon] = _node_matrix(node, f"{src}: {name}")
        size = []
        for k in ("image_width", "image_height"):
            node = fs.getNode(k)
            if node.empty() or node.isNone():
                raise HandeyeError(f"{src}: missing {k}")
            if not (node.isInt() or node.isReal()):
                raise HandeyeError(f"{src}: {k} must be an integer, got {_node_kind(node)}")
            size.append(node.real())
    except cv2.error as exc:
        raise HandeyeError(f"{src}: not a rig file OpenCV can read ({_cv_message(exc)})") from None
    finally:
        fs.release()
    values["image_size"] = tuple(size)
    return values


def _dist_row(D) -> np.ndarray:
    D = np.asarray(D, dtype=float).reshape(1, -1)
    return D if D.size else np.zeros((1, 5))


#: The keys of the calibration itself (an extra key may not take one of these names).
_RIG_KEYS = ("image_width", "image_height", "K1", "D1", "K2", "D2", "R", "T", "R1", "P1", "P2", "M1", "M2")


def write_rig_yaml(path, *, image_size, K1, D1, K2, D2, R, T, R1=None, P1=None, P2=None, extra=None) -> Path:
    """Write ``rig.yaml`` with ``cv2.FileStorage`` in the session format, atomically.

    The values are written as given: ``vision.rig.write_rig_yaml`` checks them first (a
    file this tool writes is one it reads).

    Parameters
    ----------
    path : str or Path
        Output file (written as YAML whatever its extension).
    image_size : (width, height) ints.
    K1, D1, K2, D2, R, T : calibration as in ``vision.rig.StereoRig`` (``T`` metres).
    R1, P1, P2 : optional rectification (required for rectified sessions).
    extra : mapping of str to int, float or str, optional
        Further keys written after the calibration (``handeye rig`` writes
        ``rms_px``, ``pairs``, ``board`` and ``distortion_model``); the reader ignores them.

    Returns
    -------
    Path of the written file.
    """
    import re

    import cv2

    path = Path(path)
    check_output_path(path, "rig file")
    for k, v in (extra or {}).items():
        if k in _RIG_KEYS or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(k)):
            raise HandeyeError(f"{path}: extra key {k!r} must be a new identifier (not one of {', '.join(_RIG_KEYS)})")
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, str, np.integer, np.floating)):
            raise HandeyeError(f"{path}: extra key {k!r} must hold a number or a text, got {type(v).__name__}")
    fs = cv2.FileStorage(".yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        fs.write("image_width", int(image_size[0]))
        fs.write("image_height", int(image_size[1]))
        fs.write("K1", np.asarray(K1, dtype=float).reshape(3, 3))
        fs.write("D1", _dist_row(D1))
        fs.write("K2", np.asarray(K2, dtype=float).reshape(3, 3))
        fs.write("D2", _dist_row(D2))
        fs.write("R", np.asarray(R, dtype=float).reshape(3, 3))
        fs.write("T", np.asarray(T, dtype=float).reshape(3, 1))
        if R1 is not None:
            fs.write("R1", np.asarray(R1, dtype=float).reshape(3, 3))
        if P1 is not None:
            fs.write("P1", np.asarray(P1, dtype=float).reshape(3, 4))
        if P2 is not None:
            fs.write("P2", np.asarray(P2, dtype=float).reshape(3, 4))
        for k, v in (extra or {}).items():
            fs.write(str(k), v if isinstance(v, str) else (int(v) if isinstance(v, (int, np.integer)) else float(v)))
        text = fs.releaseAndGetString()
    finally:
        fs.release()
    write_text_atomic(path, text, "rig file")
    return path
