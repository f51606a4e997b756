"""Rotation representations used by the networks, for torch tensors and numpy arrays alike.

Tensor contract (``...`` is any batch shape; every function accepts a torch tensor or a numpy array and
returns the same kind):

    rotation_6d_to_matrix   (..., 6)    -> (..., 3, 3)
    matrix_to_rotation_6d   (..., 3, 3) -> (..., 6)
    geodesic_angle          (..., 3, 3), (..., 3, 3) -> (...,)   radians in [0, pi]
    matrix_to_quaternion    (..., 3, 3) -> (..., 4)   unit quaternion (w, x, y, z), w >= 0
    quaternion_to_matrix    (..., 4)    -> (..., 3, 3)
    euler_to_matrix         (..., 3)    -> (..., 3, 3) extrinsic x-y-z (roll, pitch, yaw): Rz @ Ry @ Rx
    matrix_to_euler         (..., 3, 3) -> (..., 3)

The 6-D representation (Zhou et al. 2019) is two 3-vectors ``a1 = r6[..., 0:3]`` and
``a2 = r6[..., 3:6]``, the first two columns of the matrix before orthonormalisation. Gram-Schmidt
(as DexGANGrasp's released code): ``x = a1 / |a1|``, ``z = normalize(x × a2)``, ``y = z × x``, ``R = [x y z]`` (columns).
"""

from __future__ import annotations

import numpy as np
import torch

_EPS = 1e-8


def _is_torch(value) -> bool:
    return isinstance(value, torch.Tensor)


def _normalize(v, xp):
    if xp is torch:
        return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(_EPS)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def rotation_6d_to_matrix(rotation_6d):
    """(..., 6) -> (..., 3, 3) rotation matrices by Gram-Schmidt; the input's columns are a1, a2."""
    xp = torch if _is_torch(rotation_6d) else np
    r6 = rotation_6d if xp is torch else np.asarray(rotation_6d, dtype=np.float64)
    if r6.shape[-1] != 6:
        raise ValueError(f"rotation_6d must have a last dimension of 6, got shape {tuple(r6.shape)}")
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    x = _normalize(a1, xp)
    if xp is torch:
        z = _normalize(torch.linalg.cross(x, a2, dim=-1), xp)
        y = torch.linalg.cross(z, x, dim=-1)
        return torch.stack((x, y, z), dim=-1)
    z = _normalize(np.cross(x, a2), xp)
    y = np.cross(z, x)
    return np.stack((x, y, z), axis=-1)


def matrix_to_rotation_6d(rotation):
    """(..., 3, 3) -> (..., 6): the first two columns, [R[:, 0], R[:, 1]]."""
    if _is_torch(rotation):
        return torch.cat((rotation[..., :, 0], rotation[..., :, 1]), dim=-1)
    rotation = np.asarray(rotation)
    return np.concatenate((rotation[..., :, 0], rotation[..., :, 1]), axis=-1)


def geodesic_angle(rotation_a, rotation_b):
    """(..., 3, 3), (..., 3, 3) -> (...,) angle of R_aᵀ R_b in radians, arccos((trace - 1) / 2)."""
    if _is_torch(rotation_a) or _is_torch(rotation_b):
        rotation_a, rotation_b = torch.as_tensor(rotation_a), torch.as_tensor(rotation_b)
        trace = (rotation_a * rotation_b).sum(dim=(-2, -1))
        return torch.arccos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0))
    trace = np.sum(np.asarray(rotation_a) * np.asarray(rotation_b), axis=(-2, -1))
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def quaternion_to_matrix(quaternion):
    """(..., 4) quaternion (w, x, y, z), normalised here -> (..., 3, 3)."""
    xp = torch if _is_torch(quaternion) else np
    q = quaternion if xp is torch else np.asarray(quaternion, dtype=np.float64)
    q = _normalize(q, xp)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    if xp is torch:
        return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_to_quaternion(rotation):
    """(..., 3, 3) -> (..., 4) unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method, stable)."""
    as_torch = _is_torch(rotation)
    R = rotation.detach().cpu().numpy() if as_torch else np.asarray(rotation, dtype=np.float64)
    batch_shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3).astype(np.float64)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    trace = m00 + m11 + m22
    # Candidates 4w², 4x², 4y², 4z²; pick the largest for numerical stability.
    candidates = np.stack((1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), axis=-1)
    choice = np.argmax(candidates, axis=-1)
    q = np.empty((R.shape[0], 4))
    s = np.sqrt(np.maximum(candidates[np.arange(R.shape[0]), choice], _EPS)) * 2.0  # 4 * component
    r = R
    for index, (w, x, y, z) in enumerate(
        (
            (s / 4, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s),
            ((r[:, 2, 1] - r[:, 1, 2]) / s, s / 4, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s),
            ((r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, s / 4, (r[:, 1, 2] + r[:, 2, 1]) / s),
            ((r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, s / 4),
        )
    ):
        mask = choice == index
        q[mask] = np.stack((w, x, y, z), axis=-1)[mask]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    q = q.reshape(*batch_shape, 4)
    if as_torch:
        return torch.as_tensor(q, dtype=rotation.dtype, device=rotation.device)
    return q


def _axis_rotation(angle, axis: int, xp):
    c, s = xp.cos(angle), xp.sin(angle)
    one, zero = (torch.ones_like(angle), torch.zeros_like(angle)) if xp is torch else (np.ones_like(angle), np.zeros_like(angle))
    if axis == 0:
        rows = ((one, zero, zero), (zero, c, -s), (zero, s, c))
    elif axis == 1:
        rows = ((c, zero, s), (zero, one, zero), (-s, zero, c))
    else:
        rows = ((c, -s, zero), (s, c, zero), (zero, zero, one))
    if xp is torch:
        return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_to_matrix(euler):
    """(..., 3) roll, pitch, yaw (rad, extrinsic x then y then z) -> (..., 3, 3) = Rz(yaw) Ry(pitch) Rx(roll)."""
    xp = torch if _is_torch(euler) else np
    e = euler if xp is torch else np.asarray(euler, dtype=np.float64)
    return _axis_rotation(e[..., 2], 2, xp) @ _axis_rotation(e[..., 1], 1, xp) @ _axis_rotation(e[..., 0], 0, xp)


def matrix_to_euler(rotation):
    """(..., 3, 3) -> (..., 3) roll, pitch, yaw with pitch in [-pi/2, pi/2]; inverse of euler_to_matrix."""
    xp = torch if _is_torch(rotation) else np
    R = rotation if xp is torch else np.asarray(rotation, dtype=np.float64)
    pitch = xp.arcsin(xp.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = xp.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = xp.arctan2(R[..., 1, 0], R[..., 0, 0])
    if xp is torch:
        return torch.stack((roll, pitch, yaw), dim=-1)
    return np.stack((roll, pitch, yaw), axis=-1)
