"""DexGANGrasp's networks (DexGenerator, DexDiscriminator, DexEvaluator) and the FFHNet cVAE baseline.

Everything is built from fully connected residual blocks (as DexGANGrasp's and FFHNet's
released code). Tensor contract (B = batch;
all inputs are expressed in the centroid frame of the object's point cloud, metres and radians):

    DexGenerator.forward      bps (B, 4096), z (B, 5)
                              -> rotation_6d (B, 6), translation (B, 3), joints (B, 12)
    DexGenerator.slots        (a set generator, GeneratorConfig.slots = K > 0; no z) bps (B, 4096)
                              -> rotation_6d (B, K, 6), translation (B, K, 3), joints (B, K, 12),
                                 existence logits (B, K)
    DexDiscriminator.forward  bps (B, 4096), rotation (B, 9) row-major R_CG, translation (B, 3),
                              joints (B, 12) -> logits (B,)   (sigmoid gives P(real))
    DexEvaluator.forward      bps (B, 4096), rotation (B, 9), translation (B, 3)[, joints (B, 12)]
                              -> logits (B,)   (sigmoid gives P(success)); the joints are read only
                              when EvaluatorConfig.joint_inputs says so (the paper's reads the pose)
    FFHGenerator.forward      bps, rotation (B, 9), translation, joints
                              -> rotation_6d, translation, joints, mu (B, 5), logvar (B, 5)

The networks return logits, not probabilities: training uses BCE-with-logits, which is the paper's
sigmoid followed by BCE, computed stably. The 6-D rotation is decoded by
`dexdrake.learning.rotations.rotation_6d_to_matrix`. Default widths give the paper's sizes: about
7.0 M (generator), 7.0 M (discriminator), 10.7 M (evaluator) and 14.0 M (FFHNet cVAE) parameters.
"""

from __future__ import annotations

import dataclasses as dc
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from dexdrake.learning.grasps import NUM_JOINTS
from dexdrake.learning.rotations import rotation_6d_to_matrix

LEAKY_SLOPE = 0.2
INIT_GAIN = 0.02
ROTATION_MATRIX_DIM = 9
TRANSLATION_DIM = 3
NORMALIZATIONS = ("batch", "layer")


def _norm_layer(width: int, normalization: str) -> nn.Module:
    return nn.BatchNorm1d(width) if normalization == "batch" else nn.LayerNorm(width)


@dc.dataclass
class GeneratorConfig:
    """Architecture of the DexGenerator (also the FFHNet cVAE decoder)."""

    # Length of the BPS feature vector (number of basis points).
    bps_dim: int = 4096
    # Dimension of the latent z ~ N(0, I).
    latent_dim: int = 5
    # Hidden width inside every residual block.
    hidden_width: int = 256
    # Output width of every residual block.
    block_width: int = 512
    # Number of hand joints predicted (the paper's 12, dexdrake.hand.JOINT_NAMES order).
    num_joints: int = 12
    # The normalisation layers: "batch" (the paper's BatchNorm; in training a row's output depends on the
    # other views in its batch) or "layer" (LayerNorm, per sample: the same in training and inference).
    # On one object-pose group a LayerNorm generator fitted one fixed grasp per view to a 10x lower loss
    # in 800 steps than the BatchNorm one (docs/training.md, "The fitting gate"); the fast inference path
    # (inference.FastGenerator) folds BatchNorm only, so a "layer" generator runs as the plain module.
    normalization: str = "batch"
    # Grasp slots per cloud. 0: the paper's generator, one grasp per latent z. K > 0: a set generator,
    # whose one pass per cloud predicts K grasps, each with an existence logit, from the BPS alone (no z
    # input); sampling draws slots by existence (`DexGenerator.sample`), training assigns the cloud's
    # lifted grasps one-to-one to slots (training.TrainingConfig, "slots"). On the fitting gate it is
    # the objective that fits: a z-conditioned generator has to carve z-space into one plateau per
    # grasp, a slot only has to regress one (docs/training.md, "The fitting gate").
    slots: int = 0
    # A set generator's samples past its existing slots: false repeats the existing ones in their drawn
    # order (duplicates: nothing new for the scene check or the ranking); true draws the other slots
    # next, by existence probability, so up to K samples are distinct grasps before any repeats
    # (`draw_slots`' ``then``). Only the sampling order; the network and its training are the same.
    # Measured on the v3 generator (docs/training.md): coverage 85.7 -> 92.1 %, MAGD translation
    # 3.75 -> 3.91 cm. False where a checkpoint's config.yaml predates the field.
    fill_slots: bool = False

    def __post_init__(self):
        self.fill_slots = bool(self.fill_slots)
        if self.normalization not in NORMALIZATIONS:
            raise ValueError(f"GeneratorConfig.normalization must be one of {', '.join(NORMALIZATIONS)}, "
                             f"got {self.normalization!r}")
        if int(self.slots) < 0:
            raise ValueError(f"GeneratorConfig.slots must be >= 0 (0: the paper's z-conditioned generator), got {self.slots}")
        self.slots = int(self.slots)


