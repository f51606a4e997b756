"""A recorded camera feed on disk, for offline hardware runs: depth images + intrinsics + X_WC.

A replay directory holds ``camera.yaml`` and one or more frames::

    camera.yaml        width, height (pixels), focal_x, focal_y, center_x, center_y (pixels),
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

import numpy as np
import yaml

from dexdrake.errors import DexdrakeError


@dc.dataclass
class Replay:
    """A loaded replay: frames of depth (metres) and optional labels, the intrinsics, X_WC and fps."""

    depth: list
    label: list | None
    width: int
    height: int
    focal_x: float
    focal_y: float
    center_x: float
    center_y: float
    X_WC: np.ndarray
    fps: float


def save_replay(directory, *, depth, X_WC, camera_config, label=None, index: int = 0, fps: float = 10.0) -> Path:
    """Writes frame ``index`` (depth (H, W) metres, optional label) and camera.yaml (from the Drake
    ``CameraConfig`` and the 4x4 ``X_WC``) into ``directory``; returns the directory."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    _, depth_camera = camera_config.MakeCameras()
    intrinsics = depth_camera.core().intrinsics()
    info = {"width": int(intrinsics.width()), "height": int(intrinsics.height()),
            "focal_x": float(intrinsics.focal_x()), "focal_y": float(intrinsics.focal_y()),
            "center_x": float(intrinsics.center_x()), "center_y": float(intrinsics.center_y()),
            "X_WC": np.asarray(X_WC, dtype=float).round(9).tolist(), "fps": float(fps)}
    (directory / "camera.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
    np.save(directory / f"depth_{index:04d}.npy", np.asarray(depth, dtype=np.float32).reshape(info["height"], info["width"]))
    if label is not None:
        np.save(directory / f"label_{index:04d}.npy", np.asarray(label, dtype=np.int16).reshape(info["height"], info["width"]))
    return directory


def _read_depth(path: Path) -> np.ndarray:
    if path.suffix == ".npy":
        return np.load(path).astype(np.float32)
    import cv2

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
    keys = ("width", "height", "focal_x", "focal_y", "center_x", "center_y", "X_WC")
    missing = [key for key in keys if key not in info]
    if missing:
        raise DexdrakeError(f"camera replay: {info_path} lacks {', '.join(missing)}")
    X_WC = np.asarray(info["X_WC"], dtype=float)
    if X_WC.shape != (4, 4):
        raise DexdrakeError(f"camera replay: {info_path} X_WC must be 4x4, got shape {X_WC.shape}")
    depth_files = sorted(list(directory.glob("depth_*.npy")) + list(directory.glob("depth_*.png")))
    if not depth_files:
        raise DexdrakeError(f"camera replay: no depth_*.npy or depth_*.png frames in {directory}")
    width, height = int(info["width"]), int(info["height"])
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
    replay = Replay(depth=depth, label=label, width=width, height=height, focal_x=float(info["focal_x"]),
                    focal_y=float(info["focal_y"]), center_x=float(info["center_x"]),
                    center_y=float(info["center_y"]), X_WC=X_WC, fps=float(info.get("fps", 10.0)))
    if camera_config is not None:
        _, depth_camera = camera_config.MakeCameras()
        intrinsics = depth_camera.core().intrinsics()
        expected = {"width": intrinsics.width(), "height": intrinsics.height(), "focal_x": intrinsics.focal_x(),
                    "focal_y": intrinsics.focal_y(), "center_x": intrinsics.center_x(),
                    "center_y": intrinsics.center_y()}
        for key, value in expected.items():
            if abs(float(getattr(replay, key)) - float(value)) > 1e-3:
                raise DexdrakeError(f"camera replay for '{name}': {key} {getattr(replay, key):g} in {info_path} "
                                    f"differs from the scenario camera's {value:g}; record with the same camera")
    return replay
