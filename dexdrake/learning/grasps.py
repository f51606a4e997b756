"""`GraspCandidates`: a batch of hand grasps as arrays, in one named frame.

A grasp is the pose of the hand's grasp frame G (`palm_link_robotiq`, +x = approach direction) in some
frame F, plus the 12 joint angles in the paper's order (dexdrake.hand.JOINT_NAMES). Tensor contract:

    rotations     (N, 3, 3)  R_FG, columns are G's axes expressed in F
    translations  (N, 3)     p_FG in metres
    joints        (N, 12)    radians
    scores        (N,)       evaluator probability in [0, 1], NaN where not scored

Pure numpy: this type crosses from learning/ into the Drake systems.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

NUM_JOINTS = 12
# The most grasps generated for one cloud in one call: 100,000 take about 0.3 GB of activations and 2 s on
# 2 CPU cores with the shipped model (1 GB peak for the whole process); more is refused, not swapped.
MAX_GRASPS_PER_CLOUD = 100_000


@dc.dataclass(frozen=True)
class GraspCandidates:
    """N grasps in frame `frame` (for example "centroid", "object", "world", "camera")."""

    rotations: np.ndarray
    translations: np.ndarray
    joints: np.ndarray
    scores: np.ndarray
    frame: str = "centroid"

    def __post_init__(self):
        rotations = np.asarray(self.rotations, dtype=np.float64).reshape(-1, 3, 3)
        count = rotations.shape[0]
        translations = np.asarray(self.translations, dtype=np.float64).reshape(count, 3)
        joints = np.asarray(self.joints, dtype=np.float64).reshape(count, NUM_JOINTS)
        scores = np.asarray(self.scores, dtype=np.float64).reshape(count)
        for name, value in (("rotations", rotations), ("translations", translations), ("joints", joints)):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"GraspCandidates.{name} contains NaN or inf")
        object.__setattr__(self, "rotations", rotations)
        object.__setattr__(self, "translations", translations)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "scores", scores)

    @classmethod
    def unscored(cls, rotations, translations, joints, frame: str = "centroid") -> "GraspCandidates":
        count = np.asarray(rotations).reshape(-1, 3, 3).shape[0]
        return cls(rotations, translations, joints, np.full(count, np.nan), frame)

    @classmethod
    def empty(cls, frame: str = "centroid") -> "GraspCandidates":
        return cls(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, NUM_JOINTS)), np.zeros(0), frame)

    def __len__(self) -> int:
        return self.rotations.shape[0]

    def __getitem__(self, index) -> "GraspCandidates":
        """Index, slice, boolean mask or index array; always returns a GraspCandidates."""
        index = np.atleast_1d(np.arange(len(self))[index])
        return GraspCandidates(
            self.rotations[index], self.translations[index], self.joints[index], self.scores[index], self.frame
        )

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) homogeneous transforms X_FG."""
        poses = np.tile(np.eye(4), (len(self), 1, 1))
        poses[:, :3, :3] = self.rotations
        poses[:, :3, 3] = self.translations
        return poses

    def with_scores(self, scores) -> "GraspCandidates":
        return dc.replace(self, scores=np.asarray(scores, dtype=np.float64))

    def transformed(self, X_HF: np.ndarray, frame: str) -> "GraspCandidates":
        """The same grasps expressed in frame H, given the 4x4 pose X_HF of this batch's frame F in H."""
        X_HF = np.asarray(X_HF, dtype=np.float64)
        R_HF, p_HF = X_HF[:3, :3], X_HF[:3, 3]
        return GraspCandidates(
            R_HF @ self.rotations, self.translations @ R_HF.T + p_HF, self.joints, self.scores, frame
        )

    def distinct(self) -> "GraspCandidates":
        """The grasps without exact repeats (same rotation, translation and joints as an earlier one), in
        their order. A set generator repeats its slots once more grasps are asked for than it has
        (DexGenerator.sample); checking, scoring or planning a repeat again only costs time."""
        if len(self) < 2:
            return self
        rows = np.concatenate([self.rotations.reshape(len(self), -1), self.translations, self.joints], axis=1)
        _, first = np.unique(np.ascontiguousarray(rows), axis=0, return_index=True)
        return self if len(first) == len(self) else self[np.sort(first)]

    def score_order(self) -> np.ndarray:
        """The indices that sort the grasps best first, unscored (NaN) ones last (ties keep their order)."""
        return np.argsort(np.where(np.isnan(self.scores), -np.inf, -self.scores), kind="stable")

    def sorted_by_score(self) -> "GraspCandidates":
        """Best first; unscored (NaN) grasps last."""
        return self[self.score_order()]

    def filter(self, threshold: float | None = None, top_k: int | None = None) -> "GraspCandidates":
        """Grasps with score >= threshold (when given), best first, at most top_k of them."""
        result = self.sorted_by_score()
        if threshold is not None:
            result = result[result.scores >= threshold]
        if top_k is not None:
            result = result[: max(int(top_k), 0)]
        return result

    @staticmethod
    def concatenate(batches: list["GraspCandidates"]) -> "GraspCandidates":
        frames = {batch.frame for batch in batches}
        if len(frames) > 1:
            raise ValueError(f"cannot concatenate grasps in different frames: {sorted(frames)}")
        if not batches:
            return GraspCandidates.empty()
        return GraspCandidates(
            np.concatenate([b.rotations for b in batches]),
            np.concatenate([b.translations for b in batches]),
            np.concatenate([b.joints for b in batches]),
            np.concatenate([b.scores for b in batches]),
            batches[0].frame,
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The on-disk form: float32 arrays keyed like the dataset (see docs/dataset.md)."""
        return {
            "rotations": self.rotations.astype(np.float32),
            "translations": self.translations.astype(np.float32),
            "joints": self.joints.astype(np.float32),
            "scores": self.scores.astype(np.float32),
        }

    @classmethod
    def from_arrays(cls, arrays, frame: str) -> "GraspCandidates":
        count = np.asarray(arrays["rotations"]).reshape(-1, 3, 3).shape[0]
        scores = arrays["scores"] if "scores" in arrays else np.full(count, np.nan)
        return cls(arrays["rotations"], arrays["translations"], arrays["joints"], scores, frame)

    def to_json(self) -> list[dict]:
        """One dict per grasp (`rotation` 3x3 row-major, `translation`, `joints`, `score`), for --json."""
        return [
            {
                "rotation": self.rotations[i].round(6).tolist(),
                "translation": self.translations[i].round(6).tolist(),
                "joints": self.joints[i].round(6).tolist(),
                "score": None if np.isnan(self.scores[i]) else round(float(self.scores[i]), 6),
            }
            for i in range(len(self))
        ]
