"""`GraspGenerator`: N grasp candidates in the world frame for the segmented object cloud."""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dexdrake import hand
from dexdrake.datagen.heuristic_sampler import sample_grasps_on_cloud
from dexdrake.errors import DexdrakeError
from dexdrake.learning import bps as bps_module
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.inference import GraspSampler
from dexdrake.paths import resolve_package_uri
from dexdrake.perception import SegmentedCloud
from dexdrake.scenario import DexGan, FFHNet, GraspingConfig, Heuristic

WORLD_FRAME = "world"


def resolve_checkpoint(checkpoint: str, base_dir=None) -> Path:
    """A checkpoint folder from a scenario string: ``package://dexdrake/...``, absolute, or relative to
    ``base_dir`` (the scenario file's folder) when it exists there, else to the working directory."""
    path = resolve_package_uri(str(checkpoint))
    if not path.is_absolute() and base_dir is not None and (Path(base_dir) / path).exists():
        path = Path(base_dir) / path
    return path


@dc.dataclass(frozen=True)
class GeneratedGrasps:
    """The generator's result: world-frame grasps (unscored) and a status ("ok" or why there are none)."""

    grasps: GraspCandidates
    status: str


def _empty(status: str) -> GeneratedGrasps:
    return GeneratedGrasps(GraspCandidates.empty(frame=WORLD_FRAME), status)


