"""``python -m dahl_gym.hardware [options]``: the arm side, as ``dahl-gym serve [options]``.

The same arguments and body (:mod:`dahl_gym.hardware.commands`), without the CLI package:
what :class:`~dahl_gym.hardware.launch.ServerProcess` starts.
"""

import argparse
import sys

from .commands import add_serve_arguments, serve


class _InputError(Exception):
    pass


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dahl_gym.hardware",
        description="the arm side of the hardware link (dahl-gym serve)",
    )
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return serve(args, _InputError)
    except (_InputError, ValueError, TypeError) as exc:
        print(f"dahl-gym serve: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
