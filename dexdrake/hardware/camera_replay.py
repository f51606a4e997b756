"""A recorded camera feed on disk, for offline hardware runs: depth images + intrinsics + X_WC.

A replay directory holds ``camera.yaml`` and one or more frames::

    camera.yaml        width, height (pixels), focal_x, focal_y, center_x, center_y (pixels): the
                       fields of `dexdrake.perception.CameraIntrinsics`, flat at the top level;
                       X_WC (4x4, the camera frame in the world: +z forward, +y down, metres),
                       fps (frames per second of the recording; frames after the last hold the last)
    depth_0000.npy     (height, width) float32, metres (0 or inf: no return); or depth_0000.png,
                       16-bit millimetres (0: no return), as RGB-D drivers write them
    label_0000.npy     optional (height, width) int16 labels (the simulated station's body indices)

`save_replay` writes one; `load_replay` reads and checks it against the scenario camera.
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import cv2
import numpy as np
import yaml

from dexdrake.errors import DexdrakeError
from dexdrake.perception import CameraIntrinsics

# The intrinsics keys of camera.yaml: CameraIntrinsics' fields (name -> int or float).
_INTRINSICS_FIELDS = {field.name: field.type for field in dc.fields(CameraIntrinsics)}


@dc.dataclass
class Replay:
    """A loaded replay: frames of depth (metres) and optional labels, the depth camera's intrinsics,
    X_WC (4x4) and fps."""

    # (height, width) float32 depth frames, metres.
    depth: list
    # (height, width) int16 label frames, one per depth frame; None without labels.
    label: list | None
    # The recording camera's pinhole intrinsics (pixels).
    intrinsics: CameraIntrinsics
    # The camera frame in the world (4x4; +z forward, +y down, metres).
    X_WC: np.ndarray
    # Frames per second of the recording.
    fps: float


def save_replay(directory, *, depth, X_WC, camera_config, label=None, index: int = 0, fps: float = 10.0) -> Path:
    """Writes frame ``index`` (depth (H, W) metres, optional label) and camera.yaml (from the Drake
    ``CameraConfig`` and the 4x4 ``X_WC``) into ``directory``; returns the directory."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    intrinsics = _camera_intrinsics(camera_config)
    info = {**{key: kind(getattr(intrinsics, key)) for key, kind in _INTRINSICS_FIELDS.items()},
            "X_WC": np.asarray(X_WC, dtype=float).round(9).tolist(), "fps": float(fps)}
    (directory / "camera.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
    np.save(directory / f"depth_{index:04d}.npy", np.asarray(depth, dtype=np.float32).reshape(info["height"], info["width"]))
    if label is not None:
        np.save(directory / f"label_{index:04d}.npy", np.asarray(label, dtype=np.int16).reshape(info["height"], info["width"]))
    return directory


def _camera_intrinsics(camera_config) -> CameraIntrinsics:
    """The depth camera intrinsics of a pydrake CameraConfig."""
    _, depth_camera = camera_config.MakeCameras()
    return CameraIntrinsics.from_camera_info(depth_camera.core().intrinsics())


def _read_depth(path: Path) -> np.ndarray:
    if path.suffix == ".npy":
        return np.load(path).astype(np.float32)

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16:
        raise DexdrakeError(f"camera replay: {path} is not a 16-bit depth PNG (millimetres)")
    depth = image.astype(np.float32) / 1000.0
    depth[image == 0] = np.inf
    return depth


def load_replay(directory, camera_config=None, *, name: str = "camera") -> Replay:
    """Reads a replay directory; with ``camera_config`` checks that its intrinsics are the camera's.

    Raises:
        DexdrakeError: a missing directory / camera.yaml / frame, a bad key, or intrinsics that differ.
    """
    directory = Path(directory)
    info_path = directory / "camera.yaml"
    if not info_path.is_file():
        raise DexdrakeError(f"camera replay for '{name}': {info_path} not found; write one with save_replay")
    try:
        info = yaml.safe_load(info_path.read_text()) or {}
    except yaml.YAMLError as error:
        raise DexdrakeError(f"camera replay: {info_path} is not valid YAML: {' '.join(str(error).split())}") from None
    if not isinstance(info, dict):
        raise DexdrakeError(f"camera replay: {info_path} must be a YAML mapping of "
                            f"{', '.join(_INTRINSICS_FIELDS)}, X_WC and fps")
    missing = [key for key in (*_INTRINSICS_FIELDS, "X_WC") if key not in info]
    if missing:
        raise DexdrakeError(f"camera replay: {info_path} lacks {', '.join(missing)}")
    X_WC = np.asarray(info["X_WC"], dtype=float)
    if X_WC.shape != (4, 4):
        raise DexdrakeError(f"camera replay: {info_path} X_WC must be 4x4, got shape {X_WC.shape}")
    depth_files = sorted(list(directory.glob("depth_*.npy")) + list(directory.glob("depth_*.png")))
    if not depth_files:
        raise DexdrakeError(f"camera replay: no depth_*.npy or depth_*.png frames in {directory}")
    try:
        intrinsics = CameraIntrinsics(**{key: kind(info[key]) for key, kind in _INTRINSICS_FIELDS.items()})
        fps = float(info.get("fps", 10.0))
    except (TypeError, ValueError) as error:
        raise DexdrakeError(f"camera replay: {info_path} has a non-numeric intrinsics or fps value ({error})") from None
    width, height = intrinsics.width, intrinsics.height
    depth = []
    for path in depth_files:
        image = _read_depth(path)
        if image.shape != (height, width):
            raise DexdrakeError(f"camera replay: {path.name} is {image.shape[1]}x{image.shape[0]}, "
                                f"camera.yaml says {width}x{height}")
        depth.append(image)
    label_files = sorted(directory.glob("label_*.npy"))
    label = [np.load(path).astype(np.int16) for path in label_files] if label_files else None
    if label is not None and len(label) != len(depth):
        raise DexdrakeError(f"camera replay: {len(label)} label frames for {len(depth)} depth frames in {directory}")
    replay = Replay(depth=depth, label=label, intrinsics=intrinsics, X_WC=X_WC, fps=fps)
    if camera_config is not None:
        expected = _camera_intrinsics(camera_config)
        for key in _INTRINSICS_FIELDS:
            recorded, value = float(getattr(intrinsics, key)), float(getattr(expected, key))
            if abs(recorded - value) > 1e-3:
                raise DexdrakeError(f"camera replay for '{name}': {key} {recorded:g} in {info_path} "
                                    f"differs from the scenario camera's {value:g}; record with the same camera")
    return replay
