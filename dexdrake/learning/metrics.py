"""MAGD and coverage (the paper's "Evaluation Metrics"), vectorised with torch.cdist.

For one evaluation item (one view's BPS and its ground-truth grasp set G_gt, M grasps, both in the
view's centroid frame) and N generated grasps G_gen:

- match(i) = argmin_k |t_gen,i - t_gt,k| (translation only, as the paper; ties: the lowest index);
- translation distance |t_gen,i - t_gt,match| (m), joint distance |q_gen,i - q_gt,match| (rad, L2 over
  the 12 joints) and rotation geodesic angle arccos((trace(R_genᵀ R_gt,match) - 1) / 2) (rad);
- coverage = |{match(i)}| / M.

Over many items, `MagdResult` reports per-grasp means over all generated grasps (the numbers to read)
and the paper's cumulative sums, in the released code's form: the sum over all generated grasps of the
squared translation distance (m²) and of the squared joint distance (rad²), and the sum of the
rotation angles (rad). Coverage is the mean of the per-item coverages. Generated grasps are compared as
the generator outputs them (no 2.5 cm pull-back), the frame the ground truth is given in.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import torch
from scipy.stats import rankdata

from dexdrake.learning.grasps import GraspCandidates


@dc.dataclass(frozen=True)
class GraspMatch:
    """Per generated grasp (N,): index of its matched ground-truth grasp and the three distances."""

    match: np.ndarray
    translation: np.ndarray  # m
    rotation: np.ndarray  # rad
    joints: np.ndarray  # rad
    num_ground_truth: int

    @property
    def coverage(self) -> float:
        return len(np.unique(self.match)) / self.num_ground_truth if self.num_ground_truth else 0.0


def match_grasps(generated: GraspCandidates, ground_truth: GraspCandidates) -> GraspMatch:
    """Match each generated grasp to the ground-truth grasp with the nearest translation (same frame)."""
    if len(ground_truth) == 0:
        raise ValueError("MAGD needs at least one ground-truth grasp")
    if generated.frame != ground_truth.frame:
        raise ValueError(f"generated grasps are in frame {generated.frame!r}, ground truth in {ground_truth.frame!r}")
    t_gen = torch.from_numpy(generated.translations)
    t_gt = torch.from_numpy(ground_truth.translations)
    if len(generated) == 0:
        empty = np.zeros(0)
        return GraspMatch(np.zeros(0, np.int64), empty, empty, empty, len(ground_truth))
    distances = torch.cdist(t_gen, t_gt)  # (N, M)
    translation, match = distances.min(dim=1)
    match_np = match.numpy()
    R_gen, R_gt = generated.rotations, ground_truth.rotations[match_np]
    trace = np.einsum("nij,nij->n", R_gen, R_gt)  # trace(R_genᵀ R_gt)
    rotation = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    joints = np.linalg.norm(generated.joints - ground_truth.joints[match_np], axis=1)
    return GraspMatch(match_np, translation.numpy(), rotation, joints, len(ground_truth))


@dc.dataclass(frozen=True)
class MagdResult:
    """MAGD and coverage over `num_items` items (units: m, rad; sums as the released code)."""

    num_items: int
    num_generated: int
    translation_mean: float
    rotation_mean: float
    joints_mean: float
    translation_squared_sum: float
    rotation_sum: float
    joints_squared_sum: float
    coverage: float

    def to_dict(self) -> dict:
        return dc.asdict(self)


def summarize(matches: list[GraspMatch]) -> MagdResult:
    """Aggregate per-item matches (module docstring)."""
    translation = np.concatenate([m.translation for m in matches]) if matches else np.zeros(0)
    rotation = np.concatenate([m.rotation for m in matches]) if matches else np.zeros(0)
    joints = np.concatenate([m.joints for m in matches]) if matches else np.zeros(0)
    mean = (lambda values: float(values.mean()) if values.size else float("nan"))
    return MagdResult(
        num_items=len(matches),
        num_generated=int(translation.size),
        translation_mean=mean(translation),
        rotation_mean=mean(rotation),
        joints_mean=mean(joints),
        translation_squared_sum=float(np.sum(translation**2)),
        rotation_sum=float(np.sum(rotation)),
        joints_squared_sum=float(np.sum(joints**2)),
        coverage=float(np.mean([m.coverage for m in matches])) if matches else float("nan"),
    )


def magd(generated: GraspCandidates, ground_truth: GraspCandidates) -> MagdResult:
    """MAGD and coverage of one generated set against one ground-truth set."""
    return summarize([match_grasps(generated, ground_truth)])


def items_from_objects(objects, max_items: int | None = None, seed: int = 0):
    """Evaluation items (bps (D,) float32, lifted grasps in that view's centroid frame) from ObjectRecords.

    Every view of every object with a lifted grasp, or `max_items` of them chosen with `seed`."""
    items = [
        (record, view)
        for record in objects
        if record.positive_mask.any()
        for view in range(record.num_views)
    ]
    if max_items is not None and max_items < len(items):
        chosen = np.sort(np.random.default_rng(seed).choice(len(items), size=max_items, replace=False))
        items = [items[k] for k in chosen]
    return [(record.view_bps[view].astype(np.float32), record.positive_grasps_in_view(view)) for record, view in items]


@torch.no_grad()
def generate(generator, bps: np.ndarray, num_samples: int, seed: int = 0) -> GraspCandidates:
    """`num_samples` grasps from a DexGenerator (or FFHGenerator, through its decoder) for one BPS vector,
    in the centroid frame, z ~ N(0, I) drawn from `seed`. The network is put in eval mode."""
    generator.eval()
    weight = next(generator.parameters())
    decoder = getattr(generator, "decoder", generator)
    bps = torch.as_tensor(np.asarray(bps), dtype=weight.dtype, device=weight.device)
    # The network's own sampling: z for the paper's generator, slots for a set generator.
    sample = decoder.sample(bps, int(num_samples), torch.Generator(device=weight.device).manual_seed(int(seed)))
    return GraspCandidates.unscored(sample.rotation.double().cpu().numpy(), sample.translation.double().cpu().numpy(),
                                    sample.joints.double().cpu().numpy(), frame="centroid")


def evaluate_generator(generator, items, num_samples: int = 100, seed: int = 0) -> MagdResult:
    """MAGD and coverage of `generator` over `items` ((bps, ground-truth GraspCandidates) pairs, see
    `items_from_objects`): `num_samples` generated grasps per item, item k's latents seeded by seed + k."""
    matches = [
        match_grasps(generate(generator, bps, num_samples, seed + k), ground_truth)
        for k, (bps, ground_truth) in enumerate(items)
    ]
    return summarize(matches)


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve (probability a random positive outscores a random negative; ties 1/2)."""
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1).astype(bool)
    positives, negatives = scores[labels], scores[~labels]
    if positives.size == 0 or negatives.size == 0:
        raise ValueError("ROC AUC needs both positive and negative examples")

    ranks = rankdata(np.concatenate([positives, negatives]))  # average ranks over ties
    positive_rank_sum = ranks[: positives.size].sum()
    return float((positive_rank_sum - positives.size * (positives.size + 1) / 2) / (positives.size * negatives.size))
