"""The paper's simulated success protocol (`dexdrake evaluate`): per test object, T trials of
pose -> rendered partial view -> method's grasp -> floating-hand lift trial.

Frames (as dexdrake.datagen.views): W world = table top (z up, surface z = 0), O object, Camera the
optical frame of the rendering camera (+z out of the lens), Centroid the view's centroid frame (camera
axes, origin at the segmented cloud's centroid), G the grasp frame ``palm_link_robotiq``. Metres, rad.

One trial of object o, trial index k, seed s:
1. a scene drawn from ``trial_rng(s, o, k)`` (so every method sees the same scene): a stable resting
   pose chosen with its probability, a yaw uniform in [0, 2π) (X_WO = Rz(yaw) · X_TO) and a camera pose
   (`sample_camera_pose`), re-drawn until the segmented cloud has enough points;
2. the segmented cloud ``points_Camera`` goes to each method, which returns grasps in the Camera frame:
   - ``dexgan`` / ``ffhnet``: one generated grasp (the first latent sample), pulled back by the
     checkpoint's distance (0 for dexdrake-trained generators, whose data holds the poses where closing
     starts; the paper's 2.5 cm for checkpoints without that record);
   - ``dexgan+evaluator`` / ``ffhnet+evaluator``: ``batch`` generated grasps, the evaluator's best;
   - ``dexgan+discriminator``: ``batch`` generated grasps, the discriminator's best;
   - ``dexgan+existence``: ``batch`` generated grasps, the most probable slot of a set generator
     (its own existence probability; no second network);
   - ``heuristic``: one grasp of the heuristic sampler on the observed cloud (expressed in W, normals
     estimated and turned toward the camera, table at z = 0);
   - ``heuristic+evaluator``: ``batch`` heuristic grasps, the evaluator's best;
3. the grasp goes to the object frame, X_OG = X_OCamera · X_CameraG with X_OCamera = X_WO⁻¹ · X_WCamera
   (equivalently X_OG = X_CO⁻¹ · X_CentroidG, `grasps_centroid_to_object`), and is executed by
   `run_lift_trial` at the same stable pose and yaw, by a guarded approach from
   ``approach_distance`` behind it, on up to ``approach_overshoot`` past it until the hand meets the
   object (`EvaluationConfig`). Success = outcome ``lifted``.
A trial where no grasp comes out (no usable view, no heuristic grasp) counts as a failure with outcome
``no_view`` or ``no_grasp``.

Randomness: the scene from SeedSequence([seed, crc32(object name), trial]); the latents of all learned
methods from one torch seed derived from the same numbers, the heuristic sampler from another. Results
do not depend on the number of workers.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses as dc
import math
import sys
import time
import warnings
import zlib
from pathlib import Path

import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.evaluation_journal import checkpoints_fingerprint, json_ready
# Checkpoint sub-directories of a model directory (dexdrake.paths names the layout once).
from dexdrake.paths import (
    CGAN_SUBDIR,
    DISCRIMINATOR_SUBDIR,
    EVALUATOR_SUBDIR,
    FFHNET_SUBDIR,
    GENERATOR_SUBDIR,
    pretrained_dir,
)

# `dexdrake --help` imports this module (its parser lists METHODS), so it imports no pydrake, torch,
# trimesh or tqdm, nor the dexdrake modules that do: those imports stay in the functions that use them.

# Every method the protocol knows, in the order tables list them.
METHODS = (
    "dexgan",
    "dexgan+evaluator",
    "dexgan+discriminator",
    "dexgan+existence",
    "ffhnet",
    "ffhnet+evaluator",
    "heuristic",
    "heuristic+evaluator",
)
# Checkpoints each method needs: (sub-directory, checkpoint kind, how to make it).
_REQUIREMENTS = {
    "generator": (GENERATOR_SUBDIR, "generator", "dexdrake train gan --out DIR"),
    "discriminator": (DISCRIMINATOR_SUBDIR, "discriminator", "dexdrake train gan --out DIR"),
    "evaluator": (EVALUATOR_SUBDIR, "evaluator", "dexdrake train evaluator --out DIR"),
    "ffhnet": (FFHNET_SUBDIR, "ffhnet", "dexdrake train vae --out DIR"),
}
METHOD_NEEDS = {
    "dexgan": ("generator",),
    "dexgan+evaluator": ("generator", "evaluator"),
    "dexgan+discriminator": ("generator", "discriminator"),
    "dexgan+existence": ("generator",),
    "ffhnet": ("ffhnet",),
    "ffhnet+evaluator": ("ffhnet", "evaluator"),
    "heuristic": (),
    "heuristic+evaluator": ("evaluator",),
}
# The guarded approach's overshoot past each grasp (m) of `dexdrake evaluate` and of the proposal runs
# whose labels train the evaluator (EvaluationConfig.approach_overshoot says why 2 cm).
APPROACH_OVERSHOOT = 0.02

# Scenes a worker process runs before a fresh one (which loads the models again, a few seconds) replaces
# it: Drake 1.51's Python bindings keep part of every diagram built (~1 MB a lift trial's scene), so a
# worker of a whole benchmark (~480 scenes, one trial per method each) would grow by gigabytes.
SCENES_PER_WORKER = 100

# Trial outcomes beyond the lift trial's own (dexdrake.datagen.lift_trial.OUTCOMES).
NO_VIEW = "no_view"
NO_GRASP = "no_grasp"


@dc.dataclass
class EvaluationConfig:
    """Protocol settings. Lengths in metres."""

    # Trials per object (the paper: 20).
    trials: int = 20
    # Grasps generated (or sampled) per trial for the methods that rank with a scorer (paper: 100-400).
    batch: int = 200
    # Camera views drawn per trial until one shows at least `view.min_points` object points.
    max_view_attempts: int = 8
    # Most observed points handed to the heuristic sampler (a random subset; the cloud keeps its shape).
    heuristic_max_points: int = 3000
    # Heuristic draws (each `max_attempts_per_grasp` candidates) before a trial is `no_grasp`.
    heuristic_retries: int = 3
    # Torch device of the learned models.
    device: str = "cpu"
    # The camera model and view sampling (dexdrake.datagen.views.ViewConfig); None: its defaults.
    view: object = None
    # The lift trial (dexdrake.datagen.lift_trial.LiftTrialConfig); None: its defaults with
    # `approach_distance` below.
    lift: object = None
    # Execution by guarded approach (LiftTrialConfig.approach_distance, m), for every method alike: the
    # hand starts this far behind the proposed grasp along its approach axis and moves in until just
    # before contact. The paper's 2.5 cm pull-back distance. Lifted grasps of the data shifted by 1 cm /
    # 2 cm lift 77 % / 47 % of the time when placed, 80 % / 57 % with this approach (docs/training.md).
    approach_distance: float = 0.025
    # How far past the grasp the guarded approach may go on while no hand geometry touches
    # (LiftTrialConfig.approach_overshoot, m; 0: it ends at the grasp at the latest), for every method
    # alike: a move-until-contact. 2 cm, chosen on 80 paired scenes of 16 training objects (docs/trials.md):
    # the v3 set generator lifted 48 -> 53, the heuristic 26 -> 34 (4 and 6 cm: no more).
    approach_overshoot: float = APPROACH_OVERSHOOT
    # The scene-consistency check before ranking (dexdrake.scene_check), for every method alike:
    # candidates whose hand meets the table, the observed cloud or occluded space along the approach
    # are dropped first. False turns it off (ablation).
    scene_check: bool = True
    # Its settings (dexdrake.scene_check.SceneCheckConfig); None: the defaults with the approach of
    # the lift trial (`lift_config().approach_distance`).
    scene_check_config: object = None

    def lift_config(self):
        """The LiftTrialConfig trials run with: `lift`, or the defaults with `approach_distance` and
        `approach_overshoot`."""
        from dexdrake.datagen.lift_trial import LiftTrialConfig  # lazy: CLI start-up (see the imports)

        return self.lift or LiftTrialConfig(approach_distance=self.approach_distance,
                                            approach_overshoot=self.approach_overshoot)

    def check_config(self):
        """The SceneCheckConfig candidates are checked with (enabled as `scene_check` says)."""
        from dexdrake.scene_check import SceneCheckConfig  # lazy: CLI start-up (see the imports)

        config = self.scene_check_config or SceneCheckConfig(approach_distance=self.lift_config().approach_distance)
        return dc.replace(config, enabled=bool(self.scene_check) and config.enabled)


# --- seeds and frames ----------------------------------------------------------------------------


def object_key(name: str) -> int:
    """A stable 32-bit number for an object name (crc32), part of every per-trial seed."""
    return zlib.crc32(name.encode("utf-8"))


def trial_seed_sequence(seed: int, object_name: str, trial: int, stream: int = 0) -> np.random.SeedSequence:
    """The seed of one (seed, object, trial); `stream` 0 = scene, 1 = heuristic sampler, 2 = latents."""
    return np.random.SeedSequence([int(seed), object_key(object_name), int(trial), int(stream)])


def trial_rng(seed: int, object_name: str, trial: int, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng(trial_seed_sequence(seed, object_name, trial, stream))


def camera_to_object(X_WO: np.ndarray, X_WCamera: np.ndarray) -> np.ndarray:
    """X_OCamera (4, 4) = X_WO⁻¹ · X_WCamera."""
    return np.linalg.inv(np.asarray(X_WO, dtype=float)) @ np.asarray(X_WCamera, dtype=float)


def grasps_camera_to_object(grasps_Camera, X_WO: np.ndarray, X_WCamera: np.ndarray):
    """GraspCandidates in the Camera frame -> the object frame O (frame "object")."""
    return grasps_Camera.transformed(camera_to_object(X_WO, X_WCamera), "object")


def grasps_centroid_to_object(grasps_Centroid, X_CO: np.ndarray):
    """GraspCandidates in a view's centroid frame -> O, given the view's X_CO (object in centroid frame)."""
    return grasps_Centroid.transformed(np.linalg.inv(np.asarray(X_CO, dtype=float)), "object")


# --- scenes --------------------------------------------------------------------------------------


@dc.dataclass(frozen=True)
class TrialScene:
    """One trial's scene: the stable pose index and yaw (rad) given to the lift trial, X_WO (4, 4),
    the camera X_WCamera (4, 4) and the segmented object cloud points_Camera (P, 3), metres; for the
    scene check, the view's depth image (H, W) and intrinsics and the RANSAC table plane fitted to the
    view's other points (unit normal n_W up, offset d_W: n_W · p_W + d_W = 0), None when absent."""

    object_name: str
    trial: int
    stable_pose_index: int
    yaw: float
    X_WO: np.ndarray
    X_WCamera: np.ndarray | None
    points_Camera: np.ndarray
    depth: np.ndarray | None = None
    intrinsics: object = None
    table_normal_W: np.ndarray | None = None
    table_offset_W: float = 0.0

    def observation(self):
        """The scene check's `SceneObservation` (camera frame) of this view."""
        from dexdrake.scene_check import SceneObservation  # lazy: CLI start-up (see the imports)

        return SceneObservation.from_world(self.X_WCamera, self.points_Camera, self.table_normal_W,
                                           self.table_offset_W, self.depth, self.intrinsics)


