"""Real-time grasp generation and scoring on a CPU, and the `GraspModel` inference API.

Why it is fast: the BPS vector is the same for all N samples of one cloud. At inference every
BatchNorm is a fixed affine map, so the input BatchNorm folds into the first Linear of each residual
block that sees X0, and the BatchNorm after a Linear folds into that Linear. The part of each X0-block's
first Linear and shortcut Linear that multiplies the BPS is then computed once per cloud (a 4096-wide
matrix-vector product) and broadcast; per sample only the latent / grasp columns (5 or 12) and the
previous block's output (512) are multiplied. That removes about 90 % of the multiply-adds of a naive
batched forward, and the results agree with ``module.eval()`` to float32 rounding (tested to 1e-5).
Per block and sample batch: one GEMM on [x_prev, per-sample] for fc1 + shortcut (oneDNN's fused
GEMM + bias + LeakyReLU with a prepacked weight when one cloud is given, else MKL addmm), and one
fc2 GEMM accumulated onto the shortcut, written straight into the next block's input buffer.

Tensor contract (N samples of one cloud, or B clouds with N each, cloud-major rows b * N + i):

    FastGenerator.forward   bps (4096,) or (B, 4096), z (B·N, 5) -> rotation_6d, translation, joints
    FastGenerator.sample    bps, num_samples, generator -> GeneratorSample (same z draws as DexGenerator.sample)
    FastEvaluator.forward   bps (4096,) or (B, 4096), rotation (B·N, 9 | 3, 3), translation (B·N, 3) -> logits
    FastDiscriminator       as the evaluator, plus joints (B·N, 12)

`GraspSampler` is the one inference path every caller uses (GraspModel and `dexdrake generate`,
evaluate's MethodSuite, the Drake systems GraspGenerator and GraspRanker): encode -> sample -> pull
back -> score, on the folded path where the network folds and as the plain module otherwise. It works
in the centroid frame of the cloud (bps.centroid_frame: camera axes, origin at the centroid) and
`generate` also returns the grasps in the caller's frame F of the input cloud.
"""

from __future__ import annotations

import copy
import dataclasses as dc
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from dexdrake.errors import DexdrakeError
from dexdrake.learning import bps as bps_module
from dexdrake.learning import checkpoints, networks
from dexdrake.learning.grasps import MAX_GRASPS_PER_CLOUD, GraspCandidates
from dexdrake.learning.rotations import rotation_6d_to_matrix
from dexdrake.paths import EVALUATOR_SUBDIR, GENERATOR_SUBDIR, pretrained_dir

# The paper pulls each generated palm back along its approach axis (+x of the grasp frame) by this (m);
# its data holds palm poses after closing. Checkpoints trained by dexdrake record their own distance
# (metadata "pull_back_distance", 0: our data holds the poses where closing starts); see
# `pull_back_distance_of`.
PULL_BACK_DISTANCE = 0.025


def _bn_affine(bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, shift) in float64 with bn(x) == scale * x + shift in eval mode."""
    if bn.running_mean is None or bn.running_var is None:
        raise ValueError("the fast path needs BatchNorm layers that track running statistics")
    mean, var = bn.running_mean.double(), bn.running_var.double()
    weight = bn.weight.double() if bn.weight is not None else torch.ones_like(mean)
    bias = bn.bias.double() if bn.bias is not None else torch.zeros_like(mean)
    scale = weight / torch.sqrt(var + bn.eps)
    return scale, bias - mean * scale


def _fold_linear_bn(linear: nn.Linear, bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight, bias) in float64 of bn(linear(x)) in eval mode."""
    scale, shift = _bn_affine(bn)
    weight = linear.weight.double() * scale[:, None]
    bias = linear.bias.double() if linear.bias is not None else torch.zeros_like(shift)
    return weight, bias * scale + shift


