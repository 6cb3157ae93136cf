"""``terrafollow retarget``: hand a new route to a running ``terrafollow fly --control-socket PATH``.

``fly`` checks the route from the vehicle's position with its pre-flight check and follows it only
if it passes; either way it answers, and this command prints the answer. Exit 0: accepted;
1: refused (the current route is kept); 2: bad input or no ``fly`` listening.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("retarget", help="give a running `fly --control-socket` a new route",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--socket", type=Path, required=True, metavar="PATH", help="fly's --control-socket")
    p.add_argument("--mission", type=Path, required=True, metavar="FILE", help="the new route (any mission format)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait this long for the answer (%(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.errors import MissionError
    from terrafollow.link.retarget import send_route

    if not args.mission.is_file():
        raise MissionError("no such file", path=str(args.mission))
    answer = send_route(args.socket, args.mission, args.timeout)
    print(answer)
    return 0 if answer.startswith("accepted") else 1