def draw_resting_pose(obj, rng) -> int:
    """An index into ``obj.stable_poses()`` drawn by the poses' probabilities (uniform when none is given)."""
    probabilities = np.array([max(float(p), 0.0) for _, p in obj.stable_poses()])
    total = probabilities.sum()
    return int(rng.choice(len(probabilities), p=probabilities / total if total > 0 else None))


def sample_scene(obj, seed: int, trial: int, config: EvaluationConfig) -> TrialScene:
    """The scene of trial `trial` of `obj` under `seed` (module docstring, step 1).

    points_Camera is empty (and X_WCamera None) when no drawn view shows enough of the object."""
    # lazy: CLI start-up (see the imports)
    from dexdrake.datagen.views import ViewConfig, ViewRenderer, object_pose_on_table, sample_camera_pose

    view_config = config.view or ViewConfig()
    rng = trial_rng(seed, obj.name, trial, 0)
    poses = obj.stable_poses()
    index = draw_resting_pose(obj, rng)
    yaw = float(rng.uniform(0.0, 2.0 * math.pi))
    X_WO = object_pose_on_table(poses[index][0], yaw)
    renderer = ViewRenderer(obj, X_WO, view_config)
    for _ in range(max(int(config.max_view_attempts), 1)):
        X_WCamera = sample_camera_pose(rng, renderer.p_WCenter, view_config)
        points_Camera = renderer.object_cloud(X_WCamera)
        if len(points_Camera) >= view_config.min_points:
            scene = TrialScene(obj.name, trial, index, yaw, X_WO, X_WCamera, points_Camera)
            return _with_depth(scene, renderer) if config.scene_check else scene
    return TrialScene(obj.name, trial, index, yaw, X_WO, None, np.zeros((0, 3)))