@dc.dataclass
class DiscriminatorConfig:
    """Architecture of the DexDiscriminator."""

    # Length of the BPS feature vector.
    bps_dim: int = 4096
    # Hidden width inside every residual block.
    hidden_width: int = 256
    # Output width of every residual block.
    block_width: int = 512
    # Number of hand joints in a grasp.
    num_joints: int = 12


@dc.dataclass
class EvaluatorConfig:
    """Architecture of the DexEvaluator (FFHNet's evaluator)."""

    # Length of the BPS feature vector.
    bps_dim: int = 4096
    # Hidden width inside every residual block.
    hidden_width: int = 256
    # Output width of every residual block.
    block_width: int = 512
    # Dropout probability after each residual block (training only).
    dropout: float = 0.3
    # Hand joints read beside the pose: 0 = cat[bps, R, t], FFHNet's evaluator and the paper's; 12 = the
    # grasp's joints too (its preshape), as the DexDiscriminator reads them.
    joint_inputs: int = 0


@dc.dataclass
class FFHNetConfig:
    """Architecture of the FFHNet cVAE: an encoder (grasp + BPS -> mu, logvar) and a DexGenerator decoder."""

    # The decoder (a DexGenerator); its latent_dim and bps_dim must equal the encoder's.
    generator: GeneratorConfig = dc.field(default_factory=GeneratorConfig)
    # Dimension of the latent space (output of the encoder).
    latent_dim: int = 5
    # Length of the BPS feature vector seen by the encoder.
    bps_dim: int = 4096
    # Hidden width inside the encoder's residual blocks.
    hidden_width: int = 256
    # Output width of the encoder's residual blocks.
    block_width: int = 512
    # Number of hand joints the encoder sees.
    num_joints: int = 12

    def __post_init__(self):
        if isinstance(self.generator, dict):
            self.generator = GeneratorConfig(**self.generator)
        if self.generator.latent_dim != self.latent_dim or self.generator.bps_dim != self.bps_dim:
            raise ValueError(
                "FFHNetConfig: generator.latent_dim/bps_dim "
                f"({self.generator.latent_dim}, {self.generator.bps_dim}) must equal latent_dim/bps_dim "
                f"({self.latent_dim}, {self.bps_dim})"
            )
        if self.generator.slots:
            raise ValueError("FFHNetConfig: the cVAE decoder samples from z; generator.slots must be 0, "
                             f"got {self.generator.slots}")
        if self.generator.num_joints != self.num_joints:
            raise ValueError(
                f"FFHNetConfig: generator.num_joints ({self.generator.num_joints}) must equal "
                f"num_joints ({self.num_joints})"
            )


