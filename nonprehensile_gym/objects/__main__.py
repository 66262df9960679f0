"""Command line of the object library.

    python -m nonprehensile_gym.objects generate [--set procedural44|cube] [--out DIR] [--seed 0]
    python -m nonprehensile_gym.objects generate --pool 10 --out ~/pool   # extra train instances
    python -m nonprehensile_gym.objects import SRC [DEST] [--jobs 2] [--recompute-hulls]
    python -m nonprehensile_gym.objects build-housekeep44 --hacman HACMAN --hacmanpp HACMANPP [DEST] [--jobs 2]
    python -m nonprehensile_gym.objects list [SET] [--split train]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nonprehensile_gym.objects.decompose import CoacdParams
from nonprehensile_gym.objects.library import DEFAULT_SET, load_object_set, user_data_dir
from nonprehensile_gym.objects.stable_poses import DropSettings

_REPO_SETS = Path(__file__).resolve().parents[2] / "data" / "meshes"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m nonprehensile_gym.objects", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)

    gen = sub.add_parser("generate", help="generate procedural44 (or a procedural pool)")
    gen.add_argument("--out", type=Path, default=None, help=f"output folder (default {_REPO_SETS}/<set>)")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--set", choices=["procedural44", "cube"], default="procedural44",
                     help="which committed set to generate (default procedural44)")  # fmt: skip
    gen.add_argument("--pool", type=int, default=0, metavar="N",
                     help="instead of the benchmark, N extra train instances per category")  # fmt: skip
    gen.add_argument("--categories", nargs="+", default=None, help="pool categories (default: train's)")
    gen.add_argument("--jobs", type=int, default=1)

    imp = sub.add_parser("import", help="import a folder of meshes + manifest.json")
    imp.add_argument("src", type=Path)
    imp.add_argument("dest", type=Path, nargs="?", default=None,
                     help=f"destination set folder (default {user_data_dir()}/<src name>)")  # fmt: skip
    imp.add_argument("--objects", nargs="+", default=None, help="import only these objects")
    imp.add_argument("--recompute-hulls", action="store_true", help="run CoACD even where hulls are given")
    imp.add_argument("--drops", type=int, default=DropSettings.drops, help="drops of the stable-pose search")
    imp.add_argument("--jobs", type=int, default=1)

    hk = sub.add_parser("build-housekeep44", help="build the scanned set from HACMan's public meshes, then import it",
                        description="HACMAN, HACMANPP: a git clone, a folder or a URL of each repository "
                        "(github.com/HACMan-2023/HACMan at commit e040169, github.com/JiangBowen0008/HACManPP at "
                        "2d21ae6). Writes the source folder (meshes, CoACD hulls, manifest.json, ATTRIBUTION.md) "
                        "to --source, then imports it to DEST.")  # fmt: skip
    hk.add_argument("dest", type=Path, nargs="?", default=None,
                    help=f"destination set folder (default {user_data_dir()}/housekeep44)")  # fmt: skip
    hk.add_argument("--hacman", required=True, help="HACMan-2023/HACMan: a clone, a folder or a URL")
    hk.add_argument("--hacmanpp", default=None,
                    help="JiangBowen0008/HACManPP (ten meshes); without it HACMan's full meshes are decimated")  # fmt: skip
    hk.add_argument("--source", type=Path, default=None,
                    help=f"where the source folder goes (default {user_data_dir().parent / 'sources' / 'housekeep44'})")  # fmt: skip
    hk.add_argument("--objects", nargs="+", default=None, help="build only these objects")
    hk.add_argument("--source-only", action="store_true", help="write the source folder, do not import it")
    hk.add_argument("--drops", type=int, default=DropSettings.drops, help="drops of the stable-pose search")
    hk.add_argument("--jobs", type=int, default=1)

    ls = sub.add_parser("list", help="list a set's objects")
    ls.add_argument("set", nargs="?", default=DEFAULT_SET)
    ls.add_argument("--split", default="all")

    args = parser.parse_args(argv)
    if args.command == "generate":
        from nonprehensile_gym.objects.generate import generate_set
        from nonprehensile_gym.objects.procedural import CUBE_SPECS, benchmark_specs, pool_specs

        if args.pool:
            if args.out is None:
                parser.error("--pool needs --out (pools are not committed with the benchmark)")
            specs = pool_specs(args.pool, args.categories)
        else:
            specs = benchmark_specs() if args.set == "procedural44" else CUBE_SPECS
        out = args.out or _REPO_SETS / args.set
        reports = generate_set(out, seed=args.seed, specs=specs, jobs=args.jobs)
        print(f"wrote {len(reports)} objects to {out}")
    elif args.command == "import":
        from nonprehensile_gym.objects.importer import import_set

        dest = args.dest or user_data_dir() / args.src.resolve().name
        reports = import_set(args.src, dest, names=args.objects, use_hulls=not args.recompute_hulls,
                             coacd=CoacdParams(), drops=DropSettings(drops=args.drops), jobs=args.jobs)  # fmt: skip
        print(f"imported {len(reports)} objects to {dest}")
    elif args.command == "build-housekeep44":
        from nonprehensile_gym.objects.housekeep44 import build_source
        from nonprehensile_gym.objects.importer import import_set

        source = args.source or user_data_dir().parent / "sources" / "housekeep44"
        manifest = build_source(args.hacman, source, hacmanpp=args.hacmanpp, names=args.objects, jobs=args.jobs)
        print(f"wrote {len(manifest)} meshes and their hulls to {source}")
        if not args.source_only:
            dest = args.dest or user_data_dir() / "housekeep44"
            reports = import_set(source, dest, coacd=CoacdParams(), drops=DropSettings(drops=args.drops),
                                 jobs=args.jobs)  # fmt: skip
            print(f"imported {len(reports)} objects to {dest}")
    else:
        objects = load_object_set(args.set)
        for name in objects.names(args.split):
            a = objects[name]
            print(f"{a.name:60s} {a.category:16s} {a.split:16s} parts={a.metadata['collision']['part_count']:2d} "
                  f"poses={len(a.stable_poses)}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
