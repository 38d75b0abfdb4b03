"""Shared start of the benchmarks: parse the flags (with ``--devices``, ``--vector-width``, ``--fusion``), set
XLA_FLAGS as the CLI does before jax is imported (that many host devices, the batch sharded over them; XLA's
preferred CPU vector width; multi-output fusion or XLA's default), and put the repository on sys.path."""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def parse_and_configure(ap: argparse.ArgumentParser) -> argparse.Namespace:
    """``ap`` plus ``--devices N`` (default: every core); sets XLA_FLAGS and sys.path; returns the parsed flags.
    Call before importing jax."""
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1, help="host devices to shard over")
    ap.add_argument("--vector-width", type=int, default=None, metavar="BITS",
                    help="XLA's preferred CPU vector width (default: the CLI's, tuning.host.VECTOR_WIDTH; "
                         "256 is XLA's own default)")
    ap.add_argument("--fusion", choices=("multi-output", "xla-default"), default="multi-output",
                    help="XLA:CPU's fusion: with the CLI's multi-output option (tuning.host.MULTI_OUTPUT_FUSION, "
                         "default) or XLA's own single-output kernels")
    ap.add_argument("--markdown", action="store_true", help="also write this bench's tables into docs/benchmarks.md")
    args = ap.parse_args()
    sys.path.insert(0, ROOT)
    from tuning.host import BACKEND_OPTIONS_FLAG, VECTOR_WIDTH_FLAG, set_host_xla_flags     # imports no jax
    if args.vector_width:
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {VECTOR_WIDTH_FLAG}={args.vector_width}"
    if args.fusion == "xla-default":    # in place of ours, a backend option XLA:CPU does not know, which it ignores
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {BACKEND_OPTIONS_FLAG}=xla_cpu_default_fusion"
    set_host_xla_flags(os.environ, args.devices)
    return args
