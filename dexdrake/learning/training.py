"""Training: one loop, three small strategies (DexGAN, FFHNet cVAE, DexEvaluator), as the paper trains them.

    train_gan(data, out_dir=None, config=TrainingConfig(), ...)        -> TrainingResult
    train_vae(data, out_dir=None, config=TrainingConfig(), ...)        -> TrainingResult
    train_evaluator(data, out_dir=None, config=TrainingConfig(), ...)  -> TrainingResult

`data` is a training set from dexdrake.learning.dataset (GeneratorTrainingSet for the generators,
EvaluatorTrainingSet for the evaluator), a list of ObjectRecord (wrapped with `config.seed`), or a dict
of tensors (`TensorTrainingSet`), so tests can train on in-memory toy data. Batches hold, in the view's
centroid frame: bps (B, D) metres, rotation (B, 9) row-major R_CG, translation (B, 3) metres p_CG,
joints (B, 12) radians, label (B,) for the evaluator.

Per batch:
- GAN: one generator forward (z ~ N(0, I)); a discriminator step on the real and the detached fake
  grasps, L_D = (BCE(D(real), 1) + BCE(D(fake), 0)) / 2; then a generator step re-scored by the
  updated discriminator, L_G = BCE(D(fake), 1) + 100 MSE(t) + 1 MSE(R9) + 10 MSE(joints). The paper
  takes the distance terms against the positive paired with the same BPS row (`distance_target=
  "paired"`); that objective's optimum ignores z (the conditional mean), so the default is "chamfer":
  `latent_samples` M grasps per BPS row and a two-sided nearest-neighbour distance between them and K
  positives of the same object in the same view (docs/training.md). `distance_losses=False` drops the
  distance terms: the vanilla cGAN of the paper's ablation. A set generator (GeneratorConfig.slots)
  replaces the latents by its K slots per row: the row's positives are assigned one-to-one to slots
  (`_slot_loss`: the matched distance + SLOT_EXISTENCE_WEIGHT x the existence BCE), and the
  discriminator sees `latent_samples` slots per row drawn by existence.
- cVAE: L = 5e-3 KL + 100 MSE(t) + 1 MSE(R9) + 10 MSE(joints), KL = mean over the batch of
  -1/2 sum(1 + logvar - mu² - exp(logvar)).
- Evaluator: BCE(logit, label).
All use Adam(lr 1e-4, betas (0.9, 0.999), weight decay 5e-4), fused where torch has the kernel.
`TrainingConfig.num_threads` sets torch's CPU threads for the run; on a CPU shared with other busy
processes use 1 (docs/training.md, "Speed": 15-20x faster than 2 threads on a busy 2-core machine).

With `out_dir`, the loop writes ``metrics.csv`` (one row per epoch), TensorBoard events when
tensorboard is installed, and every `checkpoint_every` epochs (and at the end) the networks as
checkpoints (`checkpoints.save`: ``out_dir/generator``, ``discriminator``, ``ffhnet`` or ``evaluator``;
copies under ``snapshots/epoch_NNNN/`` when `keep_snapshots`) plus ``training_state.pt`` (epoch,
full-precision weights, optimiser states, RNG states) for `resume=True`. Data order and every random
draw derive from `config.seed` and the epoch number, so the same seed gives the same weights on the CPU
and a resumed run continues exactly like an uninterrupted one.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import nn
from tqdm import tqdm

from dexdrake.errors import DexdrakeError
from dexdrake.learning import checkpoints
from dexdrake.learning.dataset import (
    GRASP_PULL_BACK_DISTANCE,
    EvaluatorMix,
    EvaluatorTrainingSet,
    GeneratorTrainingSet,
    ObjectRecord,
)
from dexdrake.learning.grasps import NUM_JOINTS
from dexdrake.learning.networks import (
    DexDiscriminator,
    DexEvaluator,
    DexGenerator,
    DiscriminatorConfig,
    EvaluatorConfig,
    FFHGenerator,
    FFHNetConfig,
    GeneratorConfig,
    gather_slots,
    slot_weights,
)
from dexdrake.learning.rotations import rotation_6d_to_matrix

STATE_FILE = "training_state.pt"
DISTANCE_TARGETS = ("paired", "nearest", "chamfer", "matched")
METRICS_FILE = "metrics.csv"
LEARNING_RATE_SCHEDULES = ("constant", "cosine")
# A set generator's loss: the matched distance + this x the existence BCE (the gate's runs, docs/training.md).
SLOT_EXISTENCE_WEIGHT = 0.01


@dc.dataclass
class TrainingConfig:
    """Optimisation settings shared by the three trainers (defaults: the paper's, Adam 1e-4,
    betas (0.9, 0.999), weight decay 5e-4, except the
    GAN's distance target, see `distance_target` and docs/training.md)."""

    # Passes over the training set.
    epochs: int = 60
    # Items per optimiser step (the paper: 32 for the GAN; FFHNet ~5000; the evaluator 1024).
    batch_size: int = 32
    # Seed for the initial weights, the data order, the latents and dropout.
    seed: int = 0
    # Torch device for the networks ("cpu", "cuda", "cuda:1").
    device: str = "cpu"
    # Adam settings for every network.
    learning_rate: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 5e-4
    # "constant" (the paper's) or "cosine": every optimiser's rate falls from learning_rate to 0 along a
    # half cosine over the run's steps (epochs x batches), set before each step, so a resumed run follows
    # the same curve. On the fitting gate the set generator's samples settle onto the grasps only
    # while the rate falls (docs/training.md, "The fitting gate").
    learning_rate_schedule: str = "constant"
    # Loss weights of the distance terms (GAN generator and cVAE) and of the cVAE's KL term.
    translation_weight: float = 100.0
    rotation_weight: float = 1.0
    joints_weight: float = 10.0
    kl_weight: float = 5e-3
    # cVAE only: the KL weight rises linearly from 0 to kl_weight over this many epochs (0: constant).
    # KL annealing lets the encoder put information into z before the prior pulls it back, the usual
    # remedy for a decoder that ignores z (posterior collapse: the shipped FFHNet's samples spread 1.5 mm).
    kl_warmup_epochs: int = 0
    # GAN only: False trains the vanilla cGAN (adversarial loss only), the paper's ablation.
    distance_losses: bool = True
    # GAN only: weight of the adversarial term BCE(D(fake), 1) in L_G (the paper's: 1; 0 trains the
    # generator on the distance terms alone while the discriminator still learns). On the fitting gate the
    # adversarial gradient kept the rotations from fitting (docs/training.md, "The fitting gate").
    adversarial_weight: float = 1.0
    # GAN only: what the generator's distance terms compare a generated grasp with (docs/training.md).
    #   "paired":  the positive paired with the same BPS row (the paper's objective);
    #   "nearest": the nearest of the item's K positives (same object, same view), per generated grasp;
    #   "chamfer": both directions between the row's `latent_samples` generated grasps and its K
    #              positives: each grasp to its nearest positive and each positive to its nearest grasp;
    #   "matched": a one-to-one assignment of the K positives to distinct generated grasps, the others
    #              to their nearest positive (`_matched_distance`; the fitting gate's best, docs/training.md).
    # Distances use the same weights and per-component means as the paired MSE terms. Our default is
    # "chamfer": the paper's "paired" objective makes the generator ignore z and output the conditional
    # mean (docs/training.md has the measurements). distance_target="paired", latent_samples=1 is the paper.
    distance_target: str = "chamfer"
    # GAN only: latents z drawn per BPS row in each generator step (the batch becomes batch_size * this);
    # None: 4 for "chamfer" with distance losses, else 1.
    latent_samples: int | None = None
    # GAN only: positives per item (K) when the data is built from ObjectRecords and the target needs them.
    positives_per_item: int = 16
    # Write checkpoints every this many epochs (and after the last one).
    checkpoint_every: int = 5
    # Also keep a copy of each checkpoint under snapshots/epoch_NNNN/ (the paper picked epoch 32 of 90).
    keep_snapshots: bool = True
    # Show a tqdm progress bar on stderr.
    progress: bool = True
    # CPU threads torch uses while training (restored afterwards); None leaves torch's setting alone.
    # On a CPU shared with other busy processes use fewer threads than cores (1 on a shared 2-core
    # machine): with every core taken, each multi-threaded op waits for its threads to be scheduled
    # and a GAN step is 10-20x slower than on one thread (docs/training.md, "Speed").
    num_threads: int | None = None
    # A time limit (a `time.monotonic()` value; None: none): the run saves its state and stops before
    # an epoch that would end past it (judged by the last epoch's duration; the first epoch of a run
    # starts whenever the limit has not passed), so a run longer than a working session goes on with
    # `resume`. Not a recipe setting: it says how long to run, not what.
    stop_at: float | None = None

    def __post_init__(self):
        if self.epochs < 0 or self.batch_size < 2 or self.checkpoint_every < 1:
            raise DexdrakeError(
                f"training needs epochs >= 0, batch_size >= 2 (batch norm) and checkpoint_every >= 1; got "
                f"{self.epochs}, {self.batch_size}, {self.checkpoint_every}"
            )
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise DexdrakeError(f"training needs a finite learning rate > 0, got {self.learning_rate}")
        if self.learning_rate_schedule not in LEARNING_RATE_SCHEDULES:
            raise DexdrakeError(f"unknown learning_rate_schedule {self.learning_rate_schedule!r}; use one of "
                                f"{', '.join(LEARNING_RATE_SCHEDULES)}")
        if not (np.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise DexdrakeError(f"weight_decay must be a finite number >= 0, got {self.weight_decay}")
        self.betas = tuple(float(b) for b in self.betas)
        if self.distance_target not in DISTANCE_TARGETS:
            raise DexdrakeError(
                f"unknown distance_target {self.distance_target!r}; use one of {', '.join(DISTANCE_TARGETS)}"
            )
        if not (np.isfinite(self.adversarial_weight) and self.adversarial_weight >= 0):
            raise DexdrakeError(f"adversarial_weight must be a finite number >= 0, got {self.adversarial_weight}")
        if self.adversarial_weight == 0 and not self.distance_losses:
            raise DexdrakeError("adversarial_weight 0 without distance_losses leaves the generator nothing to learn "
                                "from; set adversarial_weight > 0 or keep the distance losses")
        if self.kl_warmup_epochs < 0:
            raise DexdrakeError(f"kl_warmup_epochs must be >= 0, got {self.kl_warmup_epochs}")
        if self.num_threads is not None:
            self.num_threads = int(self.num_threads)
            if self.num_threads < 1:
                raise DexdrakeError(f"num_threads must be >= 1 (or None for torch's setting), got {self.num_threads}")
        if self.latent_samples is None:
            self.latent_samples = 4 if self.distance_target in ("chamfer", "matched") and self.distance_losses else 1
        self.latent_samples = int(self.latent_samples)
        if self.latent_samples < 1 or self.positives_per_item < 1:
            raise DexdrakeError(
                f"latent_samples and positives_per_item must be >= 1, got {self.latent_samples}, {self.positives_per_item}"
            )
        if self.distance_losses and self.distance_target in ("chamfer", "matched") and self.latent_samples < 2:
            raise DexdrakeError(
                f"distance_target {self.distance_target!r} needs latent_samples >= 2 (with one grasp per row every positive "
                "pulls it and it collapses to their mean); raise latent_samples or use 'nearest'"
            )


@dc.dataclass
class TrainingResult:
    """What a training run returns: the networks (on config.device, train mode off) and per-epoch metrics."""

    networks: dict[str, nn.Module]
    history: list[dict]
    epochs_completed: int
    out_dir: Path | None = None
    # True when the run stopped at `TrainingConfig.stop_at` before its last epoch (resume to go on).
    stopped: bool = False


class TensorTrainingSet:
    """A training set from in-memory tensors: dict of (N, ...) arrays with the batch keys above."""

    def __init__(self, tensors: dict):
        self.tensors = {key: torch.as_tensor(np.asarray(value), dtype=torch.float32) for key, value in tensors.items()}
        lengths = {value.shape[0] for value in self.tensors.values()}
        if len(lengths) != 1:
            raise DexdrakeError(f"training tensors must share their first dimension, got {sorted(lengths)}")
        self.length = lengths.pop()
        self.bps_dim = self.tensors["bps"].shape[1]

    def set_epoch(self, epoch: int) -> None:
        pass

    def __len__(self) -> int:
        return self.length

    def batch(self, indices) -> dict:
        index = torch.as_tensor(np.asarray(indices, dtype=np.int64))
        return {key: value[index] for key, value in self.tensors.items()}


# ---------------------------------------------------------------------------------------------------
# Strategies: which networks, which optimisers, what one step does.


def _adam(network: nn.Module, config: TrainingConfig) -> torch.optim.Optimizer:
    """Adam with the config's settings, fused (one pass over each tensor per step) where torch supports
    it on the network's device: the same update as the loop implementation up to rounding (~1e-9 in the
    weights), about twice as fast at the paper's 7-11 M parameters, where the optimiser step is a
    memory-bound third of a CPU step (docs/training.md, "Speed")."""
    options = dict(lr=config.learning_rate, betas=config.betas, weight_decay=config.weight_decay)
    try:
        return torch.optim.Adam(network.parameters(), fused=True, **options)
    except (RuntimeError, TypeError, ValueError):  # a device or dtype without a fused kernel
        return torch.optim.Adam(network.parameters(), **options)


def _distance_terms(config: TrainingConfig, rotation, translation, joints, batch) -> dict[str, torch.Tensor]:
    return {
        "mse_translation": F.mse_loss(translation, batch["translation"]),
        "mse_rotation": F.mse_loss(rotation.reshape(-1, 9), batch["rotation"]),
        "mse_joints": F.mse_loss(joints, batch["joints"]),
    }


def _weighted_distance(config: TrainingConfig, terms: dict[str, torch.Tensor]) -> torch.Tensor:
    return (
        config.translation_weight * terms["mse_translation"]
        + config.rotation_weight * terms["mse_rotation"]
        + config.joints_weight * terms["mse_joints"]
    )


def _pairwise_distance(config: TrainingConfig, rotation, translation, joints, batch) -> torch.Tensor:
    """Weighted squared distances (B, M, K) between the M generated grasps of each row ((B, M, 9), (B, M, 3),
    (B, M, J)) and its K positives, scaled like the MSE terms: w_t |Δt|²/3 + w_R |ΔR9|²/9 + w_q |Δq|²/J."""
    def squared(generated, positives):
        return (generated.unsqueeze(2) - positives.unsqueeze(1)).pow(2).mean(dim=-1)

    return (
        config.translation_weight * squared(translation, batch["positives_translation"])
        + config.rotation_weight * squared(rotation, batch["positives_rotation"])
        + config.joints_weight * squared(joints, batch["positives_joints"])
    )


def _set_distance(config: TrainingConfig, rotation, translation, joints, batch) -> torch.Tensor:
    """The "nearest" or "chamfer" distance loss (TrainingConfig.distance_target) for (B, M, ...) grasps."""
    distance = _pairwise_distance(config, rotation, translation, joints, batch)  # (B, M, K)
    valid = batch["positives_mask"].unsqueeze(1) > 0.5  # (B, 1, K)
    if config.distance_target == "matched":
        return _matched_distance(config, rotation, translation, distance, batch)
    to_positive = distance.masked_fill(~valid, float("inf")).min(dim=2).values.mean()
    if config.distance_target == "nearest":
        return to_positive
    to_sample = distance.min(dim=1).values  # (B, K): each positive's nearest generated grasp
    mask = batch["positives_mask"]
    return 0.5 * (to_positive + (to_sample * mask).sum() / mask.sum())


def _pose_cost(config: TrainingConfig, rotation, translation, batch) -> torch.Tensor:
    """(B, M, K) pose-only assignment costs w_t |Δt|²/3 + w_R |ΔR9|²/9 between (B, M, 9) / (B, M, 3) grasps
    and the row's K positives; the joints are left out so they do not decide which grasp is which."""
    return (config.translation_weight * (translation.unsqueeze(2) - batch["positives_translation"].unsqueeze(1)).pow(2).mean(-1)
            + config.rotation_weight * (rotation.unsqueeze(2) - batch["positives_rotation"].unsqueeze(1)).pow(2).mean(-1))


def _matched_distance(config: TrainingConfig, rotation, translation, distance, batch) -> torch.Tensor:
    """The "matched" target: per row a one-to-one assignment (Hungarian, on the pose terms only, so the
    joints do not decide which grasp a sample is) of the row's real positives to distinct generated
    grasps; the samples left over go to their nearest positive. Mean over all samples of the full
    weighted distance to the grasp each was given. Unlike chamfer's positive -> nearest sample term, no
    sample is pulled by two positives at once, so none is dragged to the mean of neighbouring grasps."""
    mask = batch["positives_mask"] > 0.5  # (B, K)
    with torch.no_grad():
        pose = _pose_cost(config, rotation, translation, batch).masked_fill(~mask.unsqueeze(1), float("inf"))
        target = pose.argmin(dim=2)  # (B, M) nearest valid positive
        pose_np = pose.cpu().numpy()
        mask_np = mask.cpu().numpy()
        for row in range(pose_np.shape[0]):
            columns = np.flatnonzero(mask_np[row])
            samples, positives = linear_sum_assignment(pose_np[row][:, columns])
            target[row, torch.as_tensor(samples)] = torch.as_tensor(columns[positives], device=target.device)
    return distance.gather(2, target.unsqueeze(2)).mean()


class GanStrategy:
    """DexGAN: generator + discriminator, the paper's update order (module docstring)."""

    kind = "gan"
    checkpoint_names = ("generator", "discriminator")

    def __init__(self, generator: DexGenerator, discriminator: DexDiscriminator, config: TrainingConfig):
        self.config = config
        self.networks = {"generator": generator, "discriminator": discriminator}
        self.optimisers = {name: _adam(network, config) for name, network in self.networks.items()}

    def step(self, batch: dict, noise: torch.Generator) -> dict[str, float]:
        generator, discriminator = self.networks["generator"], self.networks["discriminator"]
        optimiser_g, optimiser_d = self.optimisers["generator"], self.optimisers["discriminator"]
        config = self.config
        bps = batch["bps"]
        if generator.config.slots:
            bps_fake, (rotation, translation, joints), loss_distance, terms = self._slot_grasps(batch, noise)
        else:
            bps_fake, (rotation, translation, joints), loss_distance, terms = self._latent_grasps(batch, noise)
        ones_real = torch.ones(bps.shape[0], device=bps.device)
        zeros_fake = torch.zeros(bps_fake.shape[0], device=bps.device)

        optimiser_d.zero_grad(set_to_none=True)
        logits_real = discriminator(bps, batch["rotation"], batch["translation"], batch["joints"])
        logits_fake = discriminator(bps_fake, rotation.detach(), translation.detach(), joints.detach())
        loss_d = 0.5 * (
            F.binary_cross_entropy_with_logits(logits_real, ones_real)
            + F.binary_cross_entropy_with_logits(logits_fake, zeros_fake)
        )
        loss_d.backward()
        optimiser_d.step()

        optimiser_g.zero_grad(set_to_none=True)
        # The generator step needs gradients through the discriminator, not of its weights (the next
        # discriminator step starts from zeroed gradients): freezing them skips their matrix products.
        frozen = [parameter for parameter in discriminator.parameters() if parameter.requires_grad]
        for parameter in frozen:
            parameter.requires_grad_(False)
        try:
            # With the adversarial term off its gradient is zero: score the fakes for the log only.
            with torch.set_grad_enabled(config.adversarial_weight != 0.0):
                logits_rescored = discriminator(bps_fake, rotation, translation, joints)
                loss_adversarial = F.binary_cross_entropy_with_logits(logits_rescored, torch.ones_like(logits_rescored))
            loss_g = config.adversarial_weight * loss_adversarial
            if config.distance_losses:
                loss_g = loss_g + loss_distance
            loss_g.backward()
        finally:
            for parameter in frozen:
                parameter.requires_grad_(True)
        optimiser_g.step()
        return {
            "loss_d": loss_d.item(),
            "loss_g": loss_g.item(),
            "loss_adversarial": loss_adversarial.item(),
            "loss_distance": loss_distance.item(),
            "d_real": torch.sigmoid(logits_real).mean().item(),
            "d_fake": torch.sigmoid(logits_fake).mean().item(),
            **{name: value.item() for name, value in terms.items()},
        }

    def _latent_grasps(self, batch, noise):
        """The paper's generator: `latent_samples` M latents per BPS row -> (BPS rows of the B·M fakes,
        (rotation (B·M, 9), translation, joints), distance loss, paired MSE terms)."""
        generator, config = self.networks["generator"], self.config
        bps = batch["bps"]
        count, samples = bps.shape[0], config.latent_samples
        # Row-major: generated row b * M + m belongs to item b.
        bps_fake = bps if samples == 1 else bps.repeat_interleave(samples, dim=0)
        z = torch.randn(count * samples, generator.config.latent_dim, generator=noise).to(bps.device)
        if samples == 1:
            rotation_6d, translation, joints = generator(bps_fake, z)
        else:  # the BPS columns once per row, not once per latent (same outputs)
            rotation_6d, translation, joints = generator.forward_many(bps, z.reshape(count, samples, -1))
        rotation = rotation_6d_to_matrix(rotation_6d).reshape(count * samples, 9)
        paired = batch if samples == 1 else {
            key: batch[key].repeat_interleave(samples, dim=0) for key in ("rotation", "translation", "joints")
        }
        terms = _distance_terms(config, rotation, translation, joints, paired)
        if config.distance_target == "paired":
            loss_distance = _weighted_distance(config, terms)
        else:
            loss_distance = _set_distance(
                config, rotation.reshape(count, samples, 9), translation.reshape(count, samples, 3),
                joints.reshape(count, samples, -1), batch,
            )
        return bps_fake, (rotation, translation, joints), loss_distance, terms

    def _slot_grasps(self, batch, noise):
        """A set generator (GeneratorConfig.slots): its K slots per BPS row, M = `latent_samples` of them
        drawn by existence as the fakes the discriminator sees -> as `_latent_grasps`, the distance loss
        being `_slot_loss` (its terms: the matched distance and the existence BCE)."""
        generator, config = self.networks["generator"], self.config
        bps = batch["bps"]
        count, samples = bps.shape[0], config.latent_samples
        slots = generator.slots(bps)
        rotation = rotation_6d_to_matrix(slots.rotation_6d).reshape(count, generator.config.slots, 9)
        distance, existence = _slot_loss(config, rotation, slots.translation, slots.joints, slots.existence, batch)
        with torch.no_grad():
            weights = slot_weights(slots.existence.detach()).cpu()
            index = torch.multinomial(weights, samples, replacement=True, generator=noise).to(bps.device)
        fakes = tuple(gather_slots(value, index).reshape(count * samples, -1)
                      for value in (rotation, slots.translation, slots.joints))
        loss = distance + SLOT_EXISTENCE_WEIGHT * existence
        return bps.repeat_interleave(samples, dim=0), fakes, loss, {"slot_distance": distance, "slot_existence": existence}


def _slot_loss(config: TrainingConfig, rotation, translation, joints, existence, batch):
    """A set generator's objective for (B, K, 9) / (B, K, 3) / (B, K, J) slots and (B, K) existence logits.

    Per row, a one-to-one assignment (Hungarian, on the pose terms only, so the joints do not decide
    which slot a grasp goes to) of the row's real positives (batch "positives_*", mask) to distinct
    slots. -> (mean over the assigned pairs of the weighted distance w_t |Δt|²/3 + w_R |ΔR9|²/9 +
    w_q |Δq|²/J, BCE of the existence logits against 1 for assigned slots and 0 for the others)."""
    mask = (batch["positives_mask"] > 0.5).cpu().numpy()
    positives_t, positives_R = batch["positives_translation"], batch["positives_rotation"]
    with torch.no_grad():
        pose = _pose_cost(config, rotation, translation, batch).cpu().numpy()
    rows, slots, positives = [], [], []
    for row in range(pose.shape[0]):
        columns = np.flatnonzero(mask[row])
        if len(columns) > pose.shape[1]:
            raise DexdrakeError(f"an item has {len(columns)} positives but the generator {pose.shape[1]} slots; "
                                "use positives_per_item <= slots")
        slot, positive = linear_sum_assignment(pose[row][:, columns])
        rows.append(np.full(len(slot), row))
        slots.append(slot)
        positives.append(columns[positive])
    device = translation.device
    rows, slots, positives = (torch.as_tensor(np.concatenate(part), device=device) for part in (rows, slots, positives))
    distance = (
        config.translation_weight * (translation[rows, slots] - positives_t[rows, positives]).pow(2).mean(-1)
        + config.rotation_weight * (rotation[rows, slots] - positives_R[rows, positives]).pow(2).mean(-1)
        + config.joints_weight * (joints[rows, slots] - batch["positives_joints"][rows, positives]).pow(2).mean(-1)
    ).mean()
    target = torch.zeros_like(existence)
    target[rows, slots] = 1.0
    return distance, F.binary_cross_entropy_with_logits(existence, target)


class VaeStrategy:
    """FFHNet cVAE: encoder + decoder trained on the reconstruction and KL terms."""

    kind = "vae"
    checkpoint_names = ("ffhnet",)

    def __init__(self, network: FFHGenerator, config: TrainingConfig):
        self.config = config
        self.networks = {"ffhnet": network}
        self.optimisers = {"ffhnet": _adam(network, config)}
        self.kl_weight = config.kl_weight

    def set_epoch(self, epoch: int) -> None:
        """The epoch's KL weight: TrainingConfig.kl_weight, ramped over kl_warmup_epochs (epoch 0 is the first)."""
        warmup = self.config.kl_warmup_epochs
        self.kl_weight = self.config.kl_weight * (min(1.0, (epoch + 1) / warmup) if warmup else 1.0)

    def step(self, batch: dict, noise: torch.Generator) -> dict[str, float]:
        network, optimiser = self.networks["ffhnet"], self.optimisers["ffhnet"]
        bps = batch["bps"]
        optimiser.zero_grad(set_to_none=True)
        mu, logvar = network.encoder(bps, batch["rotation"], batch["translation"], batch["joints"])
        eps = torch.randn(mu.shape, generator=noise).to(mu.device)
        z = mu + torch.exp(0.5 * logvar) * eps
        rotation_6d, translation, joints = network.decoder(bps, z)
        rotation = rotation_6d_to_matrix(rotation_6d).reshape(-1, 9)
        kl = (-0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp()).sum(dim=1)).mean()
        terms = _distance_terms(self.config, rotation, translation, joints, batch)
        loss = self.kl_weight * kl + _weighted_distance(self.config, terms)
        loss.backward()
        optimiser.step()
        return {"loss": loss.item(), "kl": kl.item(), "kl_weight": self.kl_weight,
                **{name: value.item() for name, value in terms.items()}}


class EvaluatorStrategy:
    """DexEvaluator: BCE on lifted (1) versus failed or perturbed (0) grasps."""

    kind = "evaluator"
    checkpoint_names = ("evaluator",)

    def __init__(self, network: DexEvaluator, config: TrainingConfig):
        self.config = config
        self.networks = {"evaluator": network}
        self.optimisers = {"evaluator": _adam(network, config)}

    def step(self, batch: dict, noise: torch.Generator) -> dict[str, float]:
        network, optimiser = self.networks["evaluator"], self.optimisers["evaluator"]
        optimiser.zero_grad(set_to_none=True)
        logits = network(batch["bps"], batch["rotation"], batch["translation"], batch["joints"])
        loss = F.binary_cross_entropy_with_logits(logits, batch["label"])
        loss.backward()
        optimiser.step()
        accuracy = ((logits > 0).float() == batch["label"]).float().mean()
        return {"loss": loss.item(), "accuracy": accuracy.item()}


# ---------------------------------------------------------------------------------------------------
# The loop


class _Logger:
    """metrics.csv (rewritten from the kept rows on resume) and TensorBoard when available."""

    def __init__(self, out_dir: Path | None, start_epoch: int):
        self.path = None if out_dir is None else out_dir / METRICS_FILE
        self.rows: list[dict] = []
        if self.path is not None and start_epoch > 0 and self.path.is_file():
            with open(self.path, newline="", encoding="utf-8") as stream:
                self.rows = [
                    {key: float(value) for key, value in row.items()}
                    for row in csv.DictReader(stream)
                    if int(float(row["epoch"])) <= start_epoch
                ]
            for row in self.rows:
                row["epoch"] = int(row["epoch"])
        self.tensorboard = None
        if out_dir is not None:
            try:
                from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 - optional: tensorboard is no dependency

                self.tensorboard = SummaryWriter(log_dir=str(out_dir / "tensorboard"), purge_step=start_epoch + 1)
            except ImportError:
                self.tensorboard = None

    def log(self, row: dict) -> None:
        self.rows.append(row)
        if self.path is not None:
            keys = list(dict.fromkeys(key for r in self.rows for key in r))
            temporary = self.path.with_name(f".{self.path.name}.tmp")
            with open(temporary, "w", newline="", encoding="utf-8") as stream:
                writer = csv.DictWriter(stream, fieldnames=keys)
                writer.writeheader()
                writer.writerows(self.rows)
            os.replace(temporary, self.path)
        if self.tensorboard is not None:
            for key, value in row.items():
                if key != "epoch":
                    self.tensorboard.add_scalar(key, value, row["epoch"])
            self.tensorboard.flush()

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.close()


def _batches(length: int, batch_size: int, seed: int, epoch: int) -> list[np.ndarray]:
    """The epoch's shuffled batches; a last batch of fewer than 2 items is dropped (batch norm)."""
    order = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(epoch), 2]).permutation(length)
    batches = [order[start : start + batch_size] for start in range(0, length, batch_size)]
    return [batch for batch in batches if len(batch) >= 2]


