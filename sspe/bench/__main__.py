"""Dispatcher for ``python -m sspe.bench SUITE [options]``."""

import importlib
import sys

from sspe.bench import SUITES
from sspe.cli import EXIT_USER_ERROR

USAGE = f"usage: python -m sspe.bench {{{','.join(SUITES)}}} [options]  (SUITE --help for options)"


def main(argv=None) -> int:
    """Run one suite; ``-h`` prints the usage (exit 0), no suite or an unknown one is exit 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if not argv or argv[0] not in SUITES:
        got = f"unknown benchmark {argv[0]!r}" if argv else "no benchmark given"
        print(f"{USAGE}\npython -m sspe.bench: error: {got}; expected one of {', '.join(SUITES)}", file=sys.stderr)
        return EXIT_USER_ERROR
    module = importlib.import_module(SUITES[argv[0]])
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
