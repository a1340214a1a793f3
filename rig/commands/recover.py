"""`rig recover DAMAGED --out FIXED`: salvage a session cut short or damaged in the middle."""

from __future__ import annotations

import argparse

from rig.commands import require_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="salvage every intact chunk of a damaged or cut-short session",
                       description="Copy every intact chunk, schema, channel, metadata record and attachment "
                                   "into a new indexed session, skipping damaged ranges; print what was lost "
                                   "and store it in the new file's 'recording' metadata (rig info shows it).",
)
    p.add_argument("file", help="the damaged session (.mcap)")
    p.add_argument("--out", required=True, help="the new, indexed session to write")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd",
                   help="chunk compression of the new file (default zstd)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    require_file(args.file, "file")
    from drivers.session.recover import recover_session

    report = recover_session(args.file, args.out, compression=args.compression)
    print(report.summary())
    return 0
