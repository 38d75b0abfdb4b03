"""Shared start of the benchmarks: parse the flags (with ``--devices``), expose that many XLA host devices
before jax is imported (the batch is sharded over them), and put the repository on sys.path."""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def parse_and_configure(ap: argparse.ArgumentParser) -> argparse.Namespace:
    """``ap`` plus ``--devices N`` (default: every core); sets XLA_FLAGS and sys.path; returns the parsed flags.
    Call before importing jax."""
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices to shard over")
    args = ap.parse_args()
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={args.devices}").strip()
    sys.path.insert(0, ROOT)
    return args