def _save_state(strategy, out_dir: Path, epoch: int, noise: torch.Generator, config: TrainingConfig, metadata: dict):
    meta = {**metadata, "epoch": epoch, "trainer": strategy.kind, "seed": config.seed}
    for name in strategy.checkpoint_names:
        checkpoints.save(out_dir / name, strategy.networks[name], metadata=meta)
        if config.keep_snapshots:
            checkpoints.save(out_dir / "snapshots" / f"epoch_{epoch:04d}" / name, strategy.networks[name], metadata=meta)
    state = {
        "format_version": 1,
        "trainer": strategy.kind,
        "epoch": epoch,
        "weights": {name: network.state_dict() for name, network in strategy.networks.items()},
        "optimisers": {name: optimiser.state_dict() for name, optimiser in strategy.optimisers.items()},
        "torch_rng": torch.get_rng_state(),
        "noise_rng": noise.get_state(),
    }
    if torch.cuda.is_available():
        state["cuda_rng"] = torch.cuda.get_rng_state_all()
    temporary = out_dir / f".{STATE_FILE}.tmp"
    torch.save(state, temporary)
    os.replace(temporary, out_dir / STATE_FILE)
    with open(out_dir / "training_config.json", "w", encoding="utf-8") as stream:
        settings = {key: value for key, value in dc.asdict(config).items() if key != "stop_at"}  # a clock value
        json.dump({"trainer": strategy.kind, **settings}, stream, indent=2)


