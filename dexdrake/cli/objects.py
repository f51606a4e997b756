"""`dexdrake objects`: the object library (or one object file), with parts, sizes and masses."""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import positive_float


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "objects", help="list the object library with parts and sizes",
        description="List the object library: name, split, parts, bounding-box size (m) and mass (kg). "
                    "Objects marked '!' are wider than the hand's span at their narrowest.")
    parser.add_argument("--split", choices=("train", "test"), default=None,
                        help="only the training or the test objects (default: both)")
    parser.add_argument("--object", dest="objects", action="append", default=None, metavar="NAME_OR_FILE",
                        help="describe only this library object or file (repeatable)")
    parser.add_argument("--scale", type=positive_float, default=None,
                        help="object files only: multiply the files' coordinates by this (0.001 for millimetres)")
    parser.add_argument("--json", action="store_true", help="print {\"objects\": [...]} as JSON on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    from dexdrake.objects import get_object, list_objects

    if args.objects:
        options = {} if args.scale is None else {"scale": args.scale}
        models = [get_object(text, **options) for text in args.objects]
        if args.split:
            models = [m for m in models if m.split == args.split]
    else:
        if args.scale is not None:
            from dexdrake.errors import DexdrakeError

            raise DexdrakeError("--scale applies to object files given with --object FILE")
        models = list_objects(args.split)
    rows = [model.summary() for model in models]
    if args.json:
        json.dump({"objects": rows}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    header = f"{'name':<18} {'split':<5} {'family':<12} {'size x y z (m)':<20} {'mass (kg)':>9}  parts"
    print(header)
    print("-" * len(header))
    for row in rows:
        size = " ".join(f"{v:.3f}" for v in row["size"])
        flag = "" if row["fits_hand"] else " !"
        print(f"{row['name']:<18} {row['split']:<5} {row['family']:<12} {size:<20} {row['mass']:>9.3f}  "
              f"{', '.join(row['parts'])}{flag}")
    counts = {split: sum(1 for row in rows if row["split"] == split) for split in ("train", "test", "user")}
    print(f"{len(rows)} objects ({counts['train']} train, {counts['test']} test"
          + (f", {counts['user']} user" if counts["user"] else "") + ")")
    return 0
