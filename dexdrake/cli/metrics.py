"""`dexdrake metrics`: MAGD and coverage of a trained generator on a dataset split (the paper's metrics);
`dexdrake metrics evaluator`: an evaluator's ROC AUC and its pick against the oracle on a proposal dataset
(dexdrake.learning.evaluator_report)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dexdrake.cli.arguments import check_device, device, int_range, model_path, positive_int, seed

# The folders of a model folder that hold a generator, in the order they are tried.
GENERATOR_DIRECTORIES = ("generator", "ffhnet")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "metrics", help="MAGD and coverage of a generator on a held-out split",
        description="MAGD (nearest-translation match; translation, rotation, joint distances) and coverage.",
    )
    parser.add_argument("what", nargs="?", choices=("generator", "evaluator"), default="generator",
                        help="generator (default): MAGD and coverage; evaluator: ROC AUC and, per scene, the evaluator's "
                             "pick against the best of the same candidates, on a proposal dataset "
                             "(dexdrake datagen --proposals) of held-out objects")
    parser.add_argument("--data", required=True, help="dataset directory (HDF5 shards; for evaluator a proposal "
                        "dataset, or several separated by commas)")
    parser.add_argument("--model", type=model_path, default=None,
                        help="generator: a generator/ffhnet checkpoint (a path or pretrained://NAME) or a model folder "
                             "with generator/ or ffhnet/ (default: the shipped generator); evaluator: an evaluator checkpoint "
                             "or a model folder with evaluator/ (default: the shipped model)")
    parser.add_argument("--criterion", choices=("lifted", "risen"), default="lifted",
                        help="evaluator only: success = lifted and held (default) or the paper's rise > 15 cm")
    parser.add_argument("--report", default=None, metavar="FILE",
                        help="evaluator only: also write the report as Markdown to FILE")
    parser.add_argument("--split", default="test", help="dataset split (default: test)")
    parser.add_argument("--n", type=int_range(1, 100_000), default=100, help="generated grasps per evaluation item (default 100)")
    parser.add_argument("--items", type=positive_int, default=None, help="evaluate this many random views (default: all)")
    parser.add_argument("--seed", type=seed, default=0, help="seed for the latents and the item choice")
    parser.add_argument("--mix-poses", action="store_true",
                        help="compare with the lifted grasps of every resting pose of the object, not only the view's own")
    parser.add_argument("--device", type=device, default="cpu", help="torch device (default cpu)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    import torch

    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import checkpoints, dataset, metrics

    check_device(args.device)
    if args.what == "evaluator":
        return _run_evaluator(args)
    path = checkpoints.checkpoint_folder(args.model, GENERATOR_DIRECTORIES)
    kind, _, _ = checkpoints.read_config(path)
    if kind not in ("generator", "ffhnet"):
        raise DexdrakeError(f"{path} holds a {kind} checkpoint; metrics need a generator or an ffhnet checkpoint")
    network = checkpoints.load(path, kind, args.device)
    data = dataset.open_dataset(args.data)
    items = metrics.items_from_objects(data.split(args.split, by_pose=not args.mix_poses), max_items=args.items, seed=args.seed)
    if not items:
        raise DexdrakeError(f"split {args.split!r} of {args.data} has no view with a lifted grasp to compare against")
    if network.config.bps_dim != data.bps_dim:
        raise DexdrakeError(f"{path} expects BPS length {network.config.bps_dim}, the dataset has {data.bps_dim}")
    with torch.no_grad():
        result = metrics.evaluate_generator(network, items, num_samples=args.n, seed=args.seed)
    document = {"model": str(path), "kind": kind, "split": args.split, "samples_per_item": args.n, **result.to_dict(),
                "sums_note": "translation_squared_sum and joints_squared_sum sum squared distances (released code); rotation_sum sums angles in rad"}
    if args.json:
        print(json.dumps(document, indent=2))
    else:
        rows = [
            ("items", f"{result.num_items}"), ("generated grasps", f"{result.num_generated}"),
            ("translation mean (m)", f"{result.translation_mean:.4f}"), ("rotation mean (rad)", f"{result.rotation_mean:.4f}"),
            ("joints mean (rad)", f"{result.joints_mean:.4f}"), ("translation sum of squares (m^2)", f"{result.translation_squared_sum:.4f}"),
            ("rotation sum (rad)", f"{result.rotation_sum:.2f}"), ("joints sum of squares (rad^2)", f"{result.joints_squared_sum:.4f}"),
            ("coverage", f"{100 * result.coverage:.2f} %"),
        ]
        width = max(len(name) for name, _ in rows)
        for name, value in rows:
            print(f"{name:<{width}}  {value}")
    return 0


def _run_evaluator(args) -> int:
    """`dexdrake metrics evaluator`: the evaluator report on a proposal dataset's split."""
    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import checkpoints, evaluator_report
    from dexdrake.learning.proposal_data import read_proposals

    path = checkpoints.checkpoint_folder(args.model, "evaluator")
    network = checkpoints.load(path, "evaluator", args.device)
    proposals = read_proposals(args.data, split=args.split)
    if network.config.bps_dim != proposals[0].record.bps_dim:
        raise DexdrakeError(f"{path} expects BPS length {network.config.bps_dim}, the proposals have {proposals[0].record.bps_dim}")
    scores = evaluator_report.score_proposals(proposals, evaluator_report.evaluator_scorer(network, args.device))
    report = evaluator_report.evaluator_report(proposals, scores, criterion=args.criterion)
    report = {"model": str(path), "data": str(args.data), "split": args.split, **report}
    text = evaluator_report.report_markdown(report, title=f"Evaluator {path} on the proposals of {args.data} ({args.split})")
    if args.report:
        Path(args.report).write_text(text)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        sys.stdout.write(text)
    return 0