class _FoldedX0Block(nn.Module):
    """A ResBlock whose input is [X0, x_prev] with X0 = s0 ⊙ raw0 + c0 and raw0 holding BPS and per-sample columns.

    The X0 part of [fc1 + bn1 | shortcut] (H + 1 + O outputs, with the constant unit) is handed to `_FastStack` as `x0_parts`: the
    BPS weight (H + 1 + O, bps_dim), the constant (H + 1 + O,). Kept here as
    buffers (float32): `input_weight_t` ((X + P) or P, H + 1 + O), the rows for [x_prev, per-sample] (one
    GEMM serves fc1 and the shortcut, and the previous output and the per-sample columns together), and
    `fc2_weight_t` (H + 1, O) with bn2 folded in and fc2's bias as the row of a constant hidden unit
    (pre-activation 1, so LeakyReLU passes it unchanged). H = hidden width, O = block output width.
    """

    def __init__(self, block: networks.ResBlock, x0_scale, x0_shift, bps_columns, per_sample_columns, previous_dim):
        super().__init__()
        if block.shortcut is None:
            raise ValueError(
                "the fast path needs a Linear shortcut in blocks that see X0 (input width == block width); "
                "choose a block_width different from the input width"
            )
        x0_dim = x0_scale.shape[0]
        if block.in_features != x0_dim + previous_dim:
            raise ValueError(f"block input {block.in_features} != X0 {x0_dim} + previous {previous_dim}")
        fc1_weight, fc1_bias = _fold_linear_bn(block.fc1, block.bn1)
        shortcut_weight = block.shortcut.weight.double()
        shortcut_bias = block.shortcut.bias.double()
        fc2_weight, fc2_bias = _fold_linear_bn(block.fc2, block.bn2)
        # one extra hidden unit with constant pre-activation 1 (LeakyReLU(1) = 1) carries fc2's bias
        # through the fc2 GEMM, which saves a pass over the activations
        zero_row = torch.zeros_like(fc1_weight[:1])
        weight = torch.cat((fc1_weight, zero_row, shortcut_weight))  # (H + 1 + O, in)
        bias = torch.cat((fc1_bias, torch.ones_like(fc1_bias[:1]), shortcut_bias))
        x0_weight = weight[:, :x0_dim] * x0_scale[None, :]
        constant = bias + weight[:, :x0_dim] @ x0_shift
        per_sample_weight_t = x0_weight[:, per_sample_columns].t()
        self.hidden_width = fc1_weight.shape[0] + 1  # including the constant unit
        self.out_width = block.out_features
        self.x0_parts = (x0_weight[:, bps_columns].float(), constant.float())
        input_weight_t = torch.cat((weight[:, x0_dim:].t(), per_sample_weight_t)) if previous_dim else per_sample_weight_t
        self.register_buffer("input_weight_t", input_weight_t.float().contiguous())
        self.register_buffer("fc2_weight_t", torch.cat((fc2_weight.t(), fc2_bias[None, :])).float().contiguous())
        # oneDNN's fused GEMM + bias + LeakyReLU with a prepacked weight (CPU, float32): about 10 % faster
        # than MKL's addmm followed by an in-place LeakyReLU on this GEMM. Not a buffer (opaque layout).
        self._packed_input_weight = _pack_for_onednn(self.input_weight_t)

    def forward(self, cloud_term: torch.Tensor, block_input: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """cloud_term (1 | M, H + 1 + O); block_input (M, X + P) = [x_prev, per-sample] (or (M, P)); writes out (M, O).

        `out` may be a strided view (the first O columns of the next block's input buffer).
        """
        packed = self._packed_input_weight
        if packed is not None and cloud_term.shape[0] == 1 and block_input.device.type == "cpu" and block_input.dtype == torch.float32:
            pre = torch.ops.mkldnn._linear_pointwise(block_input, packed, cloud_term[0], "leaky_relu", [networks.LEAKY_SLOPE], "")
        else:
            pre = torch.addmm(cloud_term, block_input, self.input_weight_t)
            F.leaky_relu(pre, networks.LEAKY_SLOPE, inplace=True)  # branch hidden and shortcut alike
        shortcut = pre[:, self.hidden_width :]
        torch.addmm(shortcut, pre[:, : self.hidden_width], self.fc2_weight_t, out=out)  # shortcut + branch (+ bias)
        return F.leaky_relu(out, networks.LEAKY_SLOPE, inplace=True)


def _pack_for_onednn(weight_t: torch.Tensor):
    """oneDNN-prepacked copy of a (in, out) float32 CPU weight for `mkldnn._linear_pointwise`, or None.

    None where oneDNN or that (internal) operator is missing, or where its fused result does not match
    addmm + LeakyReLU on a probe input; callers then use the addmm path.
    """
    try:
        if weight_t.device.type != "cpu" or weight_t.dtype != torch.float32 or not torch.backends.mkldnn.is_available():
            return None
        with torch.inference_mode():
            weight = weight_t.t().contiguous()
            packed = torch.ops.mkldnn._reorder_linear_weight(weight, 1024)
            probe = torch.linspace(-1.0, 1.0, 7 * weight.shape[1]).reshape(7, weight.shape[1])
            bias = torch.linspace(-0.5, 0.5, weight.shape[0])
            fused = torch.ops.mkldnn._linear_pointwise(probe, packed, bias, "leaky_relu", [networks.LEAKY_SLOPE], "")
            expected = F.leaky_relu(torch.addmm(bias, probe, weight_t), networks.LEAKY_SLOPE)
            scale = float(expected.abs().max()) + 1e-30
            if fused.shape != expected.shape or float((fused - expected).abs().max()) > 1e-5 * scale:
                return None
        return packed
    except (AttributeError, RuntimeError):
        return None


def _as_bps_rows(bps, dtype, device) -> torch.Tensor:
    bps = torch.as_tensor(bps, dtype=dtype, device=device)
    return bps.unsqueeze(0) if bps.dim() == 1 else bps


def _expand_cloud_terms(term: torch.Tensor, rows: int) -> torch.Tensor:
    """(B, W) per-cloud terms -> broadcastable to (rows, W), cloud-major."""
    clouds = term.shape[0]
    if clouds == 1:
        return term
    if rows % clouds:
        raise ValueError(f"{rows} rows cannot be split evenly over {clouds} clouds")
    return term.repeat_interleave(rows // clouds, dim=0)


PRECISIONS = ("auto", "float32", "bfloat16")


def bfloat16_is_fast() -> bool:
    """True where this CPU multiplies bfloat16 matrices in hardware (Intel AMX tiles), several times
    faster than float32; there "auto" precision runs the per-sample products in bfloat16."""
    probe = getattr(torch.cpu, "_is_amx_tile_supported", None)
    try:
        return bool(probe()) if probe is not None else False
    except RuntimeError:
        return False


def resolve_precision(precision: str, device="cpu") -> torch.dtype:
    """"float32" | "bfloat16" | "auto" -> the dtype of the per-sample products ("auto": bfloat16 on a CPU
    with AMX, else float32; float32 on every other device)."""
    if precision not in PRECISIONS:
        raise DexdrakeError(f"unknown inference precision {precision!r}; use one of {', '.join(PRECISIONS)}")
    if precision == "auto":
        return torch.bfloat16 if torch.device(device).type == "cpu" and bfloat16_is_fast() else torch.float32
    return torch.float32 if precision == "float32" else torch.bfloat16


class _FastStack(nn.Module):
    """Shared machinery: a chain of X0-blocks, each after the first also seeing the previous output.

    All blocks' per-cloud terms come from one (B, bps_dim) x (bps_dim, sum W) product, always in float32.
    Per sample, block k runs one GEMM on [x_prev, per-sample] (the per-cloud terms as its bias) for fc1
    and the shortcut, and one for fc2 that accumulates onto the shortcut and writes straight into the
    next block's input. `precision` sets the dtype of those per-sample GEMMs and activations
    (`resolve_precision`): float32 agrees with the module to float32 rounding; bfloat16 (float32
    accumulation) is about 3x faster on AMX CPUs and moves logits and grasp outputs by about 1 % of
    their spread (tests/test_learning_core.py measures it). The output heads run in float32.
    """

    def __init__(self, blocks, x0_scale, x0_shift, bps_columns, per_sample_columns, precision: str = "float32"):
        super().__init__()
        folded = []
        previous_dim = 0
        for block in blocks:
            folded.append(_FoldedX0Block(block, x0_scale, x0_shift, bps_columns, per_sample_columns, previous_dim))
            previous_dim = block.out_features
        self.blocks = nn.ModuleList(folded)
        self.bps_dim = len(bps_columns)
        self.per_sample_dim = len(per_sample_columns)
        parts = [block.x0_parts for block in folded]
        for block in folded:
            del block.x0_parts
        widths = [constant.shape[0] for _, constant in parts]
        self.offsets = [sum(widths[:index]) for index in range(len(widths) + 1)]
        self.register_buffer("all_bps_weight_t", torch.cat([p[0] for p in parts]).t().contiguous())
        self.register_buffer("all_constant", torch.cat([p[1] for p in parts]).contiguous())
        self.compute_dtype = resolve_precision(precision, self.all_constant.device)
        if self.compute_dtype != torch.float32:
            for block in folded:
                block.input_weight_t = block.input_weight_t.to(self.compute_dtype)
                block.fc2_weight_t = block.fc2_weight_t.to(self.compute_dtype)
                block._packed_input_weight = None

    @property
    def precision(self) -> str:
        """"float32" or "bfloat16": the dtype the per-sample products run in."""
        return "bfloat16" if self.compute_dtype == torch.bfloat16 else "float32"

    @torch.inference_mode()
    def cloud_terms(self, bps_rows: torch.Tensor) -> torch.Tensor:
        """(B, sum W) per-cloud terms of all blocks; reuse them for any number of samples of these clouds."""
        if bps_rows.shape[-1] != self.bps_dim:
            raise ValueError(f"bps has {bps_rows.shape[-1]} features, the network expects {self.bps_dim}")
        return torch.addmm(self.all_constant, bps_rows, self.all_bps_weight_t)

    def new_input(self, rows: int, device) -> torch.Tensor:
        """(rows, O + P) buffer [x_prev, per-sample] in the compute dtype; callers may write the per-sample
        part, `[:, O:]`, in place."""
        return torch.empty(rows, self.blocks[0].out_width + self.per_sample_dim, dtype=self.compute_dtype, device=device)

    def run_blocks(self, terms: torch.Tensor, per_sample: torch.Tensor, buffer: torch.Tensor | None = None) -> torch.Tensor:
        """terms (B, sum W), per_sample (M, P) -> last block output (M, O) in the compute dtype, possibly a
        strided view.

        `buffer`: a `new_input(M)` whose per-sample columns already hold `per_sample` (saves one copy).
        """
        if per_sample.shape[1] != self.per_sample_dim:
            raise ValueError(f"expected {self.per_sample_dim} per-sample features, got {per_sample.shape[1]}")
        per_sample = per_sample.to(self.compute_dtype)
        terms = terms.to(self.compute_dtype)
        rows = per_sample.shape[0]
        block_input = per_sample
        for index, block in enumerate(self.blocks):
            cloud_term = _expand_cloud_terms(terms[:, self.offsets[index] : self.offsets[index + 1]], rows)
            if buffer is None or buffer.shape[1] != block.out_width + self.per_sample_dim:
                buffer = torch.empty(rows, block.out_width + self.per_sample_dim, dtype=per_sample.dtype, device=per_sample.device)
                buffer[:, block.out_width :] = per_sample
            out = buffer[:, : block.out_width]
            # safe when block_input is this buffer: the block reads its input in its first GEMM only
            block(cloud_term, block_input, out)
            block_input = buffer
        return out


class FastGenerator(_FastStack):
    """Inference-only DexGenerator with folded BatchNorms and per-cloud BPS terms (float32). Built from a DexGenerator (or an FFHGenerator, whose decoder is used); later changes to the source
    module are not seen: rebuild after training.
    """

    def __init__(self, module: nn.Module, precision: str = "float32"):
        # m; read before an FFHNet is replaced by its decoder (the metadata is the checkpoint's)
        pull_back_distance = pull_back_distance_of(module)
        if isinstance(module, networks.FFHGenerator):
            module = module.decoder
        if not isinstance(module, networks.DexGenerator):
            raise TypeError(f"FastGenerator needs a DexGenerator, got {type(module).__name__}")
        config = module.config
        if config.slots:
            raise ValueError("FastGenerator folds the z-conditioned generator; a set generator (slots) runs "
                             "once per cloud as the plain module")
        if config.normalization != "batch":
            raise ValueError(f"FastGenerator folds BatchNorm; a generator with {config.normalization!r} "
                             "normalisation runs as the plain module (GraspModel does so)")
        bps_scale, bps_shift = _bn_affine(module.bn_bps)
        latent = config.latent_dim
        x0_scale = torch.cat((torch.ones(latent, dtype=torch.float64, device=bps_scale.device), bps_scale))
        x0_shift = torch.cat((torch.zeros(latent, dtype=torch.float64, device=bps_shift.device), bps_shift))
        per_sample_columns = list(range(latent))
        bps_columns = list(range(latent, latent + config.bps_dim))
        with torch.no_grad():
            super().__init__([module.rb1, module.rb2], x0_scale, x0_shift, bps_columns, per_sample_columns, precision)
            heads = (module.rotation_head, module.translation_head, module.joints_head)
            self.register_buffer("head_weight_t", torch.cat([h.weight for h in heads]).t().float().contiguous())
            self.register_buffer("head_bias", torch.cat([h.bias for h in heads]).float().contiguous())
        self.config = config
        # The pull-back (m) the grasps of this generator's checkpoint get before execution.
        self.pull_back_distance = pull_back_distance

    @torch.inference_mode()
    def forward(self, bps, z: torch.Tensor, terms=None):
        """bps (bps_dim,) or (B, bps_dim), z (B·N, latent) -> rotation_6d (B·N, 6), translation (B·N, 3), joints."""
        z = torch.as_tensor(z, dtype=self.head_bias.dtype, device=self.head_bias.device)
        if terms is None:
            terms = self.cloud_terms(_as_bps_rows(bps, z.dtype, z.device))
        x = self.run_blocks(terms, z)
        heads = torch.addmm(self.head_bias, x.to(self.head_bias.dtype), self.head_weight_t)
        return heads[:, 0:6], heads[:, 6:9], heads[:, 9:]

    @torch.inference_mode()
    def sample(self, bps, num_samples: int, generator: torch.Generator | None = None) -> networks.GeneratorSample:
        """Like `DexGenerator.sample` (identical z draws for the same torch.Generator state)."""
        dtype, device = self.head_bias.dtype, self.head_bias.device
        bps_rows = _as_bps_rows(bps, dtype, device)
        count = bps_rows.shape[0] * int(num_samples)
        z = torch.randn(count, self.config.latent_dim, generator=generator, device=device, dtype=torch.float32)
        rotation_6d, translation, joints = self.forward(bps_rows, z)
        return networks.GeneratorSample(rotation_6d, rotation_6d_to_matrix(rotation_6d), translation, joints, z)


class FastEvaluator(_FastStack):
    """Inference-only DexEvaluator (dropout off, BatchNorms folded, per-cloud BPS terms), float32."""

    def __init__(self, module: networks.DexEvaluator, precision: str = "float32"):
        if not isinstance(module, networks.DexEvaluator):
            raise TypeError(f"FastEvaluator needs a DexEvaluator, got {type(module).__name__}")
        joint_inputs = module.config.joint_inputs
        self._init_from(module, [module.rb1, module.rb2, module.rb3], per_sample_dim=12 + joint_inputs,
                        precision=precision)
        # Hand joints read beside the pose (EvaluatorConfig.joint_inputs; 0: the pose alone).
        self.joint_inputs = joint_inputs

    def _init_from(self, module, blocks, per_sample_dim: int, precision: str):
        config = module.config
        x0_scale, x0_shift = _bn_affine(module.bn_input)
        bps_columns = list(range(config.bps_dim))
        per_sample_columns = list(range(config.bps_dim, config.bps_dim + per_sample_dim))
        with torch.no_grad():
            super().__init__(blocks, x0_scale, x0_shift, bps_columns, per_sample_columns, precision)
            self.register_buffer("output_weight_t", module.output.weight.t().float().contiguous())
            self.register_buffer("output_bias", module.output.bias.float().contiguous())
        self.config = config

    def _logits(self, bps, per_sample, buffer=None):
        terms = self.cloud_terms(_as_bps_rows(bps, self.output_bias.dtype, per_sample.device))
        x = self.run_blocks(terms, per_sample, buffer)
        return torch.addmm(self.output_bias, x.to(self.output_bias.dtype), self.output_weight_t).squeeze(-1)

    @torch.inference_mode()
    def forward(self, bps, rotation, translation, joints=None) -> torch.Tensor:
        """bps (bps_dim,) or (B, bps_dim), rotation (M, 9) or (M, 3, 3), translation (M, 3), joints (M, J)
        -> logits (M,). The joints are ignored unless the evaluator reads them (joint_inputs)."""
        dtype, device = self.output_bias.dtype, self.output_bias.device
        rotation = torch.as_tensor(rotation, dtype=dtype, device=device)
        translation = torch.as_tensor(translation, dtype=dtype, device=device)
        rows = rotation.shape[0]
        buffer = self.new_input(rows, device)
        width = self.blocks[0].out_width
        buffer[:, width : width + 9] = rotation.reshape(rows, 9)
        buffer[:, width + 9 : width + 12] = translation
        for columns in networks.evaluator_joint_columns(joints, self.joint_inputs):
            buffer[:, width + 12 :] = torch.as_tensor(columns, dtype=dtype, device=device)
        return self._logits(bps, buffer[:, width:], buffer)


class FastDiscriminator(FastEvaluator):
    """Inference-only DexDiscriminator (to use it as a grasp filter, as the paper's ablation does)."""

    def __init__(self, module: networks.DexDiscriminator, precision: str = "float32"):
        if not isinstance(module, networks.DexDiscriminator):
            raise TypeError(f"FastDiscriminator needs a DexDiscriminator, got {type(module).__name__}")
        self._init_from(module, [module.rb1, module.rb2], per_sample_dim=12 + module.config.num_joints, precision=precision)

    @torch.inference_mode()
    def forward(self, bps, rotation, translation, joints) -> torch.Tensor:
        """bps, rotation (M, 9 | 3, 3), translation (M, 3), joints (M, J) -> logits (M,)."""
        dtype, device = self.output_bias.dtype, self.output_bias.device
        rotation = torch.as_tensor(rotation, dtype=dtype, device=device)
        translation = torch.as_tensor(translation, dtype=dtype, device=device)
        joints = torch.as_tensor(joints, dtype=dtype, device=device)
        per_sample = torch.cat((rotation.reshape(rotation.shape[0], 9), translation, joints), dim=1)
        return self._logits(bps, per_sample)


def pull_back_distance_of(module) -> float:
    """The pull-back (m) a generator's grasps get before execution: its checkpoint's metadata
    "pull_back_distance" (dexdrake train writes dataset.GRASP_PULL_BACK_DISTANCE, 0 m), else, for a
    module without that record, the paper's PULL_BACK_DISTANCE (2.5 cm)."""
    metadata = getattr(module, "checkpoint_metadata", None) or {}
    value = metadata.get("pull_back_distance")
    return PULL_BACK_DISTANCE if value is None else float(value)


def pull_back(rotations, translations, distance: float = PULL_BACK_DISTANCE):
    """t <- t - R·[distance, 0, 0]: move each palm back along its approach axis (+x of G). Works on torch or numpy."""
    return translations - distance * rotations[..., :, 0]


@dc.dataclass(frozen=True)
class GenerationResult:
    """Grasps for one cloud, in its centroid frame and in the caller's frame F (same order, same scores).

    `X_F_Centroid` (4, 4) is the centroid frame in F (identity when the input was a BPS vector);
    `bps` (bps_dim,) float32 the features used.
    """

    grasps_centroid: GraspCandidates
    grasps: GraspCandidates
    X_F_Centroid: np.ndarray
    bps: np.ndarray

    def __len__(self) -> int:
        return len(self.grasps)

    def filter(self, threshold: float | None = None, top_k: int | None = None) -> "GenerationResult":
        """Keep grasps with score >= threshold, best first, at most top_k; both frames alike."""
        scores = self.grasps_centroid.scores
        index = np.argsort(np.where(np.isnan(scores), -np.inf, -scores), kind="stable")
        if threshold is not None:
            index = index[scores[index] >= threshold]
        if top_k is not None:
            index = index[: max(int(top_k), 0)]
        return dc.replace(self, grasps_centroid=self.grasps_centroid[index], grasps=self.grasps[index])


GENERATOR_KINDS = ("generator", "ffhnet")
SCORER_KINDS = ("evaluator", "discriminator")


def _load_network(source, kind: str | None, kinds: tuple[str, ...], device) -> nn.Module:
    """The module `source` (moved to `device`, in eval mode) or the network in checkpoint folder `source`
    (of kind `kind` when given, one of `kinds`)."""
    if isinstance(source, nn.Module):
        return source.to(device).eval()
    if kind is not None and kind not in kinds:
        raise ValueError(f"kind {kind!r} is not one of {kinds}")
    return checkpoints.load(source, expected_kind=kind, device=device)  # any kind: the caller checks the type


def _folded_or_none(fast_class, module, precision: str):
    """`fast_class(module, precision)`, or None where the network cannot be folded (its constructor's
    ValueError: LayerNorm, an identity shortcut in an X0-block, BatchNorm without running statistics)."""
    try:
        with torch.no_grad():  # local: a global switch would leak into the caller's training
            return fast_class(module, precision)
    except ValueError:
        return None


def _torch_generator(seed: int | None, device) -> torch.Generator:
    """A torch.Generator on `device` seeded with `seed` (None: a random seed)."""
    generator = torch.Generator(device=device)
    if seed is None:
        generator.seed()
    else:
        generator.manual_seed(int(seed))
    return generator


class GraspSampler:
    """The one inference path: encode a cloud -> sample N grasps -> pull back -> score.

    Every caller goes through it: `GraspModel` (the library API and `dexdrake generate`), evaluate's
    `MethodSuite`, and the Drake systems `GraspGenerator` and `GraspRanker`.

    generator: a DexGenerator, an FFHGenerator (its cVAE decoder samples from the prior), or the
    checkpoint folder of one ("generator" or "ffhnet"; `generator_kind` demands one of them); None for
    a scorer-only sampler. scorer: a DexEvaluator or DexDiscriminator, or its checkpoint folder
    ("evaluator" or "discriminator"; `scorer_kind` demands one); None for an unscored sampler.
    `fast`: run each network on the folded per-cloud path (`FastGenerator` / `FastEvaluator` /
    `FastDiscriminator`) where it can be folded, else as the plain module in eval mode (a LayerNorm
    generator, GeneratorConfig.normalization "layer", always runs as the module); `fast=False` runs
    all as modules. `pull_back_distance` (m): None takes the generator checkpoint's own
    (`pull_back_distance_of`). `precision` of the folded path's per-sample products (`_FastStack`).

    Tensor contract (one cloud; N samples; frames in the names):

        encode    points_F (P, 3) m                      -> bps (D,) float32, X_F_Centroid (4, 4)
        sample    bps (D,), N, seed                      -> GraspCandidates (N) in "centroid", pulled back, scores NaN
        scores    bps (D,), GraspCandidates in centroid  -> (N,) float32 probabilities in [0, 1]
        generate  cloud (P, 3) in F | bps (D,), N, seed  -> GenerationResult (centroid frame and F)

    The same seed gives the same latents z on every path (`FastGenerator.sample` draws as
    `DexGenerator.sample`), so the fast and plain paths agree to float32 rounding.
    """

    def __init__(self, generator=None, scorer=None, *, device="cpu", fast: bool = True,
                 pull_back_distance: float | None = None, precision: str = "auto",
                 generator_kind: str | None = None, scorer_kind: str | None = None):
        self.device = torch.device(device)
        resolve_precision(precision, self.device)  # a DexdrakeError for an unknown name, before any loading
        self.fast = bool(fast)
        self.precision = precision
        self.generator_module = self.fast_generator = None
        self.scorer_module = self.fast_scorer = None
        self.pull_back_distance = None
        if generator is None and scorer is None:
            raise DexdrakeError("a GraspSampler needs a generator, a scorer or both")
        if generator is not None:
            module = _load_network(generator, generator_kind, GENERATOR_KINDS, self.device)
            if pull_back_distance is None:  # read before an FFHNet is replaced by its decoder
                pull_back_distance = pull_back_distance_of(module)
            if isinstance(module, networks.FFHGenerator):
                module = module.decoder
            if not isinstance(module, networks.DexGenerator):
                raise DexdrakeError(f"the generator checkpoint holds a {type(module).__name__}, not a generator")
            self.generator_module = module
            self.pull_back_distance = float(pull_back_distance)
            if fast:
                self.fast_generator = _folded_or_none(FastGenerator, module, precision)
        if scorer is not None:
            module = _load_network(scorer, scorer_kind, SCORER_KINDS, self.device)
            if not isinstance(module, (networks.DexEvaluator, networks.DexDiscriminator)):
                raise DexdrakeError(f"the scorer is a {type(module).__name__}, not a DexEvaluator or DexDiscriminator")
            self.scorer_module = module
            if fast:
                fast_class = FastDiscriminator if isinstance(module, networks.DexDiscriminator) else FastEvaluator
                self.fast_scorer = _folded_or_none(fast_class, module, precision)
        dims = {m.config.bps_dim for m in (self.generator_module, self.scorer_module) if m is not None}
        if len(dims) > 1:
            raise DexdrakeError(
                f"generator (bps_dim {self.generator_module.config.bps_dim}) and scorer "
                f"(bps_dim {self.scorer_module.config.bps_dim}) expect different BPS sizes"
            )
        self.bps_dim = dims.pop()
        self.basis = bps_module.basis_of_size(self.bps_dim)

    @property
    def has_generator(self) -> bool:
        return self.generator_module is not None

    @property
    def has_scorer(self) -> bool:
        return self.scorer_module is not None

    def with_scorer(self, other: "GraspSampler | None") -> "GraspSampler":
        """This sampler's generator with `other`'s scorer (None: no scorer); shares the loaded networks."""
        combined = copy.copy(self)
        combined.scorer_module = other.scorer_module if other is not None else None
        combined.fast_scorer = other.fast_scorer if other is not None else None
        if other is not None and other.bps_dim != self.bps_dim:
            raise DexdrakeError(f"generator (bps_dim {self.bps_dim}) and scorer (bps_dim {other.bps_dim}) "
                                "expect different BPS sizes")
        return combined

    # -- encoding -------------------------------------------------------------------------------------
    def encode(self, points_F) -> tuple[np.ndarray, np.ndarray]:
        """Cloud (P, 3) in frame F (metres) -> (bps (bps_dim,) float32, X_F_Centroid (4, 4))."""
        return bps_module.encode_cloud(points_F, basis=self.basis)

    def encode_centred(self, points_Centroid) -> np.ndarray:
        """BPS (bps_dim,) float32 of a cloud already in its centroid frame (e.g. SegmentedCloud.points_Centroid)."""
        return bps_module.encode(points_Centroid, basis=self.basis)

    def _bps_and_frame(self, cloud_or_bps):
        array = np.asarray(cloud_or_bps, dtype=np.float32)
        if array.ndim == 1 or (array.ndim == 2 and array.shape[0] == 1 and array.shape[1] != 3):
            if array.size != self.bps_dim:
                raise DexdrakeError(
                    f"a BPS vector must have {self.bps_dim} values, got {array.size}; or pass a (P, 3) point cloud"
                )
            if not np.all(np.isfinite(array)):
                raise DexdrakeError("the BPS vector contains NaN or inf")
            return array.reshape(self.bps_dim), np.eye(4), False
        bps, X_F_Centroid = self.encode(cloud_or_bps)
        return bps, X_F_Centroid, True

    def _bps_tensor(self, bps) -> torch.Tensor:
        bps_array, _, _ = self._bps_and_frame(bps)
        return torch.from_numpy(bps_array).to(self.device).unsqueeze(0)

    # -- sampling and scoring --------------------------------------------------------------------------
    def _sample(self, bps_tensor, num_samples: int, generator: torch.Generator) -> networks.GeneratorSample:
        if self.fast_generator is not None:
            return self.fast_generator.sample(bps_tensor, num_samples, generator)
        with torch.inference_mode():
            return self.generator_module.sample(bps_tensor, num_samples, generator)

    def _sample_tensors(self, bps_tensor, num_samples: int, seed: int | None):
        """(rotations (N, 3, 3), pulled-back translations (N, 3), joints (N, J), z) on the device; a set
        generator's z holds the slot indices (N, 1)."""
        if self.generator_module is None:
            raise DexdrakeError("this GraspSampler has no generator; pass one to sample grasps")
        num_samples = int(num_samples)
        if num_samples < 1:
            raise DexdrakeError(f"the number of grasps must be at least 1, got {num_samples}")
        sample = self._sample(bps_tensor, num_samples, _torch_generator(seed, self.device))
        translations = pull_back(sample.rotation, sample.translation, self.pull_back_distance)
        return sample.rotation, translations, sample.joints, sample.z

    def _probabilities(self, bps_tensor, rotations, translations, joints) -> np.ndarray:
        """(N,) float32 sigmoid of the scorer's logits for centroid-frame grasps (tensors on the device)."""
        if self.scorer_module is None:
            raise DexdrakeError("this GraspSampler has no scorer; pass an evaluator or a discriminator")
        # Both scorers take the joints (an evaluator of the pose alone ignores them).
        if self.fast_scorer is not None:
            logits = self.fast_scorer(bps_tensor, rotations, translations, joints)
        else:
            with torch.inference_mode():
                rows = bps_tensor.expand(rotations.shape[0], -1)
                logits = self.scorer_module(rows, rotations.reshape(-1, 9), translations, joints)
        return torch.sigmoid(logits).cpu().numpy()

    def sample(self, bps, num_samples: int, seed: int | None = None) -> GraspCandidates:
        """`num_samples` grasps for the BPS `bps` (bps_dim,) of one cloud, in its centroid frame, pulled back
        by `pull_back_distance` along the approach axis, unscored (scores NaN). seed: seeds z (None: random)."""
        rotations, translations, joints, _ = self._sample_tensors(self._bps_tensor(bps), num_samples, seed)
        return GraspCandidates.unscored(rotations.cpu().numpy(), translations.cpu().numpy(), joints.cpu().numpy(),
                                        frame="centroid")

    @property
    def is_set_generator(self) -> bool:
        """Whether the generator is a set generator (GeneratorConfig.slots > 0: slots with existence logits)."""
        return self.generator_module is not None and bool(self.generator_module.config.slots)

    def sample_with_existence(self, bps, num_samples: int, seed: int | None = None) -> GraspCandidates:
        """`sample`'s grasps (the same ones, in the same drawn order for the same seed), each scored by its
        slot's existence probability in [0, 1] (sigmoid of the logit): the set generator's own belief
        that the slot holds a lifted grasp for this cloud. Only for a set generator (`is_set_generator`)."""
        if not self.is_set_generator:
            raise DexdrakeError("existence probabilities need a set generator (GeneratorConfig.slots > 0); this "
                                "generator samples from z and has none: use sample() and a scorer")
        bps_tensor = self._bps_tensor(bps)
        rotations, translations, joints, slot_index = self._sample_tensors(bps_tensor, num_samples, seed)
        module = self.generator_module
        with torch.inference_mode():
            existence = module.slots(bps_tensor.to(module.rb1.fc1.weight.dtype)).existence
        probability = torch.sigmoid(existence.float())[0, slot_index[:, 0].long()]
        return GraspCandidates(rotations.cpu().numpy(), translations.cpu().numpy(), joints.cpu().numpy(),
                               probability.cpu().numpy().astype(np.float64), "centroid")

    def scores(self, bps, grasps_centroid: GraspCandidates) -> np.ndarray:
        """(N,) float32 scorer probabilities of centroid-frame grasps (translations as given: no pull-back)."""
        if len(grasps_centroid) == 0:
            return np.zeros(0, dtype=np.float32)
        bps_tensor = self._bps_tensor(bps)

        def as_tensor(array):
            return torch.as_tensor(array, dtype=torch.float32, device=self.device)

        return self._probabilities(bps_tensor, as_tensor(grasps_centroid.rotations),
                                   as_tensor(grasps_centroid.translations), as_tensor(grasps_centroid.joints))

    def score(self, bps, grasps: GraspCandidates, X_F_Centroid: np.ndarray | None = None) -> GraspCandidates:
        """The same grasps with scorer probabilities as scores.

        bps: (bps_dim,) features of the cloud. grasps: in the centroid frame, or in frame F when
        `X_F_Centroid` (the centroid frame in F) is given. Translations are scored as given (no pull-back).
        """
        if len(grasps) == 0:
            return grasps
        grasps_centroid = grasps
        if X_F_Centroid is not None:
            grasps_centroid = grasps.transformed(np.linalg.inv(np.asarray(X_F_Centroid, dtype=np.float64)), "centroid")
        return grasps.with_scores(self.scores(bps, grasps_centroid))

    def generate(self, cloud_or_bps, num_samples: int, seed: int | None = None, frame: str = "camera",
                 score: bool | None = None) -> GenerationResult:
        """Sample `num_samples` grasps for one object.

        cloud_or_bps: a (P, 3) segmented cloud in the caller's frame F (metres; it is centred here), or a
        (bps_dim,) BPS vector already computed in the centroid frame. seed: seeds z (None: random).
        frame: the name given to F in the result. Returns grasps in the centroid frame and in F, pulled
        back by `pull_back_distance` along the approach axis, scored by the scorer when `score` (default:
        when the sampler has one; else the scores are NaN).
        """
        num_samples = int(num_samples)
        if num_samples > MAX_GRASPS_PER_CLOUD:
            raise DexdrakeError(f"at most {MAX_GRASPS_PER_CLOUD} grasps per cloud and call, got {num_samples}; "
                                "call generate again for more (another seed)")
        if num_samples < 1:
            raise DexdrakeError(f"the number of grasps must be at least 1, got {num_samples}")
        score = self.has_scorer if score is None else bool(score)
        if score and not self.has_scorer:
            raise DexdrakeError("this GraspSampler has no scorer; pass score=False or load an evaluator")
        bps, X_F_Centroid, from_cloud = self._bps_and_frame(cloud_or_bps)
        bps_tensor = torch.from_numpy(bps).to(self.device).unsqueeze(0)
        rotations, translations, joints, _ = self._sample_tensors(bps_tensor, num_samples, seed)
        if score:
            scores = self._probabilities(bps_tensor, rotations, translations, joints)
        else:
            scores = np.full(num_samples, np.nan)
        grasps_centroid = GraspCandidates(
            rotations.cpu().numpy(), translations.cpu().numpy(), joints.cpu().numpy(), scores, "centroid"
        )
        grasps = grasps_centroid.transformed(X_F_Centroid, frame) if from_cloud else grasps_centroid
        return GenerationResult(grasps_centroid, grasps, X_F_Centroid, bps)

    @staticmethod
    def filter(grasps, threshold: float | None = None, top_k: int | None = None):
        """Best first, score >= threshold, at most top_k (a GraspCandidates or a GenerationResult)."""
        return grasps.filter(threshold=threshold, top_k=top_k)


class GraspModel(GraspSampler):
    """A trained generator (DexGenerator, or FFHNet's cVAE decoder) plus a DexEvaluator: the
    `GraspSampler` of the library API and of `dexdrake generate`.

    generator / evaluator: a module, or a checkpoint directory (see `checkpoints`). `fast` uses the
    folded per-cloud path where the network folds (FastGenerator / FastEvaluator); `fast=False` runs the
    modules in eval mode. `pull_back_distance` (m), applied before scoring (the paper's order:
    generate, pull back, score): None takes the generator checkpoint's own (`pull_back_distance_of`: 0
    for dexdrake-trained ones, else the paper's 2.5 cm). `precision` of the fast path's per-sample
    products: "auto" (bfloat16 on a CPU with AMX, else float32), "float32" or "bfloat16" (see `_FastStack`).
    """

    def __init__(
        self,
        generator,
        evaluator,
        device="cpu",
        fast: bool = True,
        pull_back_distance: float | None = None,
        precision: str = "auto",
    ):
        if generator is None or evaluator is None:
            raise DexdrakeError("a GraspModel needs a generator and an evaluator; use GraspSampler for either alone")
        if isinstance(evaluator, nn.Module) and not isinstance(evaluator, networks.DexEvaluator):
            raise DexdrakeError(f"the evaluator is a {type(evaluator).__name__}, not a DexEvaluator")
        super().__init__(generator, evaluator, device=device, fast=fast, pull_back_distance=pull_back_distance,
                         precision=precision, scorer_kind=None if isinstance(evaluator, nn.Module) else "evaluator")

    @property
    def evaluator_module(self) -> networks.DexEvaluator:
        return self.scorer_module

    @property
    def fast_evaluator(self) -> FastEvaluator | None:
        return self.fast_scorer

    @classmethod
    def from_directory(cls, model_dir=None, device="cpu", fast: bool = True, precision: str = "auto") -> "GraspModel":
        """Load `model_dir`/generator and `model_dir`/evaluator; default: the shipped pretrained model."""
        directory = Path(model_dir) if model_dir is not None else pretrained_dir()
        if model_dir is None and not (directory / GENERATOR_SUBDIR / checkpoints.CONFIG_FILE).is_file():
            raise DexdrakeError(
                "the shipped model is missing from dexdrake/learning/pretrained/ (an incomplete install?); "
                "reinstall dexdrake, or train one with "
                "`dexdrake train gan` and `dexdrake train evaluator`, then pass --model DIR"
            )
        if not directory.is_dir():
            problem = "is a file" if directory.exists() else "does not exist"
            raise DexdrakeError(f"model directory {directory} {problem}; pass a directory with generator/ and evaluator/")
        for sub in (GENERATOR_SUBDIR, EVALUATOR_SUBDIR):
            if not (directory / sub).is_dir():
                raise DexdrakeError(f"model directory {directory} has no {sub}/ checkpoint; it needs generator/ and evaluator/")
        return cls(directory / GENERATOR_SUBDIR, directory / EVALUATOR_SUBDIR, device=device, fast=fast, precision=precision)
