"""`dexdrake generate`: grasps for a segmented object point cloud stored in a file.

The cloud (.npy (P, 3) or (P, >=3) with xyz first, .ply or .pcd) is in some frame F (usually the
camera's), in metres. The grasps are printed in that same frame F, best first.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dexdrake.errors import DexdrakeError

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "generate",
        help="generate and score grasps for a point cloud file",
        description="Generate N grasps with the DexGenerator, score them with the DexEvaluator, print them best first "
        "(in the cloud file's frame, metres/radians).",
    )
    parser.add_argument("--cloud", required=True, help="segmented object cloud: .npy (P, 3), .ply or .pcd, metres")
    parser.add_argument("--n", type=int, default=100, help="number of grasps to sample (default 100)")
    parser.add_argument(
        "--model", default=None, help="model directory with generator/ and evaluator/ checkpoints (default: the shipped one)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed for the latent samples (default 0)")
    parser.add_argument("--threshold", type=float, default=None, help="keep grasps with score >= this (default: all)")
    parser.add_argument("--top-k", type=int, default=None, help="print at most this many grasps (default: all)")
    parser.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                        help="per-sample network products (default auto: bfloat16 on CPUs with AMX, else float32)")
    parser.add_argument("--json", action="store_true", help='print {"grasps": [...]} as JSON on stdout')
    parser.set_defaults(handler=run)


def load_cloud(path) -> "np.ndarray":  # noqa: F821
    """(P, 3) float64 points from a .npy, .ply or .pcd file; DexdrakeError for missing or unreadable files."""
    import numpy as np  # noqa: PLC0415

    path = Path(path)
    if not path.is_file():
        raise DexdrakeError(f"point cloud file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise DexdrakeError(f"unsupported point cloud file {path.name}: use one of {', '.join(CLOUD_SUFFIXES)}")
    if suffix == ".npy":
        try:
            points = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as error:
            raise DexdrakeError(f"cannot read {path} as a numpy array: {error}") from None
        if points.ndim != 2 or points.shape[1] < 3:
            raise DexdrakeError(f"{path} holds an array of shape {points.shape}; expected (P, 3) xyz points")
        return np.asarray(points[:, :3], dtype=np.float64)
    import open3d as o3d  # noqa: PLC0415

    cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points, dtype=np.float64)
    if points.shape[0] == 0:
        raise DexdrakeError(f"{path} has no points (or open3d could not parse it)")
    return points


def run(args) -> int:
    from dexdrake.learning.inference import GraspModel  # noqa: PLC0415

    if args.n < 1:
        raise DexdrakeError(f"--n must be at least 1, got {args.n}")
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