def _load_state(strategy, out_dir: Path, noise: torch.Generator, device) -> int:
    path = out_dir / STATE_FILE
    if not path.is_file():
        raise DexdrakeError(f"cannot resume: {path} does not exist; train without --resume first")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - a corrupt file
        raise DexdrakeError(f"cannot resume: {path} is unreadable ({error}); train again without --resume") from None
    if state.get("trainer") != strategy.kind:
        raise DexdrakeError(f"cannot resume: {path} is from a {state.get('trainer')} run, not {strategy.kind}")
    try:
        for name, network in strategy.networks.items():
            network.load_state_dict(state["weights"][name])
        for name, optimiser in strategy.optimisers.items():
            optimiser.load_state_dict(state["optimisers"][name])
    except (KeyError, RuntimeError, ValueError) as error:
        summary = " ".join(str(error).split())[:300]
        raise DexdrakeError(f"cannot resume from {path}: it does not fit these networks ({summary})") from None
    torch.set_rng_state(state["torch_rng"])
    noise.set_state(state["noise_rng"])
    if "cuda_rng" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda_rng"])
    return int(state["epoch"])


def fit(strategy, training_set, config: TrainingConfig, out_dir=None, resume: bool = False,
        epoch_callback: Callable[[int, dict], dict | None] | None = None, metadata: dict | None = None) -> TrainingResult:
    """The shared loop. `epoch_callback(epoch, networks)` may return extra metrics for the epoch's row
    (for example MAGD on a validation split); it runs with the networks in eval mode. With
    `config.num_threads` torch runs on that many CPU threads until the loop returns."""
    previous_threads = torch.get_num_threads()
    if config.num_threads is not None:
        torch.set_num_threads(config.num_threads)
    try:
        return _fit(strategy, training_set, config, out_dir, resume, epoch_callback, metadata)
    finally:
        torch.set_num_threads(previous_threads)


