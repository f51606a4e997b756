"""`dexdrake datagen --out DIR --relabel`: execute a proposal dataset's stored grasps again with today's
lift trial and hand commands, and rewrite their labels in place.

A proposal's label is the outcome of executing it (dexdrake.datagen.proposals, step 4). When a change to
the execution alters some outcomes without changing what a proposal is (the scene, the grasp, the trial's
settings in plan.json), the shards keep their grasps and views and only their labels are stale: each
shard records the execution that labelled it as ``meta_label_version`` (absent: 1;
`proposals.LABEL_VERSION` is today's). A relabel run re-executes, shard by shard on the Dask workers,
every grasp of the chosen proposers in each shard of an older version, at the shard's resting pose as
its views recorded it (`recorded_rest`: this machine may order near-tied stable poses another
way) with the plan's lift trial (the `run_lift_trial` call the shard was made with), and this process
rewrites the shard's outcomes and rises, stamps the version, the proposers re-executed and how many
labels changed, and moves it into place atomically (a copy in the staging folder first). Grasps of the
other proposers keep their labels. An interrupted or stopped run resumes: shards of today's version are
skipped. The summary (summary.json / .md) is rewritten from the shards at the end.

Only the labels change: a relabelled shard is still the shard of its spec (seed, object, views), so the
plan and a later resumed proposal run accept it. The shard stores its grasps in float32, so a grasp
executed again from it is not the bit-identical trial: with an unchanged execution the outcomes come back
(48 of 48 generated proposals of proposals_train_v3 in session 20; tests/test_relabel.py) and the rises
agree to about a millimetre.
"""

from __future__ import annotations

import dataclasses as dc
import os
import shutil
import time
from pathlib import Path

import h5py
import numpy as np

from dexdrake.datagen import runner, shards as shard_lib
# The shard attribute holding the execution version that labelled it, and how it is read: the proposal run's.
from dexdrake.datagen.proposals import LABEL_VERSION_ATTRIBUTE, label_version
from dexdrake.errors import DexdrakeError

# The attributes a relabel adds.
RELABELLED_PROPOSERS_ATTRIBUTE = "meta_relabelled_proposers"
RELABEL_TRIALS_ATTRIBUTE = "meta_relabel_trials"
RELABEL_CHANGED_ATTRIBUTE = "meta_relabel_changed"


@dc.dataclass
class RelabelOptions:
    """One relabel run of the proposal dataset in `out` (how it runs; what it does is fixed by the plan)."""

    out: Path
    # Proposers (dexdrake.learning.proposal_data.PROPOSERS names) whose grasps are executed again.
    proposers: tuple[str, ...] = ("generator", "heuristic", "part")
    workers: int = 2
    scheduler: str | None = None
    retries: int = 2
    progress: bool = True
    # Stop after this many seconds (None: run to the end); finished shards are kept.
    stop_after: float | None = None


def recorded_rest(obj, spec: shard_lib.ShardSpec, X_WCamera, X_CO) -> dict:
    """How the object rested when a shard's view was recorded (R_WO = R_WCamera · R_CO), as the lift
    trial's keyword arguments: the shard's own ``stable_pose_index`` and ``yaw`` when this machine's
    `obj.stable_poses()` give that rotation (the trial the shard was made with, bit for bit), else the
    index and yaw of this machine's pose that does, else ``resting_pose``: the recorded rotation rested
    on the table as every stable pose is (`view_cache.recorded_pose_on_table`). The stable-pose solver
    orders near-ties another way and turns near-symmetric hulls differently on other machines (trimesh /
    qhull versions: the cylinder's two ends have probabilities equal to 1e-16), and a trial at the
    shard's index would rest such an object upside down."""
    from dexdrake.datagen.view_cache import X_CO_TOLERANCE, recorded_pose_on_table, stored_rotation
    from dexdrake.datagen.views import object_pose_on_table

    R_WO = stored_rotation(X_WCamera, X_CO)
    poses = obj.stable_poses()
    if 0 <= spec.stable_pose_index < len(poses) and np.allclose(
            object_pose_on_table(poses[spec.stable_pose_index][0], spec.yaw)[:3, :3], R_WO, atol=X_CO_TOLERANCE):
        return {"stable_pose_index": spec.stable_pose_index, "yaw": float(spec.yaw)}
    for index, (X_TO, _) in enumerate(poses):
        turn = R_WO @ np.asarray(X_TO, dtype=float)[:3, :3].T  # Rz(yaw) when this pose is the recorded one
        yaw = float(np.arctan2(turn[1, 0], turn[0, 0]))
        if np.allclose(object_pose_on_table(X_TO, yaw)[:3, :3], R_WO, atol=X_CO_TOLERANCE):
            return {"stable_pose_index": index, "yaw": yaw}
    return {"resting_pose": recorded_pose_on_table(obj, [X_WCamera], [X_CO], spec.name)}


