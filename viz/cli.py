"""``cadet view DIR``: replay a trial directory in the browser viewer.

Usage::

    cadet view DIR [--host 127.0.0.1] [--port 8080] [--duration S] [--no-autoplay]

Prints the URL (open it in a browser; over SSH forward the port with
``ssh -L 8080:127.0.0.1:8080 host``) and serves until Ctrl-C, or for
``--duration`` seconds (tests, demos). Exit status: 0 served, 2 bad arguments
or not a trial directory.
"""

from __future__ import annotations

import argparse
import math
import sys
import time


def port_number(text: str) -> int:
    """argparse type of ``--port``: an integer in [0, 65535] (0: any free port)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(
            f"expected an integer port in [0, 65535] (0: any free port), got {text!r}"
        )
    return port


def _number(text: str, *, zero_ok: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
        raise argparse.ArgumentTypeError(
            f"expected a finite number {'>= 0' if zero_ok else '> 0'}, got {text!r}"
        )
    return value


def seconds(text: str) -> float:
    """argparse type of a duration: a finite number >= 0 (0: stop right after starting)."""
    return _number(text, zero_ok=True)


def positive(text: str) -> float:
    """argparse type of a rate or factor: a finite number > 0."""
    return _number(text, zero_ok=False)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cadet view", description="Replay a trial in the browser.")
    p.add_argument("dir", help="trial directory written by `cadet run --out DIR`")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface to bind (default 127.0.0.1: this machine only)",
    )
    p.add_argument(
        "--port",
        type=port_number,
        default=8080,
        help="preferred port, 0-65535 (0: any free one); the next free one is used if taken "
        "(default 8080)",
    )
    p.add_argument(
        "--duration",
        type=seconds,
        default=None,
        help="serve for this many seconds (>= 0), then exit (default: until Ctrl-C)",
    )
    p.add_argument(
        "--no-autoplay",
        action="store_true",
        help="start paused at cycle 0 (default: play from cycle 0 when the first page opens)",
    )
    p.add_argument("--speed", type=positive, default=1.0, help="playback speed (x real time, > 0)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from cadet_ppl.trial_log import load_trial

    try:
        log = load_trial(args.dir)
    except ValueError as exc:
        print(f"cadet view: {exc}", file=sys.stderr)
        return 2
    from .viewer import ReplayViewer

    try:
        viewer = ReplayViewer(log, host=args.host, port=args.port, autoplay=not args.no_autoplay)
    except ValueError as exc:  # a host it cannot listen on, no free port
        print(f"cadet view: {exc}", file=sys.stderr)
        return 2
    viewer.set_speed(float(args.speed))
    print(f"cadet view: {len(log)} cycles from {args.dir}; Ctrl-C to stop", flush=True)
    try:
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
