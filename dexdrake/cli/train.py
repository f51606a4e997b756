"""`dexdrake train {gan,vae,evaluator,all}`: train a model (or a whole model folder) from a dataset (docs/dataset.md).

Writes checkpoints under --out (generator/ + discriminator/, ffhnet/ or evaluator/), metrics.csv and
training_state.pt for --resume. The settings are a recipe (`dexdrake.learning.recipes`): the model's
defaults, then ``--config FILE`` (a recipe YAML; ``configs/pretrained.yaml`` is the shipped model's),
``--config_text`` overrides, then the flags given here; the resolved recipe is stored in every
checkpoint's metadata (``recipe``). An --out that already holds files is refused before training starts,
unless --resume (continue that run) or --force (overwrite it). Defaults are the paper's settings (Adam at
1e-4; DexGANGrasp's and FFHNet's released epochs and batch sizes) except the GAN's distance target:
chamfer by default, `--distance-target paired` for the paper's (docs/training.md).
"""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import (check_device, check_output_dir, device, float_range, fraction, int_range,
                                    positive_float, positive_int, seed)
from dexdrake.learning.recipes import DISTANCE_TARGETS, MODEL_DEFAULTS, MODELS

# Command-line flag -> recipe key, for the flags that set recipe values (argparse dest -> key).
RECIPE_FLAGS = {
    "split": "split", "epochs": "epochs", "batch_size": "batch_size", "seed": "seed", "lr": "learning_rate",
    "checkpoint_every": "checkpoint_every", "distance_losses": "distance_losses", "distance_target": "distance_target",
    "latent_samples": "latent_samples", "positives_per_item": "positives_per_item",
    "samples_per_view": "samples_per_view", "approach_negatives": "approach_negatives", "mix_poses": "mix_poses",
    "proposals": "proposals", "proposal_share": "proposal_share", "reads_joints": "reads_joints",
    "hidden_width": "hidden_width", "block_width": "block_width", "threads": "threads",
}


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "train", help="train the DexGAN generator, the FFHNet cVAE or the evaluator from a dataset",
        description="Train a model on a dataset written by `dexdrake datagen` (docs/dataset.md). Settings come from "
                    "the model's defaults, then --config FILE, then --config_text, then the flags below.",
    )
    defaults = ", ".join(f"{model} {epochs}" for model, (epochs, _) in MODEL_DEFAULTS.items())
    batches = ", ".join(f"{model} {batch}" for model, (_, batch) in MODEL_DEFAULTS.items())
    parser.add_argument("model", choices=(*MODELS, "all"),
                        help="gan (DexGenerator + discriminator), vae (FFHNet), evaluator, or all: a complete model "
                             "folder (generator/, discriminator/, evaluator/, ffhnet/) from --config's recipes")
    parser.add_argument("--data", required=True, help="dataset directory (HDF5 shards)")
    parser.add_argument("--out", required=True,
                        help="output directory for checkpoints and metrics.csv (new or empty, unless --resume or --force)")
    parser.add_argument("--force", action="store_true",
                        help="train into a non-empty --out, overwriting an earlier run's checkpoints there")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="a training recipe YAML (one recipe, or named ones; e.g. configs/pretrained.yaml)")
    parser.add_argument("--config_name", default=None, metavar="NAME",
                        help="which named recipe of --config (default: the one that trains this model)")
    parser.add_argument("--config_text", default=None, metavar="YAML",
                        help="recipe overrides applied after --config, e.g. '{epochs: 5, learning_rate: 5.0e-4}'")
    parser.add_argument("--split", default=None, help="dataset split to train on (default: train)")
    parser.add_argument("--epochs", type=positive_int, default=None, help=f"epochs (default: {defaults})")
    parser.add_argument("--batch-size", type=int_range(2), default=None, help=f"batch size (default: {batches})")
    parser.add_argument("--seed", type=seed, default=None,
                        help="seed for weights, data order and latents, 0 to 2**32-1 (default 0)")
    parser.add_argument("--device", type=device, default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    parser.add_argument("--lr", type=positive_float, default=None, help="Adam learning rate (default 1e-4)")
    parser.add_argument("--checkpoint-every", type=positive_int, default=None,
                        help="save checkpoints every N epochs (default 5)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    parser.add_argument("--no-distance-losses", dest="distance_losses", action="store_const", const=False, default=None,
                        help="gan only: the vanilla cGAN ablation")
    parser.add_argument(
        "--distance-target", choices=DISTANCE_TARGETS, default=None,
        help="gan only: what the distance losses compare generated grasps with (default chamfer; "
             "paired = the paper's objective, see docs/training.md)",
    )
    parser.add_argument("--latent-samples", type=positive_int, default=None,
                        help="gan only: latents per BPS row per step (default 4 for chamfer, else 1)")
    parser.add_argument("--positives-per-item", type=positive_int, default=None,
                        help="gan only: positives per item for the nearest/chamfer targets (default 16)")
    parser.add_argument("--samples-per-view", type=positive_int, default=None,
                        help="gan and vae: items per view and epoch, each with its own positive grasp (default 1)")
    parser.add_argument("--approach-negatives", type=fraction, default=None, metavar="FRACTION",
                        help="evaluator only: share of the hard negatives made by pushing a lifted grasp 2-5 cm "
                             "into the object along its approach axis (default 0, the paper's mix)")
    parser.add_argument("--reads-joints", action="store_const", const=True, default=None,
                        help="evaluator only: the evaluator reads each grasp's 12 joints beside its pose (default: "
                             "the pose alone, the paper's)")
    parser.add_argument("--proposals", default=None, metavar="DIR",
                        help="evaluator only: a proposal dataset (dexdrake datagen --proposals; several separated by "
                             "commas) whose executed proposals of the split's objects join the mix, paired with their "
                             "own scenes")
    parser.add_argument("--proposal-share", type=fraction, default=None, metavar="FRACTION",
                        help="evaluator only: the share of every epoch's items that are proposals (default 0.3)")
    parser.add_argument("--mix-poses", action="store_const", const=True, default=None,
                        help="pair each view with grasps from every resting pose of its object, not only its own "
                             "(the default keeps a view with the grasps tried in the pose it shows)")
    parser.add_argument("--hidden-width", type=int_range(1, 65536), default=None,
                        help="residual block hidden width (default 256)")
    parser.add_argument("--block-width", type=int_range(1, 65536), default=None,
                        help="residual block output width (default 512)")
    parser.add_argument("--threads", type=int_range(1, 1024), default=None,
                        help="torch CPU threads for the run (default: torch's own; 1 is fastest on a busy machine)")
    parser.add_argument("--stop-after", type=float_range(0.01, 1e6), default=None, metavar="MINUTES",
                        help="stop before an epoch that would end after this many minutes, with the state saved; "
                             "rerun with --resume to go on (for runs longer than a working session)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import dataset, recipes

    if args.model == "all":
        return _run_all(args)
    recipe = recipes.load_recipe(args.model, filename=args.config, name=args.config_name, text=args.config_text,
                                 overrides={key: getattr(args, dest) for dest, key in RECIPE_FLAGS.items()})
    check_device(args.device)
    if args.resume and args.force:
        raise DexdrakeError("pass --resume (continue the run in --out) or --force (overwrite it), not both")
    data = dataset.open_dataset(args.data)
    objects = data.split(recipe.split, by_pose=not recipe.mix_poses)
    # Inputs first, then the output, then the work: an earlier run's weights are not overwritten without a word.
    check_output_dir(args.out, what="--out", force=args.force, allow_existing=args.resume)
    result = _train(recipe, objects, data.bps_dim, args.data, args.out, args, resume=args.resume)
    summary = {
        "model": args.model,
        "out": str(args.out),
        "epochs_completed": result.epochs_completed,
        "stopped": result.stopped,
        "checkpoints": sorted(str(result.out_dir / name) for name in result.networks if (result.out_dir / name).is_dir()),
        "last_epoch_metrics": result.history[-1] if result.history else {},
        "recipe": recipe.to_dict(),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    if result.stopped:
        print(_stopped_line(args.model, result, recipe, args.out), file=sys.stderr)
        return STOPPED_EXIT
    if not args.json:
        print(f"trained {args.model} for {result.epochs_completed} epochs; checkpoints in {args.out}", file=sys.stderr)
    return 0


# The exit status of a run that stopped at --stop-after (its state saved; --resume goes on).
STOPPED_EXIT = 3


def _stopped_line(name: str, result, recipe, out) -> str:
    return (f"dexdrake train: {name} stopped by --stop-after at epoch {result.epochs_completed} of {recipe.epochs} "
            f"(state saved in {out}); rerun the same command with --resume to go on")


def _stop_at(args) -> float | None:
    """The monotonic-clock deadline of --stop-after, set once per command."""
    import time

    if args.stop_after is None:
        return None
    if getattr(args, "_stop_at", None) is None:
        args._stop_at = time.monotonic() + 60.0 * args.stop_after
    return args._stop_at


def _train(recipe, objects, bps_dim: int, data_dir, out, args, *, resume: bool):
    """One training run of ``recipe`` on ``objects`` (a dataset split) into ``out`` -> training.TrainingResult."""
    from dexdrake.learning import training

    metadata = {"dataset": str(data_dir), "split": recipe.split, "views_paired_by_pose": not recipe.mix_poses}
    proposals = None
    if recipe.proposals is not None:
        from dexdrake.errors import DexdrakeError
        from dexdrake.learning.proposal_data import read_proposals

        proposals = read_proposals(recipe.proposals, split=recipe.split)
        dims = {p.record.bps_dim for p in proposals}
        if dims != {bps_dim}:
            raise DexdrakeError(f"proposal dataset {recipe.proposals} has BPS length {sorted(dims)}, the dataset "
                                f"{data_dir} {bps_dim}; make both with the same basis")
        metadata["proposal_grasps"] = sum(p.num_grasps for p in proposals)
    return training.train_recipe(recipe, objects, bps_dim, out, device=args.device, progress=not args.no_progress,
                                 resume=resume, metadata=metadata, proposals=proposals, stop_at=_stop_at(args))


def _run_all(args) -> int:
    """`train all`: every recipe of a model folder (MODEL_FOLDER_RECIPES), trained under --out/runs/NAME and
    assembled into --out as generator/, discriminator/, evaluator/ and ffhnet/ (what --model DIR takes)."""
    from pathlib import Path

    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import checkpoints, dataset, recipes, training

    if args.config is None:
        raise DexdrakeError("`train all` needs --config FILE with recipes named generator, evaluator and ffhnet "
                            "(e.g. configs/pretrained.yaml)")
    given = [f"--{dest.replace('_', '-')}" for dest in RECIPE_FLAGS if getattr(args, dest) is not None]
    if args.config_name is not None:
        given.append("--config_name")
    if given:
        raise DexdrakeError(f"`train all` takes every setting from --config (and --config_text); drop {', '.join(given)}")
    names = recipes.recipe_names(args.config)
    missing = [name for name in recipes.MODEL_FOLDER_RECIPES if name not in names]
    if missing:
        raise DexdrakeError(f"{args.config} has no recipe named {', '.join(missing)}; `train all` needs "
                            f"{', '.join(recipes.MODEL_FOLDER_RECIPES)} (it has: {', '.join(names) or 'none'})")
    plan = {name: recipes.load_recipe(model, filename=args.config, name=name, text=args.config_text)
            for name, (model, _) in recipes.MODEL_FOLDER_RECIPES.items()}
    check_device(args.device)
    if args.resume and args.force:
        raise DexdrakeError("pass --resume (continue the runs in --out) or --force (overwrite them), not both")
    data = dataset.open_dataset(args.data)
    splits = {name: data.split(recipe.split, by_pose=not recipe.mix_poses) for name, recipe in plan.items()}
    out = check_output_dir(args.out, what="--out", force=args.force, allow_existing=args.resume)
    folders = {}
    for name, recipe in plan.items():
        run_dir = out / "runs" / name
        resume = args.resume and (run_dir / training.STATE_FILE).is_file()
        result = _train(recipe, splits[name], data.bps_dim, args.data, run_dir, args, resume=resume)
        if result.stopped:
            print(_stopped_line(f"all ({name})", result, recipe, out), file=sys.stderr)
            return STOPPED_EXIT
        source, epoch = _kept_checkpoints(run_dir, recipe)
        for folder in recipes.MODEL_FOLDER_RECIPES[name][1]:
            network = checkpoints.load(source / folder, folder)
            metadata = {**network.checkpoint_metadata, "recipe_name": name, "kept": recipe.keep, "epoch": epoch}
            if recipe.store_half:
                metadata["stored_as"] = "float16"
            if folder == "ffhnet":
                checkpoints.save_decoder(out / folder, network, metadata=metadata, half=recipe.store_half)
            else:
                checkpoints.save(out / folder, network, metadata=metadata, half=recipe.store_half)
            folders[folder] = {"recipe": name, "epoch": epoch}
    summary = {"model": "all", "out": str(out), "folders": folders,
               "recipes": {name: recipe.to_dict() for name, recipe in plan.items()}}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"trained {', '.join(plan)}; the model folder is {out} ({', '.join(folders)}; runs in {Path(out, 'runs')})",
              file=sys.stderr)
    return 0


def _kept_checkpoints(run_dir, recipe):
    """(the folder holding the checkpoints ``recipe.keep`` chooses, their epoch) of a finished run."""
    import csv

    from dexdrake.errors import DexdrakeError

    with open(run_dir / "metrics.csv", newline="", encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    last = int(float(rows[-1]["epoch"])) if rows else 0
    if recipe.keep == "last":
        return run_dir, last
    metric = recipe.keep[len("lowest:"):]
    if rows and metric not in rows[0]:
        raise DexdrakeError(f"recipe keep: {recipe.keep!r}: {run_dir / 'metrics.csv'} has no column {metric!r} "
                            f"(it has {', '.join(k for k in rows[0] if k != 'epoch')}); fix keep and rerun with "
                            "--resume (the trained runs are kept)")
    saved = {int(path.name.split("_")[1]): path for path in (run_dir / "snapshots").glob("epoch_*") if path.is_dir()}
    values = {int(float(row["epoch"])): float(row[metric]) for row in rows if int(float(row["epoch"])) in saved}
    if not values:
        return run_dir, last
    epoch = min(values, key=lambda e: (values[e], e))
    return saved[epoch], epoch