def _with_depth(scene: TrialScene, renderer) -> TrialScene:
    """The scene with its view's depth image, intrinsics and RANSAC table plane (fitted by perception's
    `fit_table_plane` to the back-projected pixels that are not the object's)."""
    # lazy: CLI start-up (see the imports)
    from dexdrake.perception import CameraIntrinsics, PerceptionConfig, depth_to_points_C, fit_table_plane, transform_points

    depth, label = renderer.render(scene.X_WCamera)
    intrinsics = CameraIntrinsics.from_camera_info(renderer.camera_info)
    points_C, pixels = depth_to_points_C(depth, intrinsics)
    background = label.reshape(-1)[pixels] != renderer.object_label
    points_W = transform_points(scene.X_WCamera, points_C[background])
    near = np.linalg.norm(points_W[:, :2] - renderer.p_WCenter[:2], axis=1) < 0.4  # the table around the object
    plane = fit_table_plane(points_W[near], PerceptionConfig())
    normal, offset = (None, 0.0) if plane is None else (plane.normal, plane.offset)
    return dc.replace(scene, depth=depth, intrinsics=intrinsics, table_normal_W=normal, table_offset_W=offset)


# --- methods -------------------------------------------------------------------------------------


def _missing_message(method: str, need: str, directory: Path, default: bool) -> str:
    subdir, kind, command = _REQUIREMENTS[need]
    where = "the shipped default model (dexdrake/learning/pretrained/)" if default else f"model directory {directory}"
    return (f"method {method!r} needs a {kind} checkpoint at {directory / subdir}, which {where} lacks; "
            f"train it with `{command}` and pass --model DIR, or leave {method!r} out of --methods")


