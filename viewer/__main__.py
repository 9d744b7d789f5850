"""``python -m viewer --category car``: run the missing stages, then serve the inspector."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

from uns_pose.errors import UnsPoseError


@dataclass(frozen=True)
class ViewerArgs:
    """Inspect a category's alignment in the browser."""

    category: str = "car"
    data: Path = Path("sample_data")
    out: Path = Path("outputs")
    host: str = "127.0.0.1"
    """Interface to bind (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port; if busy, the next free one is used and printed."""
    features: str = "auto"
    """``dinov2_s``, ``dinov2_b``, ``offline`` or ``auto``."""


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(ViewerArgs, args=argv, prog="python -m viewer")
    import viser

    from viewer.app import build_app
    from viewer.state import load_state

    try:
        state = load_state(args.category, args.data, args.out, args.features)
    except UnsPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    port = server.get_port()
    if port != args.port:
        print(f"port {args.port} is busy; using {port}")
    build_app(server, state)
    print(f"uns-pose inspector for {args.category}: http://{args.host}:{port}")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
