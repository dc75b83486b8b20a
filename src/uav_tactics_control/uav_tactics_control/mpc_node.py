"""mpc_controller (not implemented yet: issue 3)."""

import sys


def main(args: list[str] | None = None) -> int:
    """Say that this executable is not implemented yet and exit with status 2."""
    print('mpc_controller is not implemented yet (issue 3)', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
