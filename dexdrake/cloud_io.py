"""Point cloud files: (P, 3) xyz points from .npy, .ply and .pcd files, checked against what they claim.

- ``.npy``: a numeric (P, >= 3) array with xyz in the first three columns, or a structured array with
  fields x, y, z. Never unpickled (``allow_pickle=False``); memory-mapped first, so a header that
  claims more data than the file holds is an error, not an allocation.
- ``.ply``: ascii, binary_little_endian or binary_big_endian; the ``vertex`` element's x, y, z
  properties (other properties and elements are skipped).
- ``.pcd``: DATA ascii or binary, read here; binary_compressed is read by Open3D (quietly: its messages
  would land on stdout).

A header whose point count disagrees with the data (a truncated file, a count of 10^11) is a
`DexdrakeError` naming the file and both counts: the points are never padded or guessed. Points are in
the file's frame and units (dexdrake expects metres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dexdrake.errors import DexdrakeError

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
# A header longer than this is not a point cloud header.
_MAX_HEADER_BYTES = 1 << 16


def load_cloud(path) -> np.ndarray:
    """(P, 3) float64 points of a .npy, .ply or .pcd file; `DexdrakeError` naming the file otherwise."""
    if not str(path).strip():
        raise DexdrakeError("the point cloud file name is empty; pass a .npy, .ply or .pcd file")
    path = Path(path)
    if not path.exists():
        raise DexdrakeError(f"point cloud file {path} does not exist")
    if not path.is_file():
        raise DexdrakeError(f"point cloud file {path} is a directory; pass a .npy, .ply or .pcd file")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise DexdrakeError(f"unsupported point cloud file {path.name}: use one of {', '.join(CLOUD_SUFFIXES)}")
    if path.stat().st_size == 0:
        raise DexdrakeError(f"point cloud file {path} is empty (0 bytes)")
    reader = {".npy": _read_npy, ".ply": _read_ply, ".pcd": _read_pcd}[suffix]
    try:
        points = reader(path)
    except OSError as error:
        raise DexdrakeError(f"cannot read point cloud file {path}: {error.strerror or error}") from None
    return np.ascontiguousarray(points, dtype=np.float64)


# --- .npy ------------------------------------------------------------------------------------------


def _read_npy(path: Path) -> np.ndarray:
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, EOFError) as error:
        text = " ".join(str(error).split())
        if "mmap length is greater" in text:
            text = "its header claims more data than the file holds (truncated, or a wrong header)"
        elif "Python objects" in text:
            text = "it holds Python objects, which dexdrake never unpickles; save a numeric (P, 3) array"
        raise DexdrakeError(f"cannot read {path} as a numpy array: {text}") from None
    if not isinstance(array, np.ndarray):
        raise DexdrakeError(f"{path} is an .npz archive or not an array; save one (P, 3) array with numpy.save")
    if array.dtype.names is not None:
        if not {"x", "y", "z"} <= set(array.dtype.names):
            raise DexdrakeError(f"{path} holds a structured array with fields {list(array.dtype.names)}; "
                                "expected fields x, y, z (or a (P, 3) numeric array)")
        array = np.stack([np.asarray(array[name], dtype=np.float64) for name in "xyz"], axis=-1)
    if array.dtype.kind not in "biuf":
        raise DexdrakeError(f"{path} holds an array of {array.dtype} values; expected numbers (P, 3) xyz in metres")
    if array.ndim != 2 or array.shape[1] < 3:
        raise DexdrakeError(f"{path} holds an array of shape {array.shape}; expected (P, 3) xyz points")
    return np.array(array[:, :3], dtype=np.float64)


# --- .ply ------------------------------------------------------------------------------------------


def _header_lines(path: Path, data: bytes, end_marker: str, what: str) -> tuple[list[str], int]:
    """The header's lines and the byte offset where the data starts (after the line ``end_marker``)."""
    offset = 0
    lines = []
    while True:
        newline = data.find(b"\n", offset)
        if newline < 0 or newline > _MAX_HEADER_BYTES:
            raise DexdrakeError(f"{path}: no complete {what} header (no '{end_marker}' line); is it a {what} file?")
        line = data[offset:newline].decode("ascii", errors="replace").strip()
        offset = newline + 1
        lines.append(line)
        if line.split()[:1] == [end_marker] or (end_marker == "DATA" and line.startswith("DATA")):
            return lines, offset


def _read_ply(path: Path) -> np.ndarray:
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise DexdrakeError(f"{path} is not a PLY file (it does not start with 'ply')")
    lines, offset = _header_lines(path, data, "end_header", "PLY")
    byte_order = "missing"
    elements: list[tuple[str, int, list[tuple[str, str | None]]]] = []  # name, count, [(property, dtype or None=list)]
    for line in lines[1:-1]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2 or words[1] not in _PLY_FORMATS:
                raise DexdrakeError(f"{path}: unknown PLY format line {line!r}")
            byte_order = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            elif len(words) == 5 and words[1] == "list":
                elements[-1][2].append((words[4], None))
            else:
                raise DexdrakeError(f"{path}: cannot read the PLY header line {line!r}")
        else:
            raise DexdrakeError(f"{path}: cannot read the PLY header line {line!r}")
    if byte_order == "missing":
        raise DexdrakeError(f"{path}: the PLY header has no 'format' line")
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise DexdrakeError(f"{path}: the PLY file has no 'vertex' element (elements: {', '.join(names) or 'none'})")
    index = names.index("vertex")
    _, count, properties = elements[index]
    columns = [name for name, _ in properties]
    if not {"x", "y", "z"} <= set(columns):
        raise DexdrakeError(f"{path}: the PLY vertices have no x, y, z properties (they have {', '.join(columns)})")
    if any(dtype is None for _, dtype in properties):
        raise DexdrakeError(f"{path}: PLY vertices with list properties are not supported; save x, y, z as scalars")
    if count == 0:
        raise DexdrakeError(f"{path} has no points (its header says 0 vertices)")
    order = _PLY_FORMATS[byte_order]
    if order is None:
        return _ascii_rows(path, data[offset:], sum(c for _, c, _ in elements[:index]), count, columns, "vertices")
    skip = 0
    for name, element_count, element_properties in elements[:index]:
        if any(dtype is None for _, dtype in element_properties):
            raise DexdrakeError(f"{path}: a binary PLY with list element '{name}' before its vertices is not supported")
        skip += element_count * np.dtype([(n, order + d) for n, d in element_properties]).itemsize
    dtype = np.dtype([(name, order + code) for name, code in properties])
    _check_binary_size(path, len(data) - offset - skip, count, dtype.itemsize, "vertices")
    rows = np.frombuffer(data, dtype=dtype, count=count, offset=offset + skip)
    return np.stack([rows[axis].astype(np.float64) for axis in "xyz"], axis=1)


