"""``bagdyn``: the command line of the offline work.

    bagdyn convert FILE_OR_FOLDER... --out BAGS [--mesh]
    bagdyn inspect BAG_OR_FOLDER...
    bagdyn benchmark reader [--episodes N]

Errors in the data are reported as one line naming the file and the problem,
with exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bag_dynamics_training.errors import BagDynamicsError


def _convert(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.convert import convert_folder, convert_task_file

    for source in args.sources:
        if source.is_dir():
            bags = convert_folder(source, args.out, include_mesh=args.mesh, progress=not args.quiet)
        else:
            bags = [convert_task_file(source, args.out, include_mesh=args.mesh, progress=not args.quiet)]
        for bag in bags:
            print(bag)
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.inspect import report

    print(report(args.bags))
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from bag_dynamics_training import benchmarks

    benchmarks.run(args.what, args)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bagdyn", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)

    convert = commands.add_parser("convert", help="task files (HDF5) -> rosbag2 MCAP bags")
    convert.add_argument("sources", nargs="+", type=Path, help="task files or folders of them")
    convert.add_argument("--out", type=Path, required=True, help="folder for the bags")
    convert.add_argument("--mesh", action="store_true", help="also record the full mesh (about 40x larger)")
    convert.add_argument("--quiet", action="store_true", help="no progress bars")
    convert.set_defaults(run=_convert)

    inspect = commands.add_parser("inspect", help="print what bags hold")
    inspect.add_argument("bags", nargs="+", type=Path, help="bag folders or folders of them")
    inspect.set_defaults(run=_inspect)

    benchmark = commands.add_parser("benchmark", help="print speed figures")
    benchmark.add_argument("what", choices=["reader"])
    benchmark.add_argument("--episodes", type=int, default=50)
    benchmark.set_defaults(run=_benchmark)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except BagDynamicsError as error:
        print(f"bagdyn {args.command}: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
