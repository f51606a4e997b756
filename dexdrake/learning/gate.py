"""The fitting gate (issue 10): can a generator objective fit one object-pose group before a full run?

The paper-size DexGenerator is trained with a recipe on the views and lifted grasps of ONE object in
ONE resting pose (an ``<object>@pose<k>`` record of `ObjectRecord.by_pose`), then sampled on its
training views. It passes when

- precision: >= 80 % of the samples lie within 5 mm and 5 deg of one lifted grasp of the group, and
- coverage: >= 50 % of the group's lifted grasps have a sample within 1 cm and 10 deg,

both in the view's centroid frame (translation: Euclidean distance of the palm positions, m; rotation:
geodesic angle between R_CG and the positive's, deg; both conditions on the same positive). A full run
is pointless while an objective cannot fit this much; `dexdrake bench gate` prints the figures and the
slow test in tests/test_gate.py holds the targets.

    record = load_group("datasets/sim_train_v3", "spray_bottle_00@pose0")
    result = run_gate(record, recipe, steps=800)      -> GateResult (scores, steps, seconds)
    scores = gate_scores(generator, record)           -> GateScores of any trained generator
"""

from __future__ import annotations

import dataclasses as dc
import math
import time

import numpy as np
import torch

from dexdrake.errors import DexdrakeError
from dexdrake.learning.dataset import ObjectRecord, _centroid_frame, open_dataset

# A spray bottle standing up: 69 lifted grasps of 150, 50 views in the datasheet-trial training split.
DEFAULT_GROUP = "spray_bottle_00@pose0"
PRECISION_TRANSLATION = 0.005  # m
PRECISION_ANGLE = 5.0  # deg
COVERAGE_TRANSLATION = 0.01  # m
COVERAGE_ANGLE = 10.0  # deg
PRECISION_TARGET = 0.8
COVERAGE_TARGET = 0.5


@dc.dataclass(frozen=True)
class GateScores:
    """Precision and coverage (module docstring) over `views` training views, `samples` samples each."""

    precision: float  # fraction of samples within 5 mm / 5 deg of a lifted grasp
    coverage: float  # fraction of lifted grasps with a sample within 1 cm / 10 deg
    median_translation_m: float  # per sample: distance to the nearest lifted grasp's position
    median_angle_deg: float  # per sample: angle to that same grasp
    views: int
    samples: int
    # Per view: the median palm distance between two of its samples (m); a collapsed generator's is ~0.
    spread_m: float = float("nan")

    @property
    def passed(self) -> bool:
        return self.precision >= PRECISION_TARGET and self.coverage >= COVERAGE_TARGET


@dc.dataclass(frozen=True)
class GateResult:
    """A gate run: the scores of the trained generator and what the training cost."""

    group: str
    positives: int
    training_views: int
    scores: GateScores
    steps: int
    seconds: float
    recipe: dict

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else float("nan")

    def to_dict(self) -> dict:
        return {
            "group": self.group, "positives": self.positives, "training_views": self.training_views,
            **dc.asdict(self.scores), "passed": self.scores.passed,
            "targets": {"precision": PRECISION_TARGET, "coverage": COVERAGE_TARGET},
            "steps": self.steps, "seconds": round(self.seconds, 1), "steps_per_s": round(self.steps_per_second, 3),
            "recipe": self.recipe,
        }


def load_group(data_dir, name: str = DEFAULT_GROUP, split: str = "train") -> ObjectRecord:
    """The ``<object>@pose<k>`` record `name` of `split` in the dataset at `data_dir`."""
    groups = open_dataset(data_dir).split(split, by_pose=True)
    for record in groups:
        if record.name == name:
            if not record.positive_mask.any():
                raise DexdrakeError(f"object-pose group {name!r} has no lifted grasp; pick another (--group)")
            return record
    usable = sorted((r for r in groups if r.positive_mask.any()), key=lambda r: -int(r.positive_mask.sum()))
    examples = ", ".join(f"{r.name} ({int(r.positive_mask.sum())} lifted)" for r in usable[:5])
    raise DexdrakeError(f"no object-pose group {name!r} in the {split} split of {data_dir}; "
                        f"groups with the most lifted grasps: {examples or 'none'}")


def _positives_in_views(record: ObjectRecord, views: np.ndarray):
    """(V, P, 3, 3) R_CG and (V, P, 3) p_CG of the lifted grasps in each view's centroid frame."""
    mask = record.positive_mask
    R_OG, p_OG = record.grasp_rotations[mask], record.grasp_translations[mask]
    count = len(R_OG)
    X_CO = np.repeat(record.view_X_CO[views], count, axis=0)
    R_CG, p_CG = _centroid_frame(X_CO, np.tile(R_OG, (len(views), 1, 1)), np.tile(p_OG, (len(views), 1)))
    return R_CG.reshape(len(views), count, 3, 3), p_CG.reshape(len(views), count, 3)


