"""`dexdrake generate`: grasps for a segmented object point cloud stored in a file.

The cloud (.npy (P, 3) or (P, >=3) with xyz first, .ply or .pcd) is in some frame F (usually the
camera's), in metres. The grasps are printed in that same frame F, best first.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dexdrake.cli.arguments import fraction, int_range, model_path, positive_int, seed
from dexdrake.cloud_io import CLOUD_SUFFIXES, load_cloud  # noqa: F401 - load_cloud is this module's API too
from dexdrake.learning.grasps import MAX_GRASPS_PER_CLOUD


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "generate",
        help="generate and score grasps for a point cloud file",
        description="Generate N grasps with the DexGenerator, score them with the DexEvaluator, print them best first "
        "(in the cloud file's frame, metres/radians).",
    )
    parser.add_argument("--cloud", required=True, help="segmented object cloud: .npy (P, 3), .ply or .pcd, metres")
    parser.add_argument("--n", type=int_range(1, MAX_GRASPS_PER_CLOUD), default=100,
                        help=f"number of grasps to sample, 1 to {MAX_GRASPS_PER_CLOUD} (default 100)")
    parser.add_argument(
        "--model", type=model_path, default=None,
        help="model directory with generator/ and evaluator/ checkpoints (default: the shipped one, pretrained://)"
    )
    parser.add_argument("--seed", type=seed, default=0, help="seed for the latent samples, 0 to 2**32-1 (default 0)")
    parser.add_argument("--threshold", type=fraction, default=None,
                        help="keep grasps with score (a probability) >= this, in [0, 1] (default: all)")
    parser.add_argument("--top-k", type=positive_int, default=None, help="print at most this many grasps (default: all)")
    parser.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                        help="per-sample network products (default auto: bfloat16 on CPUs with AMX, else float32)")
    parser.add_argument("--json", action="store_true", help='print {"grasps": [...]} as JSON on stdout')
    parser.set_defaults(handler=run)


def run(args) -> int:
    from dexdrake.learning.inference import GraspModel  # noqa: PLC0415

    points = load_cloud(args.cloud)
    model = GraspModel.from_directory(args.model, precision=args.precision)
    result = model.generate(points, args.n, seed=args.seed, frame="cloud")
    grasps = result.grasps.filter(threshold=args.threshold, top_k=args.top_k)
    if args.json:
        json.dump({"grasps": grasps.to_json(), "frame": "cloud"}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"{len(grasps)} of {len(result)} grasps (frame of {Path(args.cloud).name}, metres), best first:")
    print(f"{'rank':>4}  {'score':>6}  {'x':>8} {'y':>8} {'z':>8}  approach (+x of the palm)")
    for rank in range(len(grasps)):
        p = grasps.translations[rank]
        a = grasps.rotations[rank][:, 0]
        print(f"{rank:>4}  {grasps.scores[rank]:6.3f}  {p[0]:8.4f} {p[1]:8.4f} {p[2]:8.4f}  [{a[0]:+.2f} {a[1]:+.2f} {a[2]:+.2f}]")
    return 0
