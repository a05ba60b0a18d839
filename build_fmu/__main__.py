"""``python -m uavarm.build [--out DIR] [--only NAME ...]``: build the kit's FMUs, one line each.

Runs from any folder: the sources are the installed kit's (``uavarm.fmu_src``, ``uavarm.core``),
and the FMUs go to ``dist/`` of the current folder unless ``--out`` says otherwise.
"""
from __future__ import annotations

import argparse
import sys
import time

from .build import DEFAULT_OUT, FMU_NAMES, BuildError, build_all


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uavarm.build", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT),
                        help="folder for the .fmu files (default: dist/ of the current folder)")
    parser.add_argument("--only", nargs="+", choices=FMU_NAMES, metavar="NAME",
                        help=f"build only these ({', '.join(FMU_NAMES)})")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        built = build_all(args.out, args.only, report=lambda f: print(
            f"{f.path}  {f.n_variables} variables, core {f.core_module}, {f.seconds:.1f} s", flush=True))
    except BuildError as exc:
        print(f"uavarm.build: {exc}", file=sys.stderr)
        return 1
    print(f"{len(built)} FMU(s) built in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
