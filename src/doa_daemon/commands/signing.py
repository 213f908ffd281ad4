"""``doa-daemon signing-key`` and ``keygen``: MAVLink signing keys; the work is
:mod:`doa_daemon.px4.signing`."""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["add_parser", "run_keygen", "run_signing_key"]


def add_parser(subparsers: Any) -> None:
    """Register ``signing-key`` (print a random key) and ``keygen`` (write a key file)."""
    p = subparsers.add_parser("signing-key", help="print a fresh random MAVLink signing key "
                                                  "(64 hex digits) for px4.signing_key_file")
    p.set_defaults(func=run_signing_key)
    p = subparsers.add_parser("keygen", help="write a new MAVLink signing key file (64 hex "
                                             "digits, mode 0600) for px4.signing_key_file")
    p.add_argument("path", metavar="PATH", help="the key file to create")
    p.add_argument("--force", action="store_true", help="replace PATH if it exists")
    p.add_argument("--passphrase-file", metavar="FILE", default=None,
                   help="derive the key from the passphrase in FILE (one line, mode 600) "
                        "as the ground station does, instead of a random one")
    p.add_argument("--kdf", choices=("sha256", "pbkdf2-qgc"), default="sha256",
                   help="with --passphrase-file: sha256 (QGroundControl 4.x-5.x, MAVProxy; "
                        "default) or pbkdf2-qgc (QGroundControl's newer key store)")
    p.set_defaults(func=run_keygen)


def run_signing_key(args: argparse.Namespace) -> int:
    from doa_daemon.px4.signing import new_key_hex

    print(new_key_hex())
    return 0


def run_keygen(args: argparse.Namespace) -> int:
    from doa_daemon.px4.signing import (load_passphrase_key, new_key_hex,
                                        write_key_file)

    if args.passphrase_file is None:
        key_hex, how = new_key_hex(), "a random signing key"
    else:
        secret = load_passphrase_key(args.passphrase_file, args.kdf, key="--passphrase-file")
        key_hex, how = secret.hex(), f"the signing key of {args.passphrase_file} ({args.kdf})"
    write_key_file(args.path, key_hex, force=args.force)
    print(f"wrote {how} to {args.path} (mode 0600); use it with "
          f"px4.signing_key_file = {json.dumps(str(args.path))}")
    return 0
