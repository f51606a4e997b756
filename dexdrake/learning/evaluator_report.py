"""How well an evaluator ranks proposals it has to rank: ROC AUC and its pick against the oracle, on a
proposal dataset (dexdrake.learning.proposal_data) of held-out objects (`dexdrake metrics evaluator`).

A scene is one (object, view) of the dataset with the executed candidates proposed for it. Per scene:
the evaluator's pick is its highest-scored candidate (ties: the first); the oracle succeeds when any
candidate succeeded; a random pick succeeds at the scene's success rate. Per candidate pool (all
candidates, the generator's, the heuristic's: what ``*+evaluator`` ranks in `dexdrake evaluate`) the
report gives the AUC over its candidates and, over the scenes that have candidates of the pool, the
rates of the pick, the oracle and a random pick. Success is "lifted" (lifted and held, the default) or
"risen" (the paper's rise > 15 cm). Pure numpy; the scorer is any callable.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.learning.proposal_data import PROPOSERS

POOLS = ("all", *PROPOSERS)
CRITERIA = ("lifted", "risen")


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve of `scores` (N,) for binary `labels` (N,): the probability that a random
    positive scores above a random negative, ties counting one half (Mann-Whitney U); NaN without both
    classes."""
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1).astype(bool)
    if scores.shape != labels.shape:
        raise DexdrakeError(f"roc_auc: {scores.shape[0]} scores but {labels.shape[0]} labels")
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if positives == 0 or negatives == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores), dtype=np.float64)
    sorted_scores = scores[order]
    # Average ranks (1-based) over runs of equal scores.
    starts = np.flatnonzero(np.concatenate([[True], sorted_scores[1:] != sorted_scores[:-1]]))
    ends = np.concatenate([starts[1:], [len(scores)]])
    for start, end in zip(starts, ends):
        ranks[order[start:end]] = 0.5 * (start + end + 1)
    return float((ranks[labels].sum() - positives * (positives + 1) / 2.0) / (positives * negatives))


def score_proposals(proposals, scorer: Callable, batch: int = 4096) -> list[np.ndarray]:
    """Per ProposalRecord, the scorer's scores (G,) of its grasps, each in its scene view's centroid frame.

    scorer(bps (B, D) float32, rotation (B, 9) row-major R_CG, translation (B, 3) p_CG, joints (B, 12) rad)
    -> (B,) scores."""
    from dexdrake.learning.dataset import _centroid_frame  # lazy: this module is pure numpy (docstring)

    out = []
    for p in proposals:
        record = p.record
        R_CG, p_CG = _centroid_frame(record.view_X_CO[p.grasp_view], record.grasp_rotations.astype(np.float64),
                                     record.grasp_translations.astype(np.float64))
        scores = np.zeros(p.num_grasps)
        for start in range(0, p.num_grasps, batch):
            rows = slice(start, start + batch)
            scores[rows] = np.asarray(scorer(record.view_bps[p.grasp_view[rows]].astype(np.float32),
                                             R_CG[rows].reshape(-1, 9).astype(np.float32),
                                             p_CG[rows].astype(np.float32),
                                             record.grasp_joints[rows].astype(np.float32)),
                                      dtype=np.float64).reshape(-1)
        out.append(scores)
    return out


