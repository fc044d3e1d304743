"""One module per ``facecap`` verb; each exposes ``add_parser(subparsers)``."""
