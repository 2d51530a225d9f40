"""What every benchmark script shares: its command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Callable


def main(run: Callable[[bool], dict], doc: str, note: str = "") -> None:
    """``python benchmarks/bench_X.py [--quick] [--json OUT.json]``: print the table, optionally save JSON."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (CI)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    out = run(args.quick)
    print(out["table"])
    print(f"\n{note + '; ' if note else ''}machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