def evaluator_report(proposals, scores, criterion: str = "lifted") -> dict:
    """The report (module docstring) of `scores` (per ProposalRecord, (G,) as `score_proposals` gives)
    -> a JSON-ready dict: ``pools`` {pool: auc, candidates, positives, scenes, pick_rate, oracle_rate,
    random_rate, picks_matching_oracle} and ``scenes`` (one row per scene, all pools)."""
    if criterion not in CRITERIA:
        raise DexdrakeError(f"unknown success criterion {criterion!r}; use one of {', '.join(CRITERIA)}")
    if len(scores) != len(proposals):
        raise DexdrakeError(f"{len(proposals)} proposal records but {len(scores)} score arrays")
    pools = {pool: {"scores": [], "labels": [], "scenes": 0, "pick": 0, "oracle": 0, "random": 0.0} for pool in POOLS}
    scenes = []
    for p, score in zip(proposals, scores):
        record = p.record
        success = record.positive_mask if criterion == "lifted" else record.risen_mask
        for view in range(p.num_scenes):
            in_scene = p.grasp_view == view
            row = {"object": p.name, "view": int(view)}
            for pool in POOLS:
                mask = in_scene if pool == "all" else in_scene & p.proposer_mask(pool)
                index = np.flatnonzero(mask)
                if len(index) == 0:
                    row[pool] = None
                    continue
                chosen = index[int(np.argmax(score[index]))]
                entry = pools[pool]
                entry["scenes"] += 1
                entry["pick"] += int(success[chosen])
                entry["oracle"] += int(success[index].any())
                entry["random"] += float(success[index].mean())
                row[pool] = {"candidates": int(len(index)), "successes": int(success[index].sum()),
                             "pick_success": bool(success[chosen]), "pick_score": round(float(score[chosen]), 6)}
            scenes.append(row)
        for pool in POOLS:
            mask = np.ones(p.num_grasps, bool) if pool == "all" else p.proposer_mask(pool)
            pools[pool]["scores"].append(score[mask])
            pools[pool]["labels"].append(success[mask])
    summary = {}
    for pool, entry in pools.items():
        labels = np.concatenate(entry["labels"]) if entry["labels"] else np.zeros(0, bool)
        values = np.concatenate(entry["scores"]) if entry["scores"] else np.zeros(0)
        count = entry["scenes"]
        auc = roc_auc(values, labels)
        summary[pool] = {
            "auc": None if np.isnan(auc) else round(auc, 4), "candidates": int(len(labels)),
            "positives": int(labels.sum()), "scenes": count,
            "pick_rate": round(entry["pick"] / count, 4) if count else None,
            "oracle_rate": round(entry["oracle"] / count, 4) if count else None,
            "random_rate": round(entry["random"] / count, 4) if count else None,
            "picks": entry["pick"], "oracle_scenes": entry["oracle"],
        }
    return {"criterion": criterion, "objects": [p.name for p in proposals], "pools": summary, "scenes": scenes}


def evaluator_scorer(network, device: str = "cpu") -> Callable:
    """A scorer (`score_proposals`) of a DexEvaluator module: sigmoid of its logits, in eval mode."""
    import torch  # lazy: this module is pure numpy (docstring)

    network = network.to(device).eval()

    def scorer(bps, rotation, translation, joints):
        with torch.no_grad():
            logits = network(torch.as_tensor(bps, device=device), torch.as_tensor(rotation, device=device),
                             torch.as_tensor(translation, device=device), torch.as_tensor(joints, device=device))
        return torch.sigmoid(logits.reshape(-1)).cpu().numpy()

    return scorer


def report_markdown(report: dict, title: str = "Evaluator on proposals") -> str:
    """The report as a short Markdown text: one line per pool, then one per scene."""
    lines = [f"# {title}", "", f"success = {report['criterion']}; objects: {', '.join(report['objects'])}", "",
             "| candidates | ROC AUC | scenes | evaluator's pick | oracle (any candidate) | random pick |",
             "|---|---:|---:|---:|---:|---:|"]
    for pool, row in report["pools"].items():
        if not row["scenes"]:
            continue
        auc = "-" if row["auc"] is None else f"{row['auc']:.3f}"
        lines.append(f"| {pool} ({row['candidates']}, {row['positives']} succeeded) | {auc} | {row['scenes']} | "
                     f"{row['pick_rate']:.1%} ({row['picks']}) | {row['oracle_rate']:.1%} ({row['oracle_scenes']}) | "
                     f"{row['random_rate']:.1%} |")
    lines += ["", "| object | view | candidates | succeeded | pick succeeded | pick score |", "|---|---:|---:|---:|---|---:|"]
    for row in report["scenes"]:
        cell = row["all"]
        if cell is None:
            continue
        lines.append(f"| {row['object']} | {row['view']} | {cell['candidates']} | {cell['successes']} | "
                     f"{'yes' if cell['pick_success'] else 'no'} | {cell['pick_score']:.3f} |")
    return "\n".join(lines) + "\n"