class GraspGenerator(LeafSystem):
    """Generates grasp candidates (palm pose X_WG + 12 joint targets) for the observed object cloud.

    .. pydrake_system::

        name: GraspGenerator
        input_ports:
        - object_cloud
        output_ports:
        - grasps
        - status

    ``object_cloud`` is a `dexdrake.perception.SegmentedCloud` (from `ObjectCloud`). ``grasps`` is a
    `GraspCandidates` with frame "world": rotations R_WG and translations p_WG (m) of the grasp frame
    ``palm_link_robotiq`` (+x = approach), 12 joint values (rad, clipped to the hand's limits), scores
    NaN (unranked). ``status`` is "ok" or a one-line reason for an empty result. The generator is the
    scenario's tagged union: ``!DexGan {checkpoint}`` (a DexGenerator checkpoint) or ``!FFHNet
    {checkpoint}`` (its cVAE's decoder) sample ``num_samples`` latents z ~ N(0, I) for the cloud's BPS in
    its centroid frame (camera axes, origin at the centroid), decode them (`GraspSampler`: folded where
    the network folds, the plain module for a LayerNorm generator), pull each palm back along its
    approach axis by the checkpoint's distance (0 for dexdrake-trained ones, whose data holds the poses
    where closing starts; the paper's 2.5 cm otherwise; ``pull_back_distance`` overrides) and map them
    to the world with X_W_Centroid; ``!Heuristic {}`` samples
    the surface-normal heuristic (`dexdrake.datagen.heuristic_sampler.sample_grasps_on_cloud`) on the
    world-frame cloud with its normals, avoiding the table at the perceived table height. Either way the
    random draws are seeded by ``seed`` on every computation, so the same cloud gives the same grasps.
    The work (torch inside) runs in a cache entry that depends only on ``object_cloud``: it recomputes
    when the cloud changes, not every simulator step.
    """

    def __init__(self, generator=None, *, num_samples: int = 400, seed: int = 0, device: str = "cpu",
                 base_dir=None, heuristic_config=None,
                 pull_back_distance: float | None = None):
        super().__init__()
        generator = Heuristic() if generator is None else generator
        if int(num_samples) < 1:
            raise DexdrakeError(f"GraspGenerator: num_samples must be >= 1, got {num_samples}")
        self._num_samples = int(num_samples)
        self._seed = int(seed)
        self._heuristic_config = heuristic_config
        # The learned generator's `GraspSampler` (immutable after construction), None for the heuristic.
        self._sampler = None
        if isinstance(generator, (DexGan, FFHNet)):
            self._sampler = _load_sampler(generator, device, base_dir, pull_back_distance)
        elif not isinstance(generator, Heuristic):
            raise DexdrakeError(
                f"GraspGenerator: unknown generator {type(generator).__name__}; use !DexGan, !FFHNet or !Heuristic")
        self._generator_config = generator
        self._cloud_port = self.DeclareAbstractInputPort(
            "object_cloud", AbstractValue.Make(SegmentedCloud.empty("not connected")))
        self._cache = self.DeclareCacheEntry(
            "generated_grasps",
            ValueProducer(allocate=lambda: AbstractValue.Make(_empty("not computed")), calc=self._calc),
            prerequisites_of_calc={self._cloud_port.ticket()},
        )
        self.DeclareAbstractOutputPort(
            "grasps", lambda: AbstractValue.Make(GraspCandidates.empty(frame=WORLD_FRAME)),
            lambda context, output: output.set_value(self._cache.Eval(context).grasps),
            prerequisites_of_calc={self._cache.ticket()})
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(""),
            lambda context, output: output.set_value(self._cache.Eval(context).status),
            prerequisites_of_calc={self._cache.ticket()})

    @property
    def uses_learned_model(self) -> bool:
        return self._sampler is not None

    @property
    def pull_back_distance(self) -> float | None:
        """The pull-back (m) of the learned generator's grasps (None for the heuristic)."""
        return None if self._sampler is None else self._sampler.pull_back_distance

    def _calc(self, context, value) -> None:
        if not self._cloud_port.HasValue(context):
            value.set_value(_empty("no object cloud: connect GraspGenerator's 'object_cloud' input"))
            return
        cloud = self._cloud_port.Eval(context)
        if not cloud.ok or len(cloud) == 0:
            value.set_value(_empty(f"no grasps: {cloud.status}"))
            return
        value.set_value(self.generate(cloud))

    def generate(self, cloud: SegmentedCloud) -> GeneratedGrasps:
        """The grasps for one cloud (what the cache entry computes; pure: seeded on every call)."""
        if self._sampler is None:
            return self._heuristic(cloud)
        return self._learned(cloud)

    def _heuristic(self, cloud: SegmentedCloud) -> GeneratedGrasps:
        rng = np.random.default_rng(self._seed)
        grasps = sample_grasps_on_cloud(cloud.points_W, cloud.normals_W, self._num_samples, rng,
                                        table_height=cloud.table_height, config=self._heuristic_config)
        grasps = GraspCandidates(grasps.rotations, grasps.translations, grasps.joints, grasps.scores, WORLD_FRAME)
        if len(grasps) == 0:
            return GeneratedGrasps(grasps, "no grasps: the heuristic sampler found no collision-free grasp on "
                                           "the cloud (object too wide for the hand, or hidden by the table)")
        return GeneratedGrasps(grasps, "ok")

    def _learned(self, cloud: SegmentedCloud) -> GeneratedGrasps:
        try:
            features = self._sampler.encode_centred(cloud.points_Centroid)
        except bps_module.PointCloudError as error:
            return _empty(f"no grasps: {error}")
        grasps_centroid = self._sampler.sample(features, self._num_samples, seed=self._seed)
        grasps_centroid = dc.replace(grasps_centroid, joints=hand.clip_to_limits(grasps_centroid.joints))
        return GeneratedGrasps(grasps_centroid.transformed(cloud.X_W_Centroid, WORLD_FRAME), "ok")

    @staticmethod
    def AddToBuilder(*, builder, grasping=None, seed: int = 0, object_cloud_port=None, base_dir=None,
                     name: str = "grasp_generator") -> "GraspGenerator":
        """Adds a GraspGenerator configured from a scenario's `GraspingConfig` (generator, num_samples,
        device) and seeded with the scenario's ``random_seed``; connects ``object_cloud_port`` if given.
        ``base_dir``: the scenario file's folder, for relative checkpoint paths."""
        grasping = grasping or GraspingConfig()
        system = builder.AddNamedSystem(name, GraspGenerator(
            grasping.generator, num_samples=grasping.num_samples, seed=seed, device=grasping.device,
            base_dir=base_dir))
        if object_cloud_port is not None:
            builder.Connect(object_cloud_port, system.GetInputPort("object_cloud"))
        return system


def _load_sampler(config, device: str, base_dir, pull_back_distance: float | None):
    """The generator-only `GraspSampler` of a !DexGan (kind "generator") or !FFHNet (kind "ffhnet": its
    decoder) checkpoint: the folded fast path where the network folds, else the module (LayerNorm)."""
    path = resolve_checkpoint(config.checkpoint, base_dir)
    tag = "DexGan" if isinstance(config, DexGan) else "FFHNet"
    if not path.is_dir():
        raise DexdrakeError(
            f"!{tag} checkpoint folder {path} does not exist; train one (`dexdrake train "
            f"{'gan' if tag == 'DexGan' else 'vae'}`) or use `generator: !Heuristic {{}}`")
    return GraspSampler(generator=path, generator_kind="generator" if tag == "DexGan" else "ffhnet", device=device,
                        precision="auto", pull_back_distance=pull_back_distance)