def relabel_shard(spec: shard_lib.ShardSpec, directory: str, settings, proposer_codes: tuple[int, ...]) -> dict:
    """Execute the grasps of ``proposer_codes`` stored in plan spec ``spec``'s shard of ``directory``
    again. -> {"indices", "outcomes" (codes), "rise" (m), "changed", "wall_time"}. Runs on a Dask worker."""
    from dexdrake.datagen.lift_trial import run_lift_trial
    from dexdrake.datagen.proposals import _evaluation_config
    from dexdrake.learning.dataset import OUTCOMES, SHARD_SUFFIX
    from dexdrake.learning.proposal_data import read_proposal_shard
    from dexdrake.objects import get_object

    start = time.perf_counter()
    _, proposals = read_proposal_shard(Path(directory) / f"{spec.name}{SHARD_SUFFIX}")
    record = proposals.record
    lift_config = _evaluation_config(settings).lift_config()
    obj = get_object(spec.source)
    indices = np.flatnonzero(np.isin(proposals.grasp_proposer, proposer_codes))
    if len(indices):  # every grasp belongs to one of the shard's views
        rest = recorded_rest(obj, spec, record.view_X_WCamera[0], record.view_X_CO[0])
    outcomes = np.zeros(len(indices), dtype=np.uint8)
    rise = np.zeros(len(indices), dtype=np.float32)
    for row, k in enumerate(indices):
        X_OG = np.eye(4)
        X_OG[:3, :3] = record.grasp_rotations[k]
        X_OG[:3, 3] = record.grasp_translations[k]
        result = run_lift_trial(obj, X_OG, np.asarray(record.grasp_joints[k], dtype=float),
                                config=lift_config, **rest)
        outcomes[row] = OUTCOMES.index(result.outcome)
        rise[row] = result.object_rise
        if row == 0:
            shard_lib._test_hooks(spec.name)
    if not len(indices):
        shard_lib._test_hooks(spec.name)
    changed = int(np.count_nonzero(outcomes != record.grasp_outcomes[indices]))
    return {"indices": indices, "outcomes": outcomes, "rise": rise, "changed": changed,
            "wall_time": round(time.perf_counter() - start, 4)}


def write_relabelled(path: Path, name: str, result: dict, proposers: tuple[str, ...], version: int) -> None:
    """Rewrite shard ``path`` (object ``name``) with ``result``'s labels and the relabel's attributes:
    a copy in the dataset's staging folder is changed, synced and moved over the shard."""
    from dexdrake.learning.proposal_data import STAGING_PREFIX

    staging = path.parent / f"{STAGING_PREFIX}{os.getpid()}.tmp"
    staging.mkdir(exist_ok=True)
    copy = staging / path.name
    try:
        shutil.copyfile(path, copy)
        with h5py.File(copy, "r+") as file:
            grasps = file["objects"][name]["grasps"]
            indices = np.asarray(result["indices"], dtype=np.int64)
            if len(indices):
                outcomes, rise = grasps["outcomes"][()], grasps["rise"][()]
                outcomes[indices] = result["outcomes"]
                rise[indices] = result["rise"]
                grasps["outcomes"][...] = outcomes
                grasps["rise"][...] = rise
            file.attrs[LABEL_VERSION_ATTRIBUTE] = int(version)
            file.attrs[RELABELLED_PROPOSERS_ATTRIBUTE] = ",".join(proposers)
            file.attrs[RELABEL_TRIALS_ATTRIBUTE] = int(len(indices))
            file.attrs[RELABEL_CHANGED_ATTRIBUTE] = int(result["changed"])
            file.flush()
            os.fsync(file.id.get_vfd_handle())
        os.replace(copy, path)
    finally:
        if copy.exists():
            copy.unlink()
        try:
            staging.rmdir()
        except OSError:
            pass


