"""``platoonmpc car --scenario S --id K``: one car of a networked run as its own process.

The car (its controller, estimator, supervisor, filters and the channel model of its
incoming links) joins the run's world over Zenoh (peer mode, no multicast scouting) at
--connect ENDPOINT (default tcp/127.0.0.1:7447), publishes its V2V messages on
platoonmpc/<run-id>/v2v/<id> and follows the world's ticks until the run ends (exit 0)
or the world goes away (exit 1). The scenario and its overrides must be the world's:
``run --net`` passes its resolved --config. Restarting a car with the same --id during a
realtime run rejoins it (docs/network.md).
"""

from __future__ import annotations


def register(subparsers) -> None:
    from ..cli import plain
    from .run import add_scenario_options

    p = subparsers.add_parser("car", help="run one car of a networked run (Zenoh)",
                              description=plain(__doc__))
    add_scenario_options(p, positional=False)
    p.add_argument("--id", type=int, required=True, help="the car's index (0 = leader)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint of the world or network (default "
                   "tcp/127.0.0.1:7447); repeat for several")
    p.add_argument("--run-id", help="the run's key chunk (default: the scenario's name)")
    p.add_argument("--net", choices=("lockstep", "realtime"), default="lockstep",
                   help="the world's clock (default lockstep)")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..net.car_process import CarProcess
    from ..net.session import LOOPBACK
    from .run import resolve

    run = resolve(args)
    car = CarProcess(run, args.id, run_id=args.run_id or run.scenario.name, mode=args.net,
                     listen=[f"tcp/{LOOPBACK}:0"],
                     connect=args.connect or [f"tcp/{LOOPBACK}:7447"])
    return car.serve()