def match_scores(rotations, translations, positive_rotations, positive_translations):
    """Per view: generated (V, N, 3, 3) / (V, N, 3) against lifted (V, P, 3, 3) / (V, P, 3), one frame.

    -> (precise (V, N) bool, covered (V, P) bool, translation (V, N) m and angle (V, N) deg to each
    sample's nearest positive by position)."""
    rotations, translations = torch.as_tensor(rotations, dtype=torch.float64), torch.as_tensor(translations, dtype=torch.float64)
    positive_rotations = torch.as_tensor(positive_rotations, dtype=torch.float64)
    positive_translations = torch.as_tensor(positive_translations, dtype=torch.float64)
    distance = torch.cdist(translations, positive_translations)  # (V, N, P)
    cosine = (torch.einsum("vnij,vpij->vnp", rotations, positive_rotations) - 1.0) / 2.0
    angle = torch.rad2deg(torch.arccos(cosine.clamp(-1.0, 1.0)))
    precise = ((distance < PRECISION_TRANSLATION) & (angle < PRECISION_ANGLE)).any(dim=2)
    covered = ((distance < COVERAGE_TRANSLATION) & (angle < COVERAGE_ANGLE)).any(dim=1)
    nearest = distance.argmin(dim=2, keepdim=True)
    return (precise.numpy(), covered.numpy(), distance.gather(2, nearest).squeeze(2).numpy(),
            angle.gather(2, nearest).squeeze(2).numpy())


@torch.no_grad()
def gate_scores(generator, record: ObjectRecord, views: int = 10, samples: int = 200, seed: int = 0) -> GateScores:
    """Sample `samples` grasps (eval mode, z from `seed`) on `views` of the record's views spread evenly
    over them, and score them against the lifted grasps (module docstring)."""
    if record.num_views == 0 or not record.positive_mask.any():
        raise DexdrakeError(f"{record.name}: the gate needs views and lifted grasps")
    chosen = np.unique(np.linspace(0, record.num_views - 1, min(views, record.num_views)).round().astype(int))
    was_training = generator.training
    generator.eval()
    try:
        weight = next(generator.parameters())
        bps = torch.as_tensor(record.view_bps[chosen].astype(np.float32), device=weight.device, dtype=weight.dtype)
        sample = generator.sample(bps, samples, torch.Generator(device=weight.device).manual_seed(int(seed)))
    finally:
        generator.train(was_training)
    rotations = sample.rotation.reshape(len(chosen), samples, 3, 3).double().cpu()
    translations = sample.translation.reshape(len(chosen), samples, 3).double().cpu()
    R_CG, p_CG = _positives_in_views(record, chosen)
    precise, covered, distance, angle = match_scores(rotations, translations, R_CG, p_CG)
    pairs = torch.triu_indices(samples, samples, offset=1)
    spread = torch.cdist(translations, translations)[:, pairs[0], pairs[1]].median(dim=1).values
    return GateScores(float(precise.mean()), float(covered.mean()), float(np.median(distance)),
                      float(np.median(angle)), len(chosen), int(samples), float(spread.median()))


def run_gate(record: ObjectRecord, recipe, steps: int = 800, epochs: int = 10, device: str = "cpu",
             progress: bool = False, out_dir=None) -> GateResult:
    """Train the generator of `recipe` (a resolved gan or vae `recipes.TrainingRecipe`; a cVAE is scored by
    its decoder sampling the prior, as at inference) on `record` alone for about
    `steps` optimiser steps (`epochs` passes, the views repeated to fill them; the recipe's own epochs are
    ignored) and score it with `gate_scores`."""
    from dexdrake.learning import training  # noqa: PLC0415 - keeps `dexdrake bench --help` light

    if recipe.model not in ("gan", "vae"):
        raise DexdrakeError(f"the gate trains a generator: the recipe must be a gan or vae recipe, not {recipe.model!r}")
    if steps < 1 or epochs < 1:
        raise DexdrakeError(f"the gate needs steps >= 1 and epochs >= 1, got {steps}, {epochs}")
    epochs = min(int(epochs), int(steps))
    steps_per_epoch = math.ceil(steps / epochs)
    samples_per_view = max(1, math.ceil(steps_per_epoch * recipe.batch_size / record.num_views))
    recipe = dc.replace(recipe, epochs=epochs, checkpoint_every=epochs, samples_per_view=samples_per_view)
    started = time.perf_counter()
    result = training.train_recipe(recipe, [record], record.bps_dim, out_dir, device=device, progress=progress,
                                   metadata={"gate_group": record.name})
    seconds = time.perf_counter() - started
    items = record.num_views * samples_per_view
    # training._batches: full batches plus a last one of >= 2 items
    steps_run = len(result.history) * (items // recipe.batch_size + (1 if items % recipe.batch_size >= 2 else 0))
    generator = result.networks["generator"] if recipe.model == "gan" else result.networks["ffhnet"].decoder
    scores = gate_scores(generator, record, seed=recipe.seed)
    return GateResult(record.name, int(record.positive_mask.sum()), record.num_views, scores, steps_run, seconds,
                      recipe.to_dict())
