"""Part segmentation: a per-pixel part mask projected onto the object cloud, and the part-label images.

The object cloud's points came from depth pixels, so each point projects back onto its own pixel
(pinhole intrinsics, Drake's convention: u = f_x x / z + c_x, v = f_y y / z + c_y in the camera frame
C): a mask image (from the label image or from outside) selects the cloud points of the part, as the
paper projects VLPart's mask onto the cloud.

`PartLabels` describes the station's per-part render labels (`dexdrake.objects.plant
.assign_part_render_labels`): which label is which part of which body. `merge_part_labels` turns a
part-label image back into the body-index image that the object segmentation expects.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from dexdrake.perception import CameraIntrinsics


@dc.dataclass(frozen=True)
class PartLabels:
    """Render label -> (body index, part name) for every object part with its own label."""

    parts: dict[int, tuple[int, str]] = dc.field(default_factory=dict)

    def labels_of_body(self, body_index: int) -> dict[str, int]:
        """Part name -> label for one body."""
        return {part: label for label, (body, part) in self.parts.items() if body == int(body_index)}

    def lookup_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(part labels, their body indices) as arrays, sorted by label (for `merge_part_labels`)."""
        labels = np.array(sorted(self.parts), dtype=np.int64)
        bodies = np.array([self.parts[int(label)][0] for label in labels], dtype=np.int64)
        return labels, bodies


def merge_part_labels(label_image: np.ndarray, part_labels: PartLabels) -> np.ndarray:
    """A copy of ``label_image`` with every part label replaced by its body index (same dtype and shape)."""
    image = np.asarray(label_image)
    if not part_labels.parts:
        return image.copy()
    labels, bodies = part_labels.lookup_table()
    flat = image.reshape(-1).astype(np.int64)
    position = np.clip(np.searchsorted(labels, flat), 0, len(labels) - 1)
    hit = labels[position] == flat
    flat = np.where(hit, bodies[position], flat)
    return flat.astype(image.dtype).reshape(image.shape)


def pixels_of_points(points_C: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) integer pixels of camera-frame points (N, 3); points behind the camera get (-1, -1)."""
    points = np.asarray(points_C, dtype=np.float64).reshape(-1, 3)
    z = points[:, 2]
    ahead = z > 1e-9
    safe = np.where(ahead, z, 1.0)
    u = np.rint(intrinsics.focal_x * points[:, 0] / safe + intrinsics.center_x).astype(np.int64)
    v = np.rint(intrinsics.focal_y * points[:, 1] / safe + intrinsics.center_y).astype(np.int64)
    u[~ahead] = -1
    v[~ahead] = -1
    return u, v


def mask_points(mask: np.ndarray, points_C: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N,) bool: which cloud points (camera frame, m) fall on a true pixel of ``mask`` (H, W)."""
    mask = np.asarray(mask, dtype=bool).reshape(intrinsics.height, intrinsics.width)
    u, v = pixels_of_points(points_C, intrinsics)
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    result = np.zeros(len(u), dtype=bool)
    result[inside] = mask[v[inside], u[inside]]
    return result


def label_mask(label_image: np.ndarray, label: int, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) bool: the pixels of one render label."""
    return np.asarray(label_image).reshape(intrinsics.height, intrinsics.width) == int(label)


def point_part_labels(label_image: np.ndarray, points_C: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N,) int: the render label under each cloud point (-1 outside the image)."""
    image = np.asarray(label_image).reshape(intrinsics.height, intrinsics.width)
    u, v = pixels_of_points(points_C, intrinsics)
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    result = np.full(len(u), -1, dtype=np.int64)
    result[inside] = image[v[inside], u[inside]]
    return result


def iou(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean masks over the same points (1.0 when both are empty)."""
    predicted, truth = np.asarray(predicted, bool), np.asarray(truth, bool)
    union = np.count_nonzero(predicted | truth)
    return 1.0 if union == 0 else float(np.count_nonzero(predicted & truth) / union)
