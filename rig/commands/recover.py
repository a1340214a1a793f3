"""`rig recover BROKEN --out FIXED`: salvage a session cut short."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="salvage every complete chunk of a session cut short",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("file", help="the damaged session (.mcap)")
    p.add_argument("--out", required=True, help="the new, indexed session to write")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from drivers.session.recover import recover_session

    report = recover_session(args.file, args.out, compression=args.compression)
    print(report.summary())
    return 0