def init_weights(module: nn.Module) -> None:
    """DexGANGrasp's released initialisation: Linear Xavier-normal (gain 0.02), bias 0; BatchNorm weight N(1, 0.02), bias 0."""
    for child in module.modules():
        if isinstance(child, nn.Linear):
            nn.init.xavier_normal_(child.weight, gain=INIT_GAIN)
            if child.bias is not None:
                nn.init.zeros_(child.bias)
        elif isinstance(child, (nn.BatchNorm1d, nn.LayerNorm)):
            nn.init.normal_(child.weight, mean=1.0, std=INIT_GAIN)
            nn.init.zeros_(child.bias)


class ResBlock(nn.Module):
    """FC(in -> hidden), BN, LeakyReLU(0.2), FC(hidden -> out), BN; shortcut = identity when in == out,
    else LeakyReLU(FC(in -> out)); output LeakyReLU(shortcut + branch). Shapes: (B, in) -> (B, out).
    `normalization` "layer" puts LayerNorm where BN is (GeneratorConfig.normalization)."""

    def __init__(self, in_features: int, out_features: int, hidden_width: int = 256, normalization: str = "batch"):
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.fc1 = nn.Linear(in_features, hidden_width)
        self.bn1 = _norm_layer(hidden_width, normalization)
        self.fc2 = nn.Linear(hidden_width, out_features)
        self.bn2 = _norm_layer(out_features, normalization)
        self.shortcut = None if in_features == out_features else nn.Linear(in_features, out_features)
        self.activation = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        branch = self.bn2(self.fc2(self.activation(self.bn1(self.fc1(x)))))
        shortcut = x if self.shortcut is None else self.activation(self.shortcut(x))
        return self.activation(shortcut + branch)


class GeneratorSample(NamedTuple):
    """Output of `DexGenerator.sample`: M = B * num_samples grasps, cloud-major (row b * num_samples + i)."""

    rotation_6d: torch.Tensor  # (M, 6)
    rotation: torch.Tensor  # (M, 3, 3) R_CG
    translation: torch.Tensor  # (M, 3) p_CG, metres (not pulled back)
    joints: torch.Tensor  # (M, 12) radians
    z: torch.Tensor  # (M, latent_dim) the latents used


class SlotGrasps(NamedTuple):
    """Output of `DexGenerator.slots`: K grasp slots per cloud."""

    rotation_6d: torch.Tensor  # (B, K, 6)
    translation: torch.Tensor  # (B, K, 3) p_CG, metres
    joints: torch.Tensor  # (B, K, J) radians
    existence: torch.Tensor  # (B, K) logits: sigmoid is the slot's probability of holding a lifted grasp


# A set generator samples the slots whose existence probability is at least this (all slots where none is).
SLOT_EXISTENCE_THRESHOLD = 0.5
_SLOT_OUTPUTS = 6 + TRANSLATION_DIM + 1  # rotation_6d, translation, existence; + joints