def _fit(strategy, training_set, config: TrainingConfig, out_dir, resume: bool, epoch_callback, metadata) -> TrainingResult:
    out_dir = None if out_dir is None else Path(out_dir)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(config.device)
    noise = torch.Generator().manual_seed(int(config.seed))
    if resume and out_dir is None:
        raise DexdrakeError("resume needs the output directory of the earlier run")
    start_epoch = _load_state(strategy, out_dir, noise, device) if resume else 0
    logger = _Logger(out_dir, start_epoch)
    history = logger.rows
    length = len(training_set)
    batches_per_epoch = len(_batches(length, config.batch_size, config.seed, 0))
    if batches_per_epoch == 0:
        raise DexdrakeError(f"the training set has {length} items; at least 2 are needed for one batch")
    bar = tqdm(
        total=max(config.epochs - start_epoch, 0) * batches_per_epoch, desc=f"train {strategy.kind}",
        unit="batch", file=sys.stderr, disable=not config.progress, dynamic_ncols=True,
    )
    stopped, finished, epoch_seconds = False, start_epoch, None
    try:
        for epoch in range(start_epoch, config.epochs):
            if config.stop_at is not None and time.monotonic() + (epoch_seconds or 0.0) > config.stop_at:
                stopped = True
                if out_dir is not None and finished % config.checkpoint_every != 0:
                    _save_state(strategy, out_dir, finished, noise, config, metadata or {})
                break
            epoch_started = time.monotonic()
            training_set.set_epoch(epoch)
            if hasattr(strategy, "set_epoch"):
                strategy.set_epoch(epoch)
            for network in strategy.networks.values():
                network.train()
            sums: dict[str, float] = {}
            batches = _batches(len(training_set), config.batch_size, config.seed, epoch)
            for number, indices in enumerate(batches):
                if config.learning_rate_schedule == "cosine":
                    _set_learning_rate(strategy, config, (epoch + number / len(batches)) / max(config.epochs, 1))
                batch = {key: value.to(device) for key, value in training_set.batch(indices).items()}
                with torch.enable_grad():  # even when a caller switched gradients off globally
                    values = strategy.step(batch, noise)
                _check_finite(values, strategy.kind, epoch, number, config)
                for key, value in values.items():
                    sums[key] = sums.get(key, 0.0) + value
                bar.update(1)
            row = {"epoch": epoch + 1, **{key: value / len(batches) for key, value in sums.items()}}
            for network in strategy.networks.values():
                network.eval()
            if epoch_callback is not None:
                with torch.no_grad():
                    row.update(epoch_callback(epoch + 1, strategy.networks) or {})
            bar.set_postfix({key: f"{value:.3g}" for key, value in list(row.items())[1:4]})
            logger.log(row)
            finished = epoch + 1
            if out_dir is not None and (finished % config.checkpoint_every == 0 or finished == config.epochs):
                _save_state(strategy, out_dir, finished, noise, config, metadata or {})
            epoch_seconds = time.monotonic() - epoch_started
    finally:
        bar.close()
        logger.close()
    for network in strategy.networks.values():
        network.eval()
    if stopped:
        return TrainingResult(strategy.networks, history, finished, out_dir, stopped=True)
    return TrainingResult(strategy.networks, history, max(config.epochs, start_epoch), out_dir)


