"""``python -m dhagrasp_warp.view DATASET [--validation DIR] [--port 8080] [--host 127.0.0.1]``."""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dhagrasp_warp.view",
                                description="Browse a grasp dataset in a web browser (object, both hands, "
                                            "stored numbers, validation verdicts, part/contact maps, playback).")
    p.add_argument("dataset", help="dataset folder (manifest.json, objects/, grasps/)")
    p.add_argument("--validation", help="folder written by python -m dhagrasp_warp.validate (trials.npz, "
                                        "recorded trial motions)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s; "
                                                        "0.0.0.0 for every interface)")
    p.add_argument("--port", type=int, default=8080, help="port (default: %(default)s)")
    args = p.parse_args(argv)
    if not 0 < args.port < 65536:
        p.exit(2, f"error: --port must lie in 1..65535, got {args.port}\n")

    from ..dataset import DatasetError
    from .app import serve

    try:
        server, _ = serve(args.dataset, args.validation, args.host, args.port)
    except (DatasetError, ValueError) as e:
        p.exit(2, f"error: {e}\n")
    except OSError as e:  # port in use
        p.exit(2, f"error: cannot listen on {args.host}:{args.port} ({e})\n")
    port = server.get_port()
    print(f"viewer of {args.dataset} at http://{'localhost' if args.host in ('127.0.0.1', '0.0.0.0') else args.host}:{port}")
    print(f"on a remote machine: ssh -L {port}:localhost:{port} USER@HOST, then open http://localhost:{port}")
    print("Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