class DexGenerator(nn.Module):
    """X0 = cat[z, BN(bps)]; x = rb1(X0); x = rb2(cat[X0, x]); heads for joints, 6-D rotation, translation.
    (LayerNorm in place of every BN with `config.normalization` "layer".)

    With `config.slots` K > 0 (a set generator): X0 = BN(bps), the same two blocks, and one head of
    K x (6 + 3 + J + 1) outputs, K grasps per cloud and an existence logit each (`slots`)."""

    def __init__(self, config: GeneratorConfig | None = None):
        super().__init__()
        self.config = config = config or GeneratorConfig()
        input_dim = (0 if config.slots else config.latent_dim) + config.bps_dim
        norm = config.normalization
        self.bn_bps = _norm_layer(config.bps_dim, norm)
        self.rb1 = ResBlock(input_dim, config.block_width, config.hidden_width, norm)
        self.rb2 = ResBlock(input_dim + config.block_width, config.block_width, config.hidden_width, norm)
        if config.slots:
            self.slot_head = nn.Linear(config.block_width, config.slots * (_SLOT_OUTPUTS + config.num_joints))
        else:
            self.joints_head = nn.Linear(config.block_width, config.num_joints)
            self.rotation_head = nn.Linear(config.block_width, 6)
            self.translation_head = nn.Linear(config.block_width, TRANSLATION_DIM)
        init_weights(self)
        if config.slots:
            # PyTorch's default for the slot head: under the 0.02 gain every slot would start on the same
            # grasp and the one-to-one assignment would have nothing to tell them apart by.
            self.slot_head.reset_parameters()

    def slots(self, bps: torch.Tensor) -> SlotGrasps:
        """A set generator's K slots: bps (B, bps_dim) -> SlotGrasps of (B, K, ...) tensors."""
        if not self.config.slots:
            raise ValueError("this DexGenerator has no slots (GeneratorConfig.slots = 0); call it with z")
        x0 = self.bn_bps(bps)
        x = self.rb2(torch.cat((x0, self.rb1(x0)), dim=1))
        out = self.slot_head(x).reshape(bps.shape[0], self.config.slots, -1)
        return SlotGrasps(out[..., 0:6], out[..., 6:9], out[..., 10:], out[..., 9])

    def forward(self, bps: torch.Tensor, z: torch.Tensor):
        """bps (B, bps_dim), z (B, latent_dim) -> rotation_6d (B, 6), translation (B, 3), joints (B, J)."""
        if self.config.slots:
            raise ValueError("a set generator (GeneratorConfig.slots > 0) has no z input: use slots() or sample()")
        x0 = torch.cat((z, self.bn_bps(bps)), dim=1)
        x = self.rb1(x0)
        x = self.rb2(torch.cat((x0, x), dim=1))
        return self.rotation_head(x), self.translation_head(x), self.joints_head(x)

    def forward_many(self, bps: torch.Tensor, z: torch.Tensor):
        """bps (B, bps_dim), z (B, M, latent_dim) -> rotation_6d (B·M, 6), translation (B·M, 3), joints
        (B·M, J), cloud-major (row b·M + m): `forward(bps.repeat_interleave(M, 0), z.reshape(B·M, -1))`
        with the BPS columns of each block's first Linear and shortcut multiplied once per cloud
        instead of once per sample (the training-time form of inference.FastGenerator's saving).

        Outputs agree with `forward` to float rounding in either mode; in training mode the input
        BatchNorm's running variance is updated from B rows instead of B·M copies of them (an unbiased
        factor B/(B-1) instead of B·M/(B·M-1)).
        """
        if self.config.slots:
            raise ValueError("a set generator (GeneratorConfig.slots > 0) has no z input: use slots() or sample()")
        count, samples, latent = z.shape
        if bps.shape[0] != count:
            raise ValueError(f"bps has {bps.shape[0]} rows but z has {count} clouds")
        if self.rb1.shortcut is None or self.rb2.shortcut is None:  # identity shortcut: nothing to split
            return self(bps.repeat_interleave(samples, dim=0), z.reshape(count * samples, latent))
        x_bps = self.bn_bps(bps)  # (B, D)

        def block(rb: ResBlock, previous):
            def linear(layer: nn.Linear):
                weight = layer.weight
                out = F.linear(x_bps, weight[:, latent : latent + x_bps.shape[1]], layer.bias)[:, None, :]
                out = out + F.linear(z, weight[:, :latent])
                if previous is not None:
                    out = out + F.linear(previous, weight[:, latent + x_bps.shape[1] :])
                return out.reshape(count * samples, -1)

            hidden = rb.activation(rb.bn1(linear(rb.fc1)))
            branch = rb.bn2(rb.fc2(hidden))
            return rb.activation(rb.activation(linear(rb.shortcut)) + branch).reshape(count, samples, -1)

        x = block(self.rb2, block(self.rb1, None)).reshape(count * samples, -1)
        return self.rotation_head(x), self.translation_head(x), self.joints_head(x)

    def sample_latent(self, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(count, latent_dim) standard-normal latents on this module's device and dtype."""
        weight = self.rb1.fc1.weight
        return torch.randn(
            count, self.config.latent_dim, generator=generator, device=weight.device, dtype=weight.dtype
        )

    @torch.no_grad()
    def sample(
        self, bps: torch.Tensor, num_samples: int, generator: torch.Generator | None = None
    ) -> GeneratorSample:
        """num_samples grasps per cloud from z ~ N(0, I): bps (bps_dim,) or (B, bps_dim) -> B * num_samples.

        Runs without gradients in the module's current mode: call `.eval()` first for inference (in
        training mode BatchNorm would use the statistics of the repeated batch). `generator` seeds z.

        A set generator (`config.slots` > 0) returns its existing slots (existence probability at or
        above SLOT_EXISTENCE_THRESHOLD; all slots where none is) in a random order drawn by existence
        probability (`draw_slots`): the first samples of a cloud are distinct slots, and past the number
        of existing slots the order repeats (with `config.fill_slots` the other slots come first, by
        probability, then the order repeats). `z` then holds the slot indices, (M, 1) float.
        """
        bps = torch.as_tensor(bps, dtype=self.rb1.fc1.weight.dtype, device=self.rb1.fc1.weight.device)
        if bps.dim() == 1:
            bps = bps.unsqueeze(0)
        if self.config.slots:
            return self._sample_slots(bps, int(num_samples), generator)
        bps_rows = bps.repeat_interleave(int(num_samples), dim=0)
        z = self.sample_latent(bps_rows.shape[0], generator)
        rotation_6d, translation, joints = self(bps_rows, z)
        return GeneratorSample(rotation_6d, rotation_6d_to_matrix(rotation_6d), translation, joints, z)


    def _sample_slots(self, bps: torch.Tensor, num_samples: int, generator) -> GeneratorSample:
        slots = self.slots(bps)
        then = torch.sigmoid(slots.existence.float()) if self.config.fill_slots else None
        index = draw_slots(slot_weights(slots.existence), num_samples, generator, then=then)  # (B, N)
        picked = [gather_slots(value, index) for value in (slots.rotation_6d, slots.translation, slots.joints)]
        rotation_6d, translation, joints = (value.reshape(-1, value.shape[-1]) for value in picked)
        z = index.reshape(-1, 1).to(rotation_6d.dtype)
        return GeneratorSample(rotation_6d, rotation_6d_to_matrix(rotation_6d), translation, joints, z)


def slot_weights(existence: torch.Tensor) -> torch.Tensor:
    """(B, K) existence logits -> (B, K) sampling weights: the probabilities at or above
    SLOT_EXISTENCE_THRESHOLD, the others 0; a row with none above it keeps all its probabilities."""
    probability = torch.sigmoid(existence.float())
    kept = probability >= SLOT_EXISTENCE_THRESHOLD
    kept = kept | ~kept.any(dim=1, keepdim=True)
    # A kept slot whose probability underflowed to 0 still gets a (tiny) weight: `draw_slots` (and the
    # training's torch.multinomial) need at least one positive weight per row.
    return torch.where(kept, probability.clamp_min(1e-12), torch.zeros_like(probability))


def draw_slots(weights: torch.Tensor, count: int, generator: torch.Generator | None = None,
               then: torch.Tensor | None = None) -> torch.Tensor:
    """(B, K) sampling weights (`slot_weights`) -> (B, count) slot indices: each row's slots of positive
    weight in a random order drawn without replacement with probability proportional to the weight
    (Gumbel top-k), repeated in that order when `count` exceeds them. So no slot repeats before every
    existing slot has been drawn, which spares the scene check and the scorer duplicates. With ``then``
    (B, K) (GeneratorConfig.fill_slots: the existence probabilities), the slots of zero weight follow
    those, drawn the same way by ``then``, so every one of the K slots comes once before any repeats."""
    weights = weights.float()
    uniform = torch.rand(weights.shape, generator=generator, device=weights.device).clamp_(1e-12, 1.0 - 1e-7)
    gumbel = -torch.log(-torch.log(uniform))  # within [-3.4, 16.2]
    keys = torch.log(weights) + gumbel  # -inf where w = 0
    existing = (weights > 0).sum(dim=1, keepdim=True)  # >= 1 per row (slot_weights keeps one at least)
    if then is not None:
        # The others after every one of positive weight: their keys (log w >= -69 + Gumbel) sit 1000 lower
        # than any positive weight's (log w >= -28 + Gumbel).
        later = torch.log(then.float().clamp_min(1e-30)) + gumbel - 1000.0
        keys = torch.where(weights > 0, keys, later)
        existing = torch.full_like(existing, weights.shape[1])
    order = torch.argsort(keys, dim=1, descending=True)
    positions = torch.arange(int(count), device=weights.device).unsqueeze(0) % existing
    return torch.gather(order, 1, positions)


def gather_slots(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, K, D), index (B, N) slot numbers -> (B, N, D)."""
    return torch.gather(values, 1, index.unsqueeze(-1).expand(-1, -1, values.shape[-1]))


class DexDiscriminator(nn.Module):
    """X0 = BN(cat[bps, R9, t, joints]); x = rb1(X0); x = rb2(cat[X0, x]); Linear -> one logit."""

    def __init__(self, config: DiscriminatorConfig | None = None):
        super().__init__()
        self.config = config = config or DiscriminatorConfig()
        input_dim = config.bps_dim + ROTATION_MATRIX_DIM + TRANSLATION_DIM + config.num_joints
        self.bn_input = nn.BatchNorm1d(input_dim)
        self.rb1 = ResBlock(input_dim, config.block_width, config.hidden_width)
        self.rb2 = ResBlock(input_dim + config.block_width, config.block_width, config.hidden_width)
        self.output = nn.Linear(config.block_width, 1)
        init_weights(self)

    def forward(self, bps, rotation, translation, joints) -> torch.Tensor:
        """bps (B, bps_dim), rotation (B, 9) or (B, 3, 3), translation (B, 3), joints (B, J) -> logits (B,)."""
        rotation = rotation.reshape(rotation.shape[0], ROTATION_MATRIX_DIM)
        x0 = self.bn_input(torch.cat((bps, rotation, translation, joints), dim=1))
        x = self.rb1(x0)
        x = self.rb2(torch.cat((x0, x), dim=1))
        return self.output(x).squeeze(-1)


class DexEvaluator(nn.Module):
    """X0 = BN(cat[bps, R9, t(, joints)]); rb1, dropout, rb2(cat[X0, x]), dropout, rb3(cat[X0, x]), dropout,
    Linear. The joints are part of X0 only with `EvaluatorConfig.joint_inputs`."""

    def __init__(self, config: EvaluatorConfig | None = None):
        super().__init__()
        self.config = config = config or EvaluatorConfig()
        if config.joint_inputs not in (0, NUM_JOINTS):
            raise ValueError(f"EvaluatorConfig.joint_inputs must be 0 (the pose alone) or {NUM_JOINTS} (the hand's "
                             f"joints too), got {config.joint_inputs}")
        input_dim = config.bps_dim + ROTATION_MATRIX_DIM + TRANSLATION_DIM + config.joint_inputs
        self.bn_input = nn.BatchNorm1d(input_dim)
        self.rb1 = ResBlock(input_dim, config.block_width, config.hidden_width)
        self.rb2 = ResBlock(input_dim + config.block_width, config.block_width, config.hidden_width)
        self.rb3 = ResBlock(input_dim + config.block_width, config.block_width, config.hidden_width)
        self.dropout = nn.Dropout(config.dropout)
        self.output = nn.Linear(config.block_width, 1)
        init_weights(self)

    def forward(self, bps, rotation, translation, joints=None) -> torch.Tensor:
        """bps (B, bps_dim), rotation (B, 9) or (B, 3, 3), translation (B, 3), joints (B, J) -> logits (B,).
        The joints are ignored unless the config reads them; then they are required."""
        rotation = rotation.reshape(rotation.shape[0], ROTATION_MATRIX_DIM)
        x0 = self.bn_input(torch.cat((bps, rotation, translation, *self.joint_columns(joints)), dim=1))
        x = self.dropout(self.rb1(x0))
        x = self.dropout(self.rb2(torch.cat((x0, x), dim=1)))
        x = self.dropout(self.rb3(torch.cat((x0, x), dim=1)))
        return self.output(x).squeeze(-1)

    def joint_columns(self, joints) -> tuple:
        """() for an evaluator of the pose alone, else (joints,) checked against `joint_inputs`."""
        return evaluator_joint_columns(joints, self.config.joint_inputs)


def evaluator_joint_columns(joints, joint_inputs: int) -> tuple:
    """The joints an evaluator with `joint_inputs` reads: () when 0, else (joints,) after checking their
    width (ValueError naming it); the folded inference path shares it."""
    if not joint_inputs:
        return ()
    if joints is None or joints.shape[-1] != joint_inputs:
        got = "none" if joints is None else joints.shape[-1]
        raise ValueError(f"this evaluator reads {joint_inputs} hand joints beside the pose (joint_inputs); got {got}")
    return (joints,)


class FFHEncoder(nn.Module):
    """X0 = BN(cat[bps, R9, t, joints]); x = rb1(X0); x = rb2(cat[X0, x]); mu, logvar = Linear(x) each."""

    def __init__(self, config: FFHNetConfig):
        super().__init__()
        input_dim = config.bps_dim + ROTATION_MATRIX_DIM + TRANSLATION_DIM + config.num_joints
        self.bn_input = nn.BatchNorm1d(input_dim)
        self.rb1 = ResBlock(input_dim, config.block_width, config.hidden_width)
        self.rb2 = ResBlock(input_dim + config.block_width, config.block_width, config.hidden_width)
        self.mu_head = nn.Linear(config.block_width, config.latent_dim)
        self.logvar_head = nn.Linear(config.block_width, config.latent_dim)

    def forward(self, bps, rotation, translation, joints):
        """-> mu (B, latent_dim), logvar (B, latent_dim)."""
        rotation = rotation.reshape(rotation.shape[0], ROTATION_MATRIX_DIM)
        x0 = self.bn_input(torch.cat((bps, rotation, translation, joints), dim=1))
        x = self.rb1(x0)
        x = self.rb2(torch.cat((x0, x), dim=1))
        return self.mu_head(x), self.logvar_head(x)


class FFHGenerator(nn.Module):
    """FFHNet's cVAE: `encoder` (grasp + BPS -> mu, logvar), z = mu + exp(logvar / 2)·eps, `decoder` (DexGenerator).

    At inference only the decoder is used (`decoder.sample`), exactly like the DexGenerator.
    """

    def __init__(self, config: FFHNetConfig | None = None):
        super().__init__()
        self.config = config = config or FFHNetConfig()
        self.encoder = FFHEncoder(config)
        self.decoder = DexGenerator(config.generator)
        init_weights(self)

    def forward(self, bps, rotation, translation, joints, generator: torch.Generator | None = None):
        """-> rotation_6d (B, 6), translation (B, 3), joints (B, J), mu (B, latent), logvar (B, latent)."""
        mu, logvar = self.encoder(bps, rotation, translation, joints)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        z = mu + torch.exp(0.5 * logvar) * eps
        rotation_6d, translation_out, joints_out = self.decoder(bps, z)
        return rotation_6d, translation_out, joints_out, mu, logvar

    def sample(self, bps, num_samples: int, generator: torch.Generator | None = None) -> GeneratorSample:
        """Decoder samples from the prior z ~ N(0, I); see `DexGenerator.sample`."""
        return self.decoder.sample(bps, num_samples, generator)


def parameter_count(module: nn.Module) -> int:
    """Number of trainable parameters (BatchNorm running statistics are buffers, not counted)."""
    return sum(parameter.numel() for parameter in module.parameters() if parameter.requires_grad)