def _check_finite(values: dict, kind: str, epoch: int, number: int, config: TrainingConfig) -> None:
    """Stops a run whose step logged a NaN or infinite figure: every later step would only spread it."""
    bad = [key for key, value in values.items() if not math.isfinite(value)]
    if bad:
        raise DexdrakeError(
            f"training {kind} diverged: {', '.join(bad)} not finite at epoch {epoch + 1}, batch {number + 1} "
            f"(learning rate {config.learning_rate:g}, weight decay {config.weight_decay:g}); lower the learning "
            "rate or keep some weight decay, and restart (checkpoints saved before it are kept)")


def _set_learning_rate(strategy, config: TrainingConfig, progress: float) -> None:
    """The cosine schedule: every optimiser's rate at `progress` (0 at the first step, 1 at the end) of the run."""
    # A Python float: a numpy scalar in the optimiser state would make training_state.pt unloadable with
    # weights_only (no resume).
    rate = 0.5 * config.learning_rate * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))
    for optimiser in strategy.optimisers.values():
        for group in optimiser.param_groups:
            group["lr"] = rate


def _training_set(data, kind: str, seed: int, positives_per_item: int = 0):
    if isinstance(data, dict):
        return TensorTrainingSet(data)
    if isinstance(data, (list, tuple)) and (not data or isinstance(data[0], ObjectRecord)):
        if kind == "evaluator":
            return EvaluatorTrainingSet(list(data), seed=seed)
        return GeneratorTrainingSet(list(data), seed=seed, positives_per_item=positives_per_item)
    if kind == "evaluator" and isinstance(data, GeneratorTrainingSet):
        raise DexdrakeError("the evaluator trains on an EvaluatorTrainingSet (with labels), not a GeneratorTrainingSet")
    return data


