"""One module per `rig` subcommand: each has `add_parser(subparsers)` and a `run(args)` it sets as default."""