def model_directory(model_dir=None) -> tuple[Path, bool]:
    """(directory, is_default): `model_dir`, or the shipped dexdrake/learning/pretrained/."""
    if model_dir is None:

        return pretrained_dir(), True
    directory = Path(model_dir)
    if not directory.is_dir():
        raise DexdrakeError(f"model directory {directory} does not exist; pass the --out directory of `dexdrake train`")
    return directory, False


# Methods that rank by the set generator's existence probabilities (GeneratorConfig.slots > 0).
NEEDS_SET_GENERATOR = ("dexgan+existence",)


def generator_has_slots(directory: Path) -> bool:
    """Whether the generator checkpoint under model directory `directory` is a set generator (slots > 0),
    from its config alone (no weights loaded)."""
    from dexdrake.learning import checkpoints  # lazy: CLI start-up (see the imports)

    _, config, _ = checkpoints.read_config(directory / GENERATOR_SUBDIR)
    return bool(getattr(config, "slots", 0))


def available_methods(model_dir=None) -> list[str]:
    """The methods whose checkpoints exist in `model_dir` (default: the shipped model), in METHODS order
    (``dexgan+existence`` only with a set generator)."""
    directory, _ = model_directory(model_dir)
    methods = [m for m in METHODS
               if all((directory / _REQUIREMENTS[need][0] / "config.yaml").is_file() for need in METHOD_NEEDS[m])]
    if "dexgan" in methods and not generator_has_slots(directory):
        methods = [m for m in methods if m not in NEEDS_SET_GENERATOR]
    return methods