def _bps_dim(training_set) -> int:
    return int(training_set.batch([0, 1])["bps"].shape[1])


def _check_bps(config_bps: int, training_set, what: str) -> None:
    data_bps = _bps_dim(training_set)
    if config_bps != data_bps:
        raise DexdrakeError(f"the {what} expects BPS vectors of length {config_bps} but the data has {data_bps}")


def train_gan(data, out_dir=None, config: TrainingConfig | None = None,
              generator_config: GeneratorConfig | None = None,
              discriminator_config: DiscriminatorConfig | None = None,
              resume: bool = False, epoch_callback=None, metadata: dict | None = None) -> TrainingResult:
    """Train DexGenerator + DexDiscriminator; result.networks = {"generator", "discriminator"}.

    Config widths default to the paper's with bps_dim taken from the data."""
    config = config or TrainingConfig()
    needs_positives = config.distance_losses and config.distance_target != "paired"
    training_set = _training_set(data, "gan", config.seed, config.positives_per_item if needs_positives else 0)
    if needs_positives and "positives_mask" not in training_set.batch([0, 1]):
        raise DexdrakeError(
            f"distance_target {config.distance_target!r} needs K positives per item: build the data with "
            "GeneratorTrainingSet(..., positives_per_item=K) or pass the ObjectRecords"
        )
    bps_dim = _bps_dim(training_set)
    generator_config = generator_config or GeneratorConfig(bps_dim=bps_dim)
    discriminator_config = discriminator_config or DiscriminatorConfig(bps_dim=bps_dim)
    _check_bps(generator_config.bps_dim, training_set, "generator")
    _check_bps(discriminator_config.bps_dim, training_set, "discriminator")
    torch.manual_seed(config.seed)
    generator = DexGenerator(generator_config).to(config.device)
    discriminator = DexDiscriminator(discriminator_config).to(config.device)
    strategy = GanStrategy(generator, discriminator, config)
    meta = {"distance_losses": config.distance_losses, "distance_target": config.distance_target,
            "latent_samples": config.latent_samples, "pull_back_distance": GRASP_PULL_BACK_DISTANCE, **(metadata or {})}
    return fit(strategy, training_set, config, out_dir, resume, epoch_callback, meta)


