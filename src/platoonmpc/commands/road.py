"""``platoonmpc roads`` and ``platoonmpc road info|show``: inspect road geometry."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..records import atomic_open


def register(subparsers) -> None:
    """Add the ``roads`` and ``road`` commands to the top-level sub-parsers."""
    p = subparsers.add_parser("roads", help="list the bundled roads")
    p.set_defaults(func=_cmd_roads)

    p = subparsers.add_parser("road", help="inspect a road (bundled name or CSV path)")
    sub = p.add_subparsers(dest="road_command", metavar="ACTION", parser_class=type(p))
    sub.required = True
    info = sub.add_parser("info", help="print length, radii, lanes, merge area")
    info.add_argument("name", metavar="NAME", help="bundled road name or path to a .csv")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_info)
    show = sub.add_parser("show", help="draw the road to a PNG file")
    show.add_argument("name", metavar="NAME", help="bundled road name or path to a .csv")
    show.add_argument("--out", required=True, type=_png_path, metavar="FILE.png")
    show.set_defaults(func=_cmd_show)


def _png_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"output must be a .png file (got {text!r})")
    return path


def _cmd_roads(args) -> int:
    from ..road import bundled_roads, load_road

    for name in bundled_roads():
        road = load_road(name)
        kind = "closed" if road.centerline.closed else "open"
        print(f"{name:<12} {road.length:9.1f} m  {road.lanes} lanes  {kind}")
    return 0


def _cmd_info(args) -> int:
    from ..road import load_road

    info = load_road(args.name).info()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    radius = info["min_radius_m"]
    print(f"road            {info['name']}  ({info['description']})")
    print(f"length          {info['length_m']:.1f} m ({'closed' if info['closed'] else 'open'})")
    print(f"lanes           {info['lanes']} x {info['lane_width_m']} m")
    print(f"min radius      {'straight' if radius is None else f'{radius:.1f} m'}")
    print(f"heading change  {info['heading_change_deg']:.1f} deg")
    for c in info["curves"]:
        print(f"curve           s = {c['s_start_m']:.0f}-{c['s_end_m']:.0f} m, "
              f"R = {c['min_radius_m']:.0f}-{c['max_radius_m']:.0f} m, "
              f"{c['heading_change_deg']:.1f} deg")
    if info["merge"]:
        m = info["merge"]
        print(f"merge           {m['side']} side, s = {m['s_start_m']:.0f}-{m['s_end_m']:.0f} m")
    return 0


def _cmd_show(args) -> int:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..road import load_road
    from ..road.plot import plot_road
    from ..sim.output import OutputError, check_writable_parent

    out = args.out
    if out.is_dir():
        raise OutputError(f"--out {out}: is a directory")
    check_writable_parent(out)
    road = load_road(args.name)
    fig = Figure(figsize=(8, 8), dpi=120)
    FigureCanvasAgg(fig)
    plot_road(road, fig.add_subplot(1, 1, 1))
    try:
        with atomic_open(out) as fh:
            fig.savefig(fh, format="png")
    except OSError as err:
        raise OutputError(f"--out {out}: cannot write it ({err.strerror or err})") from None
    print(f"wrote {out}")
    return 0