def _check_binary_size(path: Path, available: int, count: int, row_bytes: int, what: str) -> None:
    if available < count * row_bytes:
        held = max(available, 0) // row_bytes
        raise DexdrakeError(f"{path}: the header claims {count} {what} but the file holds {held} "
                            "(truncated, or a wrong header); export it again")


def _ascii_rows(path: Path, body: bytes, skip: int, count: int, columns: list[str], what: str) -> np.ndarray:
    rows = body.split(b"\n", skip + count)
    if rows and rows[-1].strip() == b"" and len(rows) <= skip + count:
        rows = rows[:-1]
    held = len(rows) - skip
    if held < count:
        raise DexdrakeError(f"{path}: the header claims {count} {what} but the file holds {max(held, 0)} "
                            "(truncated, or a wrong header); export it again")
    text = b" ".join(rows[skip:skip + count]).decode("ascii", errors="replace")
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise DexdrakeError(f"{path}: the {what} hold values that are not numbers") from None
    if values.size != count * len(columns):
        raise DexdrakeError(f"{path}: expected {len(columns)} values per row in its {count} {what}, "
                            f"found {values.size} values")
    values = values.reshape(count, len(columns))
    return values[:, [columns.index(axis) for axis in "xyz"]]


# --- .pcd ------------------------------------------------------------------------------------------

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(path: Path) -> np.ndarray:
    data = path.read_bytes()
    lines, offset = _header_lines(path, data, "DATA", "PCD")
    header = {}
    for line in lines:
        words = line.split()
        if words and not words[0].startswith("#"):
            header[words[0].upper()] = words[1:]
    fields = header.get("FIELDS")
    if not fields or not {"x", "y", "z"} <= set(fields):
        raise DexdrakeError(f"{path}: the PCD header has no FIELDS x y z (FIELDS: {' '.join(fields or []) or 'none'})")
    try:
        sizes = [int(v) for v in header.get("SIZE", [])]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        if "POINTS" in header:
            points = int(header["POINTS"][0])
        else:
            points = int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
    except (ValueError, KeyError, IndexError):
        raise DexdrakeError(f"{path}: the PCD header's SIZE, COUNT, POINTS or WIDTH/HEIGHT are not integers") from None
    types = header.get("TYPE", [])
    if not (len(sizes) == len(types) == len(counts) == len(fields)):
        raise DexdrakeError(f"{path}: the PCD header's FIELDS, SIZE, TYPE and COUNT have different lengths")
    if points == 0:
        raise DexdrakeError(f"{path} has no points (its header says POINTS 0)")
    mode = (header.get("DATA") or ["?"])[0].lower()
    if mode == "ascii":
        columns = [f"{name}_{i}" if count > 1 else name for name, count in zip(fields, counts) for i in range(count)]
        return _ascii_rows(path, data[offset:], 0, points, columns, "points")
    if mode == "binary":
        try:
            dtype = np.dtype([(name, "<" + _PCD_TYPES[(kind, size)], (count,) if count > 1 else ())
                              for name, kind, size, count in zip(fields, types, sizes, counts)])
        except KeyError:
            raise DexdrakeError(f"{path}: unsupported PCD field TYPE/SIZE {list(zip(types, sizes))}") from None
        _check_binary_size(path, len(data) - offset, points, dtype.itemsize, "points")
        rows = np.frombuffer(data, dtype=dtype, count=points, offset=offset)
        return np.stack([rows[axis].astype(np.float64) for axis in "xyz"], axis=1)
    if mode == "binary_compressed":
        return _read_with_open3d(path, points)
    raise DexdrakeError(f"{path}: unknown PCD DATA {mode!r}; expected ascii, binary or binary_compressed")


def _read_with_open3d(path: Path, expected: int) -> np.ndarray:
    import open3d as o3d  # noqa: PLC0415 - `dexdrake --help` imports this module

    previous = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        cloud = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    finally:
        o3d.utility.set_verbosity_level(previous)
    points = np.asarray(cloud.points, dtype=np.float64)
    if points.shape[0] != expected:
        raise DexdrakeError(f"{path}: the header claims {expected} points but {points.shape[0]} could be read "
                            "(a damaged file?); export it again")
    return points


def save_ply(path, points) -> Path:
    """Write (P, 3) points as a binary little-endian PLY file (x, y, z float32)."""
    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n")
    path = Path(path)
    path.write_bytes(header.encode("ascii") + points.tobytes())
    return path

