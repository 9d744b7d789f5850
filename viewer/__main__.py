"""``python -m viewer --category car``: serve the inspector's page at once and print its URL, then
run the stages whose results OUT does not hold yet (prepare -> align -> train, all cached) behind
it, each stage's progress in the page and on the terminal (:mod:`viewer.pipeline`)."""

from __future__ import annotations

import sys
import time

import tyro

from uns_pose.data.co3d import check_category
from uns_pose.errors import UnsPoseError
from viewer.args import ViewerArgs
from viewer.pipeline import load

__all__ = ["ViewerArgs", "load", "main"]


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(ViewerArgs, args=argv, prog="python -m viewer")
    import viser

    from viewer.app import build_page
    from viewer.pipeline import BackgroundPipeline

    try:
        check_category(args.data, args.category)  # the one mistake worth refusing before a page exists
    except UnsPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    except OSError as exc:
        print(f"error: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    port = server.get_port()
    if port != args.port:
        print(f"port {args.port} is busy; using {port} instead")
    pipeline = BackgroundPipeline(args)
    build_page(server, pipeline)
    pipeline.start()  # after the page exists: it shows every stage from its first item on
    print(f"uns-pose inspector for {args.category} (what OUT lacks runs behind the page, its progress in it): "
          f"http://{args.host}:{port}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
        return 0


if __name__ == "__main__":
    sys.exit(main())