def run_relabel(options: RelabelOptions) -> dict:
    """Relabel (or resume relabelling) the proposal dataset in `options.out` (module docstring); -> its
    summary, with ``relabel`` (this run's shards, trials and changed labels) added."""
    from dexdrake.datagen.proposals import (
        LABEL_VERSION,
        build_proposal_summary,
        load_proposal_shard,
        read_proposal_plan,
        remove_stale_staging,
        write_proposal_summary,
    )
    from dexdrake.learning.dataset import SHARD_SUFFIX
    from dexdrake.learning.proposal_data import PROPOSERS

    start = time.perf_counter()
    out = Path(options.out)
    unknown = [name for name in options.proposers if name not in PROPOSERS]
    if unknown or not options.proposers:
        raise DexdrakeError(f"--relabel-proposers: {', '.join(unknown) or 'none given'}; choose from {', '.join(PROPOSERS)}")
    if not (out / "plan.json").is_file():
        raise DexdrakeError(f"{out} has no plan.json: --relabel needs a proposal dataset made by "
                            "`dexdrake datagen --proposals MODEL --out DIR`")
    plan = read_proposal_plan(out)
    remove_stale_staging(out)
    codes = tuple(PROPOSERS.index(name) for name in options.proposers)
    pending, missing, current = [], 0, 0
    for spec in plan.shards:
        reason, attributes, _ = load_proposal_shard(out, spec)
        if reason is not None:
            missing += 1
        elif label_version(attributes) >= LABEL_VERSION:
            current += 1
        else:
            pending.append(spec)
    if missing:
        runner._log(f"{missing} of {len(plan.shards)} shards are missing or unreadable and are not relabelled; "
                    "the proposal run's own command makes them (with today's labels)")
    if current:
        runner._log(f"{current} shards already carry label version {LABEL_VERSION}; skipping them")
    run = {"trials": 0, "shards": 0, "workers": 0, "failed": {}, "changed": 0}

    def record_shard(spec, result) -> str:
        path = out / f"{spec.name}{SHARD_SUFFIX}"
        write_relabelled(path, spec.object_name, result, tuple(options.proposers), LABEL_VERSION)
        run["trials"] += len(result["indices"])
        run["shards"] += 1
        run["changed"] += result["changed"]
        elapsed = max(time.perf_counter() - start, 1e-9)
        return f"{run['trials'] / elapsed:.2f} trials/s, changed {run['changed']} of {run['trials']}"

    def summarize() -> dict:
        summary = build_proposal_summary(out, plan, run, time.perf_counter() - start)
        summary["relabel"] = {"label_version": LABEL_VERSION, "proposers": list(options.proposers),
                              "shards_relabelled": run["shards"], "trials": run["trials"],
                              "labels_changed": run["changed"], "shards_left": len(pending) - run["shards"],
                              "failed": dict(run["failed"])}
        write_proposal_summary(out, summary)
        return summary

    if pending:
        with runner.summary_if_interrupted(run, summarize):
            runner.run_shards(options, out, pending, relabel_shard, (str(out), plan.settings, codes), run,
                              key_prefix="relabel", description="datagen relabel", on_result=record_shard)
    return summarize()