def train_vae(data, out_dir=None, config: TrainingConfig | None = None, network_config: FFHNetConfig | None = None,
              resume: bool = False, epoch_callback=None, metadata: dict | None = None) -> TrainingResult:
    """Train the FFHNet cVAE; result.networks = {"ffhnet"} (its `.decoder` generates grasps)."""
    config = config or TrainingConfig()
    training_set = _training_set(data, "vae", config.seed)
    bps_dim = _bps_dim(training_set)
    network_config = network_config or FFHNetConfig(generator=GeneratorConfig(bps_dim=bps_dim), bps_dim=bps_dim)
    _check_bps(network_config.bps_dim, training_set, "FFHNet cVAE")
    torch.manual_seed(config.seed)
    strategy = VaeStrategy(FFHGenerator(network_config).to(config.device), config)
    return fit(strategy, training_set, config, out_dir, resume, epoch_callback,
               {"pull_back_distance": GRASP_PULL_BACK_DISTANCE, **(metadata or {})})


def train_evaluator(data, out_dir=None, config: TrainingConfig | None = None,
                    network_config: EvaluatorConfig | None = None, resume: bool = False,
                    epoch_callback=None, metadata: dict | None = None) -> TrainingResult:
    """Train the DexEvaluator; result.networks = {"evaluator"}."""
    config = config or TrainingConfig()
    training_set = _training_set(data, "evaluator", config.seed)
    if "label" not in training_set.batch([0, 1]):
        raise DexdrakeError("evaluator training data needs a 'label' column (1 = lifted, 0 = failed)")
    network_config = network_config or EvaluatorConfig(bps_dim=_bps_dim(training_set))
    _check_bps(network_config.bps_dim, training_set, "evaluator")
    torch.manual_seed(config.seed)
    strategy = EvaluatorStrategy(DexEvaluator(network_config).to(config.device), config)
    return fit(strategy, training_set, config, out_dir, resume, epoch_callback, metadata)