def check_methods(methods, model_dir=None) -> list[str]:
    """Validate method names and that their checkpoints exist; DexdrakeError naming what is missing."""
    methods = list(dict.fromkeys(methods))
    if not methods:
        raise DexdrakeError("no method to evaluate; pass --methods with one or more of " + ", ".join(METHODS))
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise DexdrakeError(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    directory, default = model_directory(model_dir)
    for method in methods:
        for need in METHOD_NEEDS[method]:
            if not (directory / _REQUIREMENTS[need][0] / "config.yaml").is_file():
                raise DexdrakeError(_missing_message(method, need, directory, default))
        if method in NEEDS_SET_GENERATOR and not generator_has_slots(directory):
            raise DexdrakeError(
                f"method {method!r} ranks by a set generator's existence probabilities, but the generator at "
                f"{directory / GENERATOR_SUBDIR} samples from z (GeneratorConfig.slots 0); train a set generator "
                f"(recipe key `slots`) or leave {method!r} out of --methods")
    return methods


class MethodSuite:
    """The networks the chosen methods need, loaded once; `propose` runs one method on one scene."""

    def __init__(self, methods, model_dir=None, config: EvaluationConfig | None = None):
        self.config = config or EvaluationConfig()
        self.methods = check_methods(methods, model_dir)
        self.directory, _ = model_directory(model_dir)
        needs = sorted({need for m in self.methods for need in METHOD_NEEDS[m]})
        # One `GraspSampler` per network (generator-only or scorer-only, loaded once); `sampler` pairs
        # them per method. float32 per-sample products: records do not depend on the CPU's bfloat16.
        self.samplers = {}
        self.bps_dim = None
        if needs:
            # lazy: CLI start-up (see the imports)
            from dexdrake.learning.inference import GENERATOR_KINDS, GraspSampler

            for need in needs:
                subdir, kind, _ = _REQUIREMENTS[need]
                role = "generator" if kind in GENERATOR_KINDS else "scorer"
                sampler = GraspSampler(**{role: self.directory / subdir, f"{role}_kind": kind},
                                       device=self.config.device, precision="float32")
                if self.bps_dim is not None and sampler.bps_dim != self.bps_dim:
                    raise DexdrakeError(f"the checkpoints in {self.directory} expect different BPS sizes "
                                        f"({self.bps_dim} and {sampler.bps_dim}); train them on the same dataset")
                self.samplers[need] = sampler
                self.bps_dim = sampler.bps_dim

    def sampler(self, generator: str | None, scorer: str | None = None):
        """The `GraspSampler` of generator need `generator` ("generator" | "ffhnet") with scorer need
        `scorer` ("evaluator" | "discriminator" | None); either may be None (not both)."""
        if generator is None:
            return self.samplers[scorer]
        return self.samplers[generator].with_scorer(None if scorer is None else self.samplers[scorer])

    def encode(self, points_Camera) -> tuple[np.ndarray, np.ndarray]:
        """(bps (D,) float32, X_CameraCentroid (4, 4)) of the observed cloud, in the networks' basis
        (the paper's 4096 points when none is loaded)."""
        from dexdrake.learning import bps  # lazy: CLI start-up (see the imports)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", bps.PointCloudWarning)
            if not self.samplers:
                return bps.encode_cloud(points_Camera)
            return next(iter(self.samplers.values())).encode(points_Camera)

    def _generate(self, need: str, bps_vector, count: int, latent_seed: int):
        """`count` grasps of generator `need` in the centroid frame, pulled back by its checkpoint's
        distance, unscored (GraspCandidates): `sampler(need).sample` (kept for datagen's proposals)."""
        return self.sampler(need).sample(bps_vector, count, seed=latent_seed)

    def _score(self, need: str, bps_vector, grasps_Centroid) -> np.ndarray:
        """Scores in [0, 1] of centroid-frame grasps by scorer `need`: `sampler(None, need).scores`."""
        return self.sampler(None, need).scores(bps_vector, grasps_Centroid)

    def _heuristic(self, scene: TrialScene, count: int, rng: np.random.Generator):
        """Up to `count` heuristic grasps on the observed cloud, in the Camera frame."""
        # lazy: CLI start-up (see the imports)
        from dexdrake.datagen.heuristic_sampler import estimate_normals, sample_grasps_on_cloud

        X_WCamera = scene.X_WCamera
        points_W = scene.points_Camera @ X_WCamera[:3, :3].T + X_WCamera[:3, 3]
        if len(points_W) > self.config.heuristic_max_points:
            points_W = points_W[np.sort(rng.choice(len(points_W), self.config.heuristic_max_points, replace=False))]
        normals_W = estimate_normals(points_W)
        # Every visible surface faces the camera: orient the normals toward it.
        away = np.einsum("ij,ij->i", normals_W, X_WCamera[:3, 3] - points_W) < 0
        normals_W[away] *= -1
        for _ in range(max(int(self.config.heuristic_retries), 1)):
            grasps_W = sample_grasps_on_cloud(points_W, normals_W, count, rng, table_height=0.0)
            if len(grasps_W):
                return grasps_W.transformed(np.linalg.inv(X_WCamera), "camera")
        return None

    def propose(self, method: str, scene: TrialScene, seed: int):
        """The one grasp `method` executes in `scene`, in the Camera frame (GraspCandidates of length 1,
        with its score where a scorer ranked it), or None when the method produced none."""
        return self.propose_checked(method, scene, seed)[0]

    def _checked(self, grasps, scene: TrialScene, X_CameraF, counts: dict):
        """The candidates the scene check keeps (all when it is off); adds its counts to `counts`."""
        from dexdrake.scene_check import filter_grasps  # lazy: CLI start-up (see the imports)

        config = self.config.check_config()
        if not config.enabled or grasps is None or len(grasps) == 0:
            return grasps
        kept, result = filter_grasps(grasps, scene.observation(), X_CameraF, config)
        for name, value in result.counts().items():
            counts[name] = counts.get(name, 0) + value
        return kept

    def propose_checked(self, method: str, scene: TrialScene, seed: int):
        """(`propose`'s grasp, the scene check's counts {kept, table, cloud, occluded}, empty when off).

        With the check on, the single-grasp methods (``dexgan``, ``ffhnet``, ``heuristic``) draw
        ``batch`` candidates and execute the first one the check keeps (in draw order); ``dexgan+existence``
        executes the kept one of highest existence probability (the first drawn among equals)."""
        if method not in self.methods:
            raise ValueError(f"method {method!r} was not loaded; loaded: {self.methods}")
        latent_seed = int(trial_seed_sequence(seed, scene.object_name, scene.trial, 2).generate_state(1)[0])
        batch = max(int(self.config.batch), 1)
        checking = self.config.check_config().enabled
        counts: dict = {}
        single = "+" not in method
        if method.startswith("heuristic"):
            rng = trial_rng(seed, scene.object_name, scene.trial, 1)
            grasps_Camera = self._heuristic(scene, batch if checking or not single else 1, rng)
            grasps_Camera = self._checked(grasps_Camera, scene, None, counts)
            if grasps_Camera is None or len(grasps_Camera) == 0:
                return None, counts
            if single:
                return grasps_Camera[:1], counts
            bps_vector, X_CameraCentroid = self.encode(scene.points_Camera)
            grasps_Centroid = grasps_Camera.transformed(np.linalg.inv(X_CameraCentroid), "centroid")
            scores = self.sampler(None, "evaluator").scores(bps_vector, grasps_Centroid)
            return grasps_Camera.with_scores(scores).sorted_by_score()[:1], counts
        ranking = None if single else method.split("+", 1)[1]
        by_existence = ranking == "existence"
        sampler = self.sampler("ffhnet" if method.startswith("ffhnet") else "generator",
                               None if by_existence else ranking)
        bps_vector, X_CameraCentroid = self.encode(scene.points_Camera)
        count = batch if checking or not single else 1
        if by_existence:  # scored by the slots' existence probabilities
            grasps_Centroid = sampler.sample_with_existence(bps_vector, count, seed=latent_seed)
        else:
            grasps_Centroid = sampler.sample(bps_vector, count, seed=latent_seed)
        grasps_Centroid = self._checked(grasps_Centroid, scene, X_CameraCentroid, counts)
        if len(grasps_Centroid) == 0:
            return None, counts
        if single:
            grasps_Centroid = grasps_Centroid[:1]
        else:
            if not by_existence:
                grasps_Centroid = grasps_Centroid.with_scores(sampler.scores(bps_vector, grasps_Centroid))
            grasps_Centroid = grasps_Centroid.sorted_by_score()[:1]
        return grasps_Centroid.transformed(X_CameraCentroid, "camera"), counts


# --- trials --------------------------------------------------------------------------------------


def run_trial(obj, suite: MethodSuite, seed: int, trial: int) -> list[dict]:
    """All of the suite's methods on one scene of `obj`: one record per method (JSON-ready dict)."""
    from dexdrake.datagen.lift_trial import run_lift_trial  # lazy: CLI start-up (see the imports)

    from dexdrake.learning.bps import PointCloudError  # lazy: CLI start-up (see the imports)

    config = suite.config
    lift_config = config.lift_config()
    scene = sample_scene(obj, seed, trial, config)
    records = []
    for method in suite.methods:
        start = time.perf_counter()
        record = {"seed": int(seed), "object": obj.name, "trial": int(trial), "method": method,
                  "stable_pose_index": scene.stable_pose_index, "yaw": round(scene.yaw, 6),
                  "num_points": int(len(scene.points_Camera)), "score": None, "outcome": NO_VIEW,
                  "success": False, "risen": False, "object_rise": 0.0, "palm_pose": None, "joints": None,
                  "note": "", "scene_check": {}}
        if scene.X_WCamera is not None:
            try:
                grasp_Camera, record["scene_check"] = suite.propose_checked(method, scene, seed)
            except PointCloudError as error:
                grasp_Camera, record["note"] = None, str(error)
            if grasp_Camera is None or len(grasp_Camera) == 0:
                record["outcome"] = NO_GRASP
            else:
                grasp_O = grasps_camera_to_object(grasp_Camera, scene.X_WO, scene.X_WCamera)
                result = run_lift_trial(obj, grasp_O.poses[0], grasp_O.joints[0],
                                        stable_pose_index=scene.stable_pose_index, yaw=scene.yaw,
                                        config=lift_config)
                score = grasp_O.scores[0]
                record.update(outcome=result.outcome, success=bool(result.success), risen=bool(result.risen),
                              object_rise=round(float(result.object_rise), 6),
                              score=None if np.isnan(score) else round(float(score), 6),
                              palm_pose=np.asarray(result.X_OG).round(6).tolist(),
                              joints=np.asarray(result.joints).round(6).tolist(), note=result.note)
        record["wall_time"] = round(time.perf_counter() - start, 4)
        records.append(record)
    return records


# Per-process state of pool workers: (suite, {object spec: ObjectModel}).
_WORKER: dict = {}


def _worker_init(methods, model_dir, config, torch_threads):
    import torch  # lazy: CLI start-up (see the imports)

    torch.set_num_threads(max(int(torch_threads), 1))
    _WORKER["suite"] = MethodSuite(methods, model_dir, config)
    _WORKER["objects"] = {}


def _worker_task(spec: str, seed: int, trial: int) -> list[dict]:
    from dexdrake.objects import get_object  # lazy: CLI start-up (see the imports)

    objects = _WORKER["objects"]
    if spec not in objects:
        objects[spec] = get_object(spec)
    return run_trial(objects[spec], _WORKER["suite"], seed, trial)


def resolve_objects(specs) -> list:
    """ObjectModels for library names or OBJ/STL/URDF/SDF files (default: the library's test split)."""
    from dexdrake.objects import get_object, list_objects  # lazy: CLI start-up (see the imports)

    if not specs:
        return list_objects("test")
    objects = [get_object(str(spec)) for spec in specs]
    names = [obj.name for obj in objects]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise DexdrakeError(f"objects {duplicates} are given more than once; pass each object once")
    return objects


def journal_settings(methods, config: EvaluationConfig, model_dir=None) -> dict:
    """What decides a trial's records besides (seed, object, trial): the settings an
    `EvaluationJournal` (dexdrake.evaluation_journal) must match to resume."""
    # The model by its checkpoints' bytes, not its path: the same folder named another way resumes.
    directory, _ = model_directory(model_dir)
    protocol = dc.replace(config, trials=0, lift=config.lift_config(), scene_check_config=config.check_config())
    protocol = {key: value for key, value in dc.asdict(protocol).items() if key != "trials"}
    subdirs = [_REQUIREMENTS[need][0] for method in methods for need in METHOD_NEEDS[method]]
    return json_ready({"methods": list(methods), "protocol": protocol,
                       "model_fingerprint": checkpoints_fingerprint(directory, subdirs)})


def run_protocol(objects, methods, seeds=(0,), model_dir=None, config: EvaluationConfig | None = None,
                 workers: int = 1, progress: bool = True, object_specs=None, journal=None,
                 stop_after_s: float | None = None) -> tuple[dict, list[dict]]:
    """Run the protocol; -> (results document, per-trial records).

    objects: ObjectModels; object_specs: the names/files they came from (needed when workers > 1, so
    each worker can load them; default: the object names). The results document is described in
    `summarize`. journal: an `EvaluationJournal` opened with `journal_settings(...)` of this run: its
    trials are not run again and every finished one is appended to it. stop_after_s: start no trial
    after this many seconds (those running finish); the results then say ``complete: False`` and
    summarise the trials done so far.
    """
    from tqdm import tqdm  # lazy: CLI start-up (see the imports)

    config = config or EvaluationConfig()
    if config.trials < 1:
        raise DexdrakeError(f"--trials must be at least 1, got {config.trials}")
    if config.batch < 1:
        raise DexdrakeError(f"--batch must be at least 1, got {config.batch}")
    if not objects:
        raise DexdrakeError("no object to evaluate; pass --objects NAME_OR_FILE ...")
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise DexdrakeError(f"--seeds {seeds} repeats a seed; pass distinct seeds")
    methods = check_methods(methods, model_dir)
    specs = list(object_specs) if object_specs is not None else [obj.name for obj in objects]
    tasks = [(index, seed, trial) for seed in seeds for index in range(len(objects)) for trial in range(config.trials)]
    finished = journal.done if journal is not None else {}
    todo = [(i, seed, trial) for i, seed, trial in tasks if (seed, objects[i].name, trial) not in finished]
    start = time.perf_counter()
    stop_at = None if stop_after_s is None else start + float(stop_after_s)
    records: list[dict] = []
    successes = {m: 0 for m in methods}
    done = [0]
    bar = tqdm(total=len(tasks), desc="evaluate", unit="trial", file=sys.stderr, disable=not progress)

    def account(batch, task=None):
        if task is not None and journal is not None:
            index, seed, trial = task
            journal.append(seed, objects[index].name, trial, batch)
        records.extend(batch)
        for record in batch:
            successes[record["method"]] += record["success"]
        done[0] += 1
        bar.set_postfix_str(" ".join(f"{m} {successes[m] / done[0]:.0%}" for m in methods), refresh=False)
        bar.update(1)

    def stopping() -> bool:
        return stop_at is not None and time.perf_counter() >= stop_at

    for index, seed, trial in tasks:
        if (seed, objects[index].name, trial) in finished:
            account(finished[(seed, objects[index].name, trial)])
    try:
        if workers <= 1:
            suite = MethodSuite(methods, model_dir, config) if todo else None
            for task in todo:
                if stopping():
                    break
                index, seed, trial = task
                account(run_trial(objects[index], suite, seed, trial), task)
        elif todo:
            from dexdrake.worker_pool import RecyclingPool  # lazy: CLI start-up (see the imports)

            with RecyclingPool(int(workers), SCENES_PER_WORKER, initializer=_worker_init,
                               initargs=(methods, None if model_dir is None else str(model_dir), config, 1)) as pool:
                # A few trials queued per worker, so that --stop-after leaves none half-submitted.
                waiting, running = iter(todo), {}
                while True:
                    while len(running) < 2 * int(workers) and not stopping():
                        task = next(waiting, None)
                        if task is None:
                            break
                        index, seed, trial = task
                        running[pool.submit(_worker_task, specs[index], seed, trial)] = task
                    if not running:
                        break
                    finished_now, _ = concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)
                    for future in finished_now:
                        account(future.result(), running.pop(future))
    finally:
        bar.close()
    order = {(seed, objects[i].name, trial): k for k, (i, seed, trial) in enumerate(tasks)}
    records.sort(key=lambda r: (order[(r["seed"], r["object"], r["trial"])], methods.index(r["method"])))
    results = summarize(records, [obj.name for obj in objects], methods, seeds)
    results["trials_per_object"] = config.trials
    results["batch"] = config.batch
    results["approach_distance_m"] = config.lift_config().approach_distance
    results["approach_overshoot_m"] = config.lift_config().approach_overshoot
    results["press_depth_m"] = config.lift_config().press_depth
    results["scene_check"] = bool(config.check_config().enabled)
    results["scene_check_counts"] = scene_check_counts(records, methods)
    results["model"] = "dexdrake/learning/pretrained (shipped default)" if model_dir is None else str(model_dir)
    results["wall_time_s"] = round(time.perf_counter() - start, 2)
    results["complete"] = done[0] == len(tasks)
    results["trials_done"] = done[0]
    results["trials_total"] = len(tasks)
    results["trials_resumed"] = len(tasks) - len(todo)
    return results, records


