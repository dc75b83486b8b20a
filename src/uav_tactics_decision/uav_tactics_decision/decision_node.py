"""tactic_decision (not implemented yet: issue 4)."""

import sys


def main(args: list[str] | None = None) -> int:
    """Say that this executable is not implemented yet and exit with status 2."""
    print('tactic_decision is not implemented yet (issue 4)', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
