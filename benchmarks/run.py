"""Run jaxshade's benchmarks: `python benchmarks/run.py [--quick] [--out f.json] [--markdown F]`.

A thin wrapper over `jaxshade._bench.main` (what `jaxshade bench` runs), adding
`--markdown PATH` to write a BENCHMARKS.md. See benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Run jaxshade's benchmarks (see benchmarks/README.md).")
    p.add_argument("--quick", action="store_true", help="reduced set, under 2 minutes")
    p.add_argument("--out", help="write the results as JSON here")
    p.add_argument("--markdown", help="write a BENCHMARKS.md here")
    p.add_argument("--sizes", help="comma-separated square sizes, e.g. 256,512")
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from jaxshade._bench import main as bench_main

    return bench_main(quick=args.quick, out=args.out, sizes=args.sizes, markdown=args.markdown)


if __name__ == "__main__":
    sys.exit(main())
