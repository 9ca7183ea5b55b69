"""The operator console: ``gcs plan``, ``gcs gains``, ``gcs model``.

Every deliberate error (bad config, bad argument, failed design, no safe path) is one line on
stderr, ``gcs: error: <field>: expected ..., got ...``, and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rich.console import Console

from gcs.cli import fleetnet, offline, records, run
from gcs.cli.common import EXIT_USAGE
from gcs.errors import GcsError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs", description="Formation-flight ground station (Liu, Xie, Ji 2024)."
    )
    sub = p.add_subparsers(dest="command", required=True)

    for group in (offline, run, fleetnet, records):
        group.add(sub)
    return p


VALUE_OPTIONS = ("--start", "--goal", "--obstacle")  # take comma lists that may start with '-'


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--start -100,50,90`` as ``--start=-100,50,90``: argparse takes a value starting with
    '-' (other than a plain negative number) for an option and refuses it."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    out = Console()
    err = Console(stderr=True)
    try:
        return int(args.func(args, out, err))
    except GcsError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        return 130