def scene_check_counts(records: list[dict], methods) -> dict:
    """Per method, the scene check's candidate counts summed over trials: {candidates, removed,
    removed_fraction, table, cloud, occluded} (all zero when the check was off)."""
    totals = {}
    for method in methods:
        sums = {"kept": 0, "table": 0, "cloud": 0, "occluded": 0}
        for record in records:
            if record["method"] == method:
                for name, value in (record.get("scene_check") or {}).items():
                    sums[name] = sums.get(name, 0) + int(value)
        candidates = sum(sums.values())
        removed = candidates - sums["kept"]
        totals[method] = {"candidates": candidates, "removed": removed,
                          "removed_fraction": round(removed / candidates, 4) if candidates else 0.0,
                          "table": sums["table"], "cloud": sums["cloud"], "occluded": sums["occluded"]}
    return totals


def summarize(records: list[dict], object_names, methods, seeds) -> dict:
    """The results document from per-trial records.

    ``average_success[method]``: the mean over seeds of that seed's success fraction over all trials
    of all objects; ``std[method]``: the standard deviation of those per-seed fractions (ddof = 1; 0
    with one seed); ``per_object[object][method]``: success fraction over all seeds' trials;
    ``per_seed[seed][method]``: each seed's fraction; ``outcomes[method][outcome]``: counts;
    ``average_success_rise[method]``: the same mean as ``average_success`` by the paper's criterion (the
    object rose more than 15 cm, held or not).
    """
    per_seed = {str(s): {} for s in seeds}
    per_object = {name: {} for name in object_names}
    outcomes = {m: {} for m in methods}
    for method in methods:
        mine = [r for r in records if r["method"] == method]
        for seed in seeds:
            rows = [r for r in mine if r["seed"] == seed]
            per_seed[str(seed)][method] = float(np.mean([r["success"] for r in rows])) if rows else float("nan")
        for name in object_names:
            rows = [r for r in mine if r["object"] == name]
            per_object[name][method] = float(np.mean([r["success"] for r in rows])) if rows else float("nan")
        for r in mine:
            outcomes[method][r["outcome"]] = outcomes[method].get(r["outcome"], 0) + 1
    average, spread, risen = {}, {}, {}
    for method in methods:
        values = np.array([per_seed[str(s)][method] for s in seeds])
        average[method] = float(values.mean())
        spread[method] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        risen[method] = float(np.mean([np.mean([bool(r.get("risen", False)) for r in records
                                                if r["method"] == method and r["seed"] == seed] or [np.nan])
                                       for seed in seeds]))
    return {"average_success": average, "average_success_rise": risen, "per_object": per_object, "seeds": list(seeds), "std": spread,
            "std_ddof": 1, "per_seed": per_seed, "outcomes": outcomes, "methods": list(methods),
            "objects": list(object_names)}


