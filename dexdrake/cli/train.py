"""`dexdrake train {gan,vae,evaluator}`: train a model from a dataset directory (docs/dataset.md).

Writes checkpoints under --out (generator/ + discriminator/, ffhnet/ or evaluator/), metrics.csv and
training_state.pt for --resume. An --out that already holds files is refused before training starts,
unless --resume (continue that run) or --force (overwrite it). Defaults are the paper's settings (Adam at
1e-4; DexGANGrasp's and FFHNet's released epochs and batch sizes) except the GAN's distance target:
chamfer by default, `--distance-target paired` for the paper's (docs/training.md).
"""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import check_device, check_output_dir, device, fraction, int_range, positive_float, positive_int, seed

# Per model: (epochs, batch size) defaults from the paper / FFHNet's released settings.
DEFAULTS = {"gan": (60, 32), "vae": (40, 5000), "evaluator": (30, 1024)}


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "train", help="train the DexGAN generator, the FFHNet cVAE or the evaluator from a dataset",
        description="Train a model on a dataset written by `dexdrake datagen` (docs/dataset.md).",
    )
    parser.add_argument("model", choices=sorted(DEFAULTS), help="gan (DexGenerator + discriminator), vae (FFHNet), evaluator")
    parser.add_argument("--data", required=True, help="dataset directory (HDF5 shards)")
    parser.add_argument("--out", required=True,
                        help="output directory for checkpoints and metrics.csv (new or empty, unless --resume or --force)")
    parser.add_argument("--force", action="store_true",
                        help="train into a non-empty --out, overwriting an earlier run's checkpoints there")
    parser.add_argument("--split", default="train", help="dataset split to train on (default: train)")
    parser.add_argument("--epochs", type=positive_int, default=None, help="epochs (default: gan 60, vae 40, evaluator 30)")
    parser.add_argument("--batch-size", type=int_range(2), default=None, help="batch size (default: gan 32, vae 5000, evaluator 1024)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="seed for weights, data order and latents, 0 to 2**32-1 (default 0)")
    parser.add_argument("--device", type=device, default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    parser.add_argument("--lr", type=positive_float, default=1e-4, help="Adam learning rate (default 1e-4)")
    parser.add_argument("--checkpoint-every", type=positive_int, default=5, help="save checkpoints every N epochs (default 5)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    parser.add_argument("--no-distance-losses", action="store_true", help="gan only: the vanilla cGAN ablation")
    parser.add_argument(
        "--distance-target", choices=("paired", "nearest", "chamfer"), default=None,
        help="gan only: what the distance losses compare generated grasps with (default chamfer; "
             "paired = the paper's objective, see docs/training.md)",
    )
    parser.add_argument("--latent-samples", type=positive_int, default=None,
                        help="gan only: latents per BPS row per step (default 4 for chamfer, else 1)")
    parser.add_argument("--positives-per-item", type=positive_int, default=16,
                        help="gan only: positives per item for the nearest/chamfer targets (default 16)")
    parser.add_argument("--samples-per-view", type=positive_int, default=1,
                        help="gan and vae: items per view and epoch, each with its own positive grasp (default 1)")
    parser.add_argument("--approach-negatives", type=fraction, default=0.0, metavar="FRACTION",
                        help="evaluator only: share of the hard negatives made by pushing a lifted grasp 2-5 cm "
                             "into the object along its approach axis (default 0, the paper's mix)")
    parser.add_argument("--mix-poses", action="store_true",
                        help="pair each view with grasps from every resting pose of its object, not only its own "
                             "(the default keeps a view with the grasps tried in the pose it shows)")
    parser.add_argument("--hidden-width", type=int_range(1, 65536), default=256, help="residual block hidden width (default 256)")
    parser.add_argument("--block-width", type=int_range(1, 65536), default=512, help="residual block output width (default 512)")
    parser.add_argument("--threads", type=int_range(1, 1024), default=None,
                        help="torch CPU threads for the run (default: torch's own; 1 is fastest on a busy machine)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import dataset, networks, training

    if args.model != "evaluator" and args.approach_negatives:
        raise DexdrakeError("--approach-negatives applies to `train evaluator` only")
    if args.model == "evaluator" and args.samples_per_view != 1:
        raise DexdrakeError("--samples-per-view applies to `train gan` and `train vae` only")
    if args.model != "gan":
        for flag, given in (("--no-distance-losses", args.no_distance_losses),
                            ("--distance-target", args.distance_target is not None),
                            ("--latent-samples", args.latent_samples is not None)):
            if given:
                raise DexdrakeError(f"{flag} applies to `train gan` only")
    check_device(args.device)
    if args.resume and args.force:
        raise DexdrakeError("pass --resume (continue the run in --out) or --force (overwrite it), not both")
    default_epochs, default_batch = DEFAULTS[args.model]
    config = training.TrainingConfig(
        epochs=default_epochs if args.epochs is None else args.epochs,
        batch_size=default_batch if args.batch_size is None else args.batch_size,
        seed=args.seed, device=args.device, learning_rate=args.lr, checkpoint_every=args.checkpoint_every,
        distance_losses=not args.no_distance_losses, progress=not args.no_progress,
        distance_target=args.distance_target or "chamfer", latent_samples=args.latent_samples,
        positives_per_item=args.positives_per_item, num_threads=args.threads,
    )
    data = dataset.open_dataset(args.data)
    objects = data.split(args.split, by_pose=not args.mix_poses)
    # Inputs first, then the output, then the work: an earlier run's weights are not overwritten without a word.
    check_output_dir(args.out, what="--out", force=args.force, allow_existing=args.resume)
    widths = {"hidden_width": args.hidden_width, "block_width": args.block_width}
    metadata = {"dataset": str(args.data), "split": args.split, "views_paired_by_pose": not args.mix_poses}
    bps_dim = data.bps_dim
    if args.model == "gan":
        result = training.train_gan(
            dataset.GeneratorTrainingSet(objects, seed=args.seed, samples_per_view=args.samples_per_view,
                                         positives_per_item=config.positives_per_item), args.out, config,
            networks.GeneratorConfig(bps_dim=bps_dim, **widths), networks.DiscriminatorConfig(bps_dim=bps_dim, **widths),
            resume=args.resume, metadata=metadata,
        )
    elif args.model == "vae":
        network_config = networks.FFHNetConfig(generator=networks.GeneratorConfig(bps_dim=bps_dim, **widths), bps_dim=bps_dim, **widths)
        result = training.train_vae(dataset.GeneratorTrainingSet(objects, seed=args.seed, samples_per_view=args.samples_per_view), args.out, config, network_config,
                                    resume=args.resume, metadata=metadata)
    else:
        mix = dataset.EvaluatorMix(approach_negative_fraction=args.approach_negatives)
        metadata["approach_negative_fraction"] = args.approach_negatives
        result = training.train_evaluator(dataset.EvaluatorTrainingSet(objects, seed=args.seed, mix=mix), args.out, config,
                                          networks.EvaluatorConfig(bps_dim=bps_dim, **widths), resume=args.resume, metadata=metadata)
    summary = {
        "model": args.model,
        "out": str(args.out),
        "epochs_completed": result.epochs_completed,
        "checkpoints": sorted(str(result.out_dir / name) for name in result.networks if (result.out_dir / name).is_dir()),
        "last_epoch_metrics": result.history[-1] if result.history else {},
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"trained {args.model} for {result.epochs_completed} epochs; checkpoints in {args.out}", file=sys.stderr)
    return 0
