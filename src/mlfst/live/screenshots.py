"""`make screenshots`: the README's pictures of `mlfst live`, from a real replay.

Two real test-set flights (data/raw/flights, after `make repro` or `make data`) replayed as two
drones at --speed through the trained model (models/model.ckpt), with `--alert`; the page in
Debian's Chromium; docs/live-fleet.png (the fleet view) once both are in the air, then
docs/live-follow.png with the first drone of the list followed.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from mlfst.live.app import Background, build, create_app
from mlfst.live.browser import browser
from mlfst.paths import resolve

FLIGHTS = ("17", "77")   # test flights of the default split: 6 and 12 m/s, 25 m


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    ap.add_argument("--model", default=None, help="default models/model.ckpt")
    ap.add_argument("--flights", nargs="+", default=list(FLIGHTS),
                    help="flight ids in data/raw/flights (default 17 77)")
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--at-s", type=float, default=60.0,
                    help="flight time of the pictures (the first drone's)")
    ap.add_argument("--level", type=float, default=0.99)
    ap.add_argument("--out", default="docs")
    args = ap.parse_args(argv)
    paths = [resolve(f"data/raw/flights/{f}.csv") for f in args.flights]
    missing = [str(p) for p in paths if not p.exists()]
    model = args.model or str(resolve("models/model.ckpt"))
    if missing or not Path(model).exists():
        print(f"error: needs {', '.join(missing) or model}: run `make repro` first",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fleet, feed = build([str(p) for p in paths], model, speed=args.speed, level=args.level,
                        alert=True, echo=None)
    with Background(create_app(fleet, feed)) as srv, browser() as chrome:
        page = chrome.new_page(viewport={"width": 1440, "height": 860})
        page.goto(srv.url)
        page.wait_for_function(
            f"() => mlfstLive.drones.size === {len(paths)} && "
            f"[...mlfstLive.drones.values()].every(d => d.rec.t >= {args.at_s})",
            timeout=int(1000 * (args.at_s / args.speed + 60)))
        time.sleep(0.6)   # one more draw
        page.screenshot(path=str(out / "live-fleet.png"))
        page.click("#fleet tbody tr >> nth=0")
        page.wait_for_function("() => +document.getElementById('errors').dataset.points > 30",
                               timeout=20000)
        time.sleep(1.5)
        page.screenshot(path=str(out / "live-follow.png"))
    print(f"wrote {out / 'live-fleet.png'} and {out / 'live-follow.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
