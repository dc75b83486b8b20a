"""fake_motive (not implemented yet: issue 5)."""

import sys


def main(args: list[str] | None = None) -> int:
    """Say that this executable is not implemented yet and exit with status 2."""
    print('fake_motive is not implemented yet (issue 5)', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