# --- MAGD and coverage (the paper's ablation table) -----------------------------------------------

# Generators compared in the ablation: name -> checkpoint sub-directory and kind.
METRIC_GENERATORS = {
    "dexgan": (GENERATOR_SUBDIR, "generator"),
    "ffhnet": (FFHNET_SUBDIR, "ffhnet"),
    "cgan": (CGAN_SUBDIR, "generator"),
}


def generator_metrics(data_dir, model_dir=None, split: str = "test", num_samples: int = 100,
                      max_items: int | None = None, seed: int = 0, device: str = "cpu") -> dict:
    """MAGD and coverage (dexdrake.learning.metrics) of each generator present in the model directory
    (dexgan: generator/, ffhnet: ffhnet/, the vanilla cGAN: cgan/generator/) against the lifted grasps
    of `split` of the dataset at `data_dir`; -> {name: MagdResult.to_dict() + "checkpoint"}.
    Generators not present are left out; none present is an error."""
    from dexdrake.learning import checkpoints, dataset, metrics  # lazy: CLI start-up (see the imports)

    directory, default = model_directory(model_dir)
    present = {name: directory / subdir for name, (subdir, _) in METRIC_GENERATORS.items()
               if (directory / subdir / "config.yaml").is_file()}
    if not present:
        where = "the shipped default model" if default else str(directory)
        raise DexdrakeError(f"--metrics needs a generator checkpoint ({', '.join(s for s, _ in METRIC_GENERATORS.values())}) "
                            f"in {where}; pass --model DIR from `dexdrake train`")
    data = dataset.open_dataset(data_dir)
    # Each view is compared with the grasps lifted in the resting pose it shows (ObjectRecord.by_pose).
    items = metrics.items_from_objects(data.split(split, by_pose=True), max_items=max_items, seed=seed)
    if not items:
        raise DexdrakeError(f"split {split!r} of {data_dir} has no view with a lifted grasp to compare against; "
                            "pass a dataset with that split (--data) or another --metrics-split")
    results = {}
    for name, path in present.items():
        network = checkpoints.load(path, expected_kind=METRIC_GENERATORS[name][1], device=device)
        if network.config.bps_dim != data.bps_dim:
            raise DexdrakeError(f"{path} expects BPS length {network.config.bps_dim}, the dataset has {data.bps_dim}")
        summary = metrics.evaluate_generator(network, items, num_samples=num_samples, seed=seed).to_dict()
        # The shipped model by its scenario name, so a report never holds this machine's folders.
        summary["checkpoint"] = f"pretrained://{METRIC_GENERATORS[name][0]}" if default else str(path)
        summary["split"] = split
        summary["samples_per_item"] = int(num_samples)
        results[name] = summary
    return results