def config_from_recipe(recipe, device: str = "cpu", progress: bool = True) -> TrainingConfig:
    """The TrainingConfig of a resolved `recipes.TrainingRecipe`."""
    return TrainingConfig(
        epochs=recipe.epochs, batch_size=recipe.batch_size, seed=recipe.seed, device=device,
        learning_rate=recipe.learning_rate, checkpoint_every=recipe.checkpoint_every,
        distance_losses=recipe.distance_losses, progress=progress,
        distance_target=recipe.distance_target, latent_samples=recipe.latent_samples,
        positives_per_item=recipe.positives_per_item, num_threads=recipe.threads,
        kl_warmup_epochs=recipe.kl_warmup_epochs, adversarial_weight=recipe.adversarial_weight,
        learning_rate_schedule=recipe.learning_rate_schedule, weight_decay=recipe.weight_decay,
        kl_weight=recipe.kl_weight,
    )


def train_recipe(recipe, objects: list[ObjectRecord], bps_dim: int, out_dir=None, *, device: str = "cpu",
                 progress: bool = True, resume: bool = False, metadata: dict | None = None,
                 proposals=None, stop_at: float | None = None) -> TrainingResult:
    """One training run of a resolved `recipes.TrainingRecipe` on `objects` (ObjectRecords, usually one
    dataset split by pose) -> TrainingResult; what `dexdrake train` runs. The recipe is stored in the
    checkpoints' metadata (``recipe``). `proposals` (proposal_data.ProposalRecord list, evaluator only)
    join the evaluator's mix at the recipe's ``proposal_share``. ``stop_at``: `TrainingConfig.stop_at`."""
    config = dc.replace(config_from_recipe(recipe, device, progress), stop_at=stop_at)
    per_view = recipe.samples_per_view
    widths = {"hidden_width": recipe.hidden_width, "block_width": recipe.block_width}
    metadata = {**(metadata or {}), "recipe": recipe.to_dict()}
    if recipe.model == "gan":
        return train_gan(
            GeneratorTrainingSet(objects, seed=recipe.seed, samples_per_view=per_view,
                                 positives_per_item=config.positives_per_item), out_dir, config,
            GeneratorConfig(bps_dim=bps_dim, normalization=recipe.normalization, slots=recipe.slots, **widths),
            DiscriminatorConfig(bps_dim=bps_dim, **widths), resume=resume, metadata=metadata,
        )
    if recipe.model == "vae":
        network_config = FFHNetConfig(
            generator=GeneratorConfig(bps_dim=bps_dim, normalization=recipe.normalization, **widths),
            bps_dim=bps_dim, **widths)
        return train_vae(GeneratorTrainingSet(objects, seed=recipe.seed, samples_per_view=per_view),
                         out_dir, config, network_config, resume=resume, metadata=metadata)
    mix = EvaluatorMix(approach_negative_fraction=recipe.approach_negatives)
    metadata["approach_negative_fraction"] = recipe.approach_negatives
    share = recipe.proposal_share if proposals else None
    return train_evaluator(EvaluatorTrainingSet(objects, seed=recipe.seed, mix=mix, proposals=proposals,
                                                proposal_share=share), out_dir, config,
                           EvaluatorConfig(bps_dim=bps_dim, joint_inputs=NUM_JOINTS if recipe.reads_joints else 0,
                                           **widths), resume=resume, metadata=metadata)
