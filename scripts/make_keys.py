#!/usr/bin/env python3
"""
Make the key file that authenticates target packets (HMAC-SHA256, issue 7).

Usage: scripts/make_keys.py --uavs 3 [--out config/keys/lab_keys.yaml]. The file gets mode 0600
and must be copied, with the same mode, to every computer that runs a UAV's decision node. Never
commit a real lab's key file.
"""

import argparse
from pathlib import Path
import sys

from uav_tactics_decision.auth import make_key_file


def main(argv: list[str] | None = None) -> int:
    """Write a new key file and print where it is."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--uavs', type=int, required=True, help='number of UAVs (ids 1..N)')
    parser.add_argument('--out', type=Path, default=Path('config/keys/lab_keys.yaml'),
                        help='key file to write (mode 0600)')
    parser.add_argument('--force', action='store_true', help='overwrite an existing file')
    args = parser.parse_args(argv)
    if args.uavs < 1:
        parser.error('--uavs must be >= 1')
    if args.out.exists() and not args.force:
        print(f'make_keys: {args.out} exists; use --force to replace it', file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ring = make_key_file(args.out, list(range(1, args.uavs + 1)))
    print(f'make_keys: wrote {len(ring.keys)} keys to {args.out} (mode 0600)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
