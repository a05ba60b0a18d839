"""``python -m build_fmu [--out DIR] [--only NAME ...]``: build the kit's FMUs, one line each.

Also runs as ``python path/to/build_fmu`` from any directory: the sources are found relative
to the repository, not to the current directory.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if not __package__:  # run as a folder or file, not with -m: make the package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from build_fmu.build import DEFAULT_OUT, FMU_NAMES, BuildError, build_all
else:
    from .build import DEFAULT_OUT, FMU_NAMES, BuildError, build_all


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m build_fmu", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT),
                        help="folder for the .fmu files (default: dist/ in the repository; a relative "
                             "path is taken relative to the current directory)")
    parser.add_argument("--only", nargs="+", choices=FMU_NAMES, metavar="NAME",
                        help=f"build only these ({', '.join(FMU_NAMES)})")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        built = build_all(args.out, args.only, report=lambda f: print(
            f"{f.path}  {f.n_variables} variables, core {f.core_module}, {f.seconds:.1f} s", flush=True))
    except BuildError as exc:
        print(f"build_fmu: {exc}", file=sys.stderr)
        return 1
    print(f"{len(built)} FMU(s) built in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
