"""Run every benchmark in this folder (``bench_*.py``), one after another.

.venv/bin/python bench/run_all.py
"""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    here = Path(__file__).resolve().parent
    for script in sorted(here.glob("bench_*.py")):
        print(f"== {script.name}", flush=True)
        sys.argv = [str(script)]  # each benchmark parses its own (default) arguments
        runpy.run_path(str(script), run_name="__main__")


if __name__ == "__main__":
    main()
