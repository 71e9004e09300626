"""``platoonmpc run SCENARIO``: a closed-loop scenario on the plant, with outputs.

Writes config.json (full resolved config, seed, versions), timeseries.csv (one row per
car and step, column car), metrics.json and figures to --out (default
runs/<scenario>-<time>), all at once when the run ends: the folder must be new or empty
(--force replaces a previous run's folder). --config FILE replays a run's config.json (or
reads a scenario file); --gp on|off switches the GP residual model and its tightening
(docs/gp.md); --controller nmpc runs the full-NMPC baseline instead of the RTI controller;
--cars N and --topology NAME change the platoon (a one-car scenario with --cars N > 1
becomes a platoon). With the GP on, config.json records the model file and its SHA-256
and margins.png shows the margins. Ctrl-C stops the run at the next step and writes the
steps done (no figures), marked "interrupted": true; exit code 130.

--net lockstep|realtime runs it networked (docs/network.md): the world in this process,
one process per car (platoonmpc car) over Zenoh on 127.0.0.1 (peer mode, no multicast
scouting; --connect ENDPOINT joins an existing Zenoh network instead). lockstep gives the
in-process results; realtime runs on a 10 Hz wall clock, a car late for its deadline
holds its last command. metrics.json adds deadline_misses, v2v_latency_ms_median,
v2v_latency_ms_p99 and net (per car misses, CPU per car process, processes' events).

Every bundled scenario runs with each car on its own RTK-class sensors and state
estimator; --ideal-sensing (= --sensing ideal) hands each controller its true state
instead. --twin also runs the platoon's undisturbed twin (the same configuration and seeds
without the leader's manoeuvre) and adds string_stability to metrics.json: the manoeuvre's
string-stability ratio through the sensor noise (sim/string_stability.py).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..interrupt import EXIT_CODE


def register(subparsers) -> None:
    from ..cli import plain

    p = subparsers.add_parser("run", help="run a closed-loop scenario on the plant",
                              description=plain(__doc__))
    add_scenario_options(p, positional=True)
    p.add_argument("--out", help="output directory, new or empty (default "
                   "runs/<scenario>-<time>)")
    p.add_argument("--force", action="store_true",
                   help="replace the previous run in --out (only a run folder)")
    p.add_argument("--net", choices=("lockstep", "realtime"),
                   help="networked mode (docs/network.md): the world here and one process "
                   "per car over Zenoh on 127.0.0.1; lockstep reproduces the in-process run, "
                   "realtime runs on a 10 Hz wall clock")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="with --net: join an existing Zenoh network at ENDPOINT (e.g. "
                   "tcp/127.0.0.1:7447) instead of listening on a free loopback port")
    p.add_argument("--run-id", help="with --net: the run's Zenoh key chunk (default "
                   "<scenario>-<random>)")
    p.add_argument("--json", action="store_true", help="print metrics.json to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--twin", action="store_true",
                   help="also run the undisturbed twin (same seeds, no manoeuvre) and add "
                   "string_stability (the manoeuvre's ratio through the noise) to metrics.json")
    p.set_defaults(func=main)


def add_scenario_options(p, *, positional: bool) -> None:
    """The scenario and its overrides (shared by ``run`` and ``car``)."""
    from ..names import SCENARIO_ALIASES, SCENARIOS, TOPOLOGIES

    names = dict(choices=SCENARIOS + tuple(SCENARIO_ALIASES), metavar="SCENARIO",
                 help="bundled scenario: " + ", ".join(SCENARIOS)
                 + " (single-lap: the former name of single-cruise)")
    if positional:
        p.add_argument("scenario", nargs="?", **names)
    else:
        p.add_argument("--scenario", **names)
    p.add_argument("--config", help="scenario file or a run's config.json (replay)")
    p.add_argument("--seed", type=int, help="override the plant seed")
    p.add_argument("--gp", choices=("on", "off"), help="GP model in the controller (default: "
                   "the scenario's controller.gp.enabled)")
    p.add_argument("--controller", choices=("rti", "nmpc"), help="rti: SQP/RTI with QPs; nmpc: "
                   "the NLP solved to convergence (default: the scenario's controller.kind)")
    p.add_argument("--plant", help="the cars' plant: dual_track, nominal, package.module:Class "
                   "or a plugin of the entry-point group platoonmpc.plants")
    sense = p.add_mutually_exclusive_group()
    sense.add_argument("--sensing", choices=("ideal", "rtk", "standard"),
                       help="each car's self-sensing: ideal (the true state), rtk (RTK-class "
                       "GNSS/INS + EKF), standard (uncorrected GNSS + EKF); default: the scenario's "
                       "(rtk in every bundled scenario)")
    sense.add_argument("--ideal-sensing", action="store_const", const="ideal", dest="sensing",
                       help="the same as --sensing ideal: each controller is handed its car's "
                       "true state (ablations)")
    p.add_argument("--cars", type=int, help="number of cars in the platoon (1-200)")
    p.add_argument("--topology", choices=[t for t in TOPOLOGIES if t != "custom"],
                   help="V2V graph of the platoon (default: the scenario's, plf)")


def resolve(args):
    """The run configuration the arguments describe (scenario file, replay, overrides)."""
    from ..api import resolve_run

    return resolve_run(args.scenario, config=args.config, seed=args.seed,
                       gp=None if args.gp is None else args.gp == "on",
                       controller=args.controller, plant=getattr(args, "plant", None),
                       sensing=getattr(args, "sensing", None), cars=args.cars,
                       topology=args.topology)


class LineProgress:
    """Progress as one line on stderr every ``every`` (a fraction) of the steps, for a log
    file or a pipe (a terminal gets a progress bar instead)."""

    def __init__(self, name: str, Ts: float, every: float = 0.1, stream=None):
        self.name, self.Ts, self.every = name, Ts, every
        self.stream = stream or sys.stderr
        self.next = every
        self.t0 = None  # the loop's start: the first step (building the controllers is before)

    def __call__(self, done: int, total: int) -> None:
        if self.t0 is None:
            self.t0 = time.perf_counter()
        if total <= 0 or done / total + 1e-12 < self.next:
            return
        while self.next <= done / total + 1e-12:
            self.next += self.every
        print(f"{self.name}: {100 * done / total:3.0f} % ({done}/{total} steps, "
              f"t = {done * self.Ts:.1f} s simulated, {time.perf_counter() - self.t0:.1f} s "
              "wall)", file=self.stream, flush=True)


def main(args) -> int:
    from ..api import execute
    from ..sim.output import check_output_dir

    from ..errors import ConfigError

    if (args.connect or args.run_id) and not args.net:
        raise ConfigError("--connect and --run-id need --net lockstep|realtime")
    if args.twin and args.net:
        raise ConfigError("--twin runs in-process only (without --net)")
    run = resolve(args)
    twin = None
    if args.twin:
        from ..sim.string_stability import undisturbed

        twin = undisturbed(run)   # a clear error before the run, not after it
    name = run.scenario.name
    out = Path(args.out) if args.out else Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    check_output_dir(out, force=args.force)
    if args.quiet:
        progress = False
    elif sys.stderr.isatty() and not args.net:
        progress = True
    else:
        progress = LineProgress(name, run.controller.Ts)
    try:
        if args.net:
            from ..net.launch import execute_networked

            result = execute_networked(run, mode=args.net, connect=args.connect or [],
                                       run_id=args.run_id, progress=progress or None)
        else:
            result = execute(run, progress=progress)
    except KeyboardInterrupt:
        print("platoonmpc: interrupted before the first step; nothing written", file=sys.stderr)
        return EXIT_CODE
    twin_stopped = False
    if twin is not None and not result.interrupted:
        from ..sim.string_stability import manoeuvre_response

        try:
            base = execute(twin, progress=LineProgress(name + " (twin)", run.controller.Ts)
                           if progress else False)
        except KeyboardInterrupt:
            base = None
        twin_stopped = base is None or base.interrupted
        if not twin_stopped:
            ss = manoeuvre_response(result.result.logs, base.result.logs,
                                    run.scenario.platoon.d0_m)
            result.metrics["string_stability"] = dict(ss, twin=twin.scenario.model_dump(
                mode="json"))
    result.save(out, figures=not args.no_figures and not result.interrupted, force=args.force)
    if twin_stopped:
        print(f"platoonmpc: interrupted during the twin run; wrote the run without "
              f"string_stability -> {out}", file=sys.stderr)
        return EXIT_CODE
    metrics = result.metrics
    if args.json:
        print(json.dumps(metrics, indent=2))
    if result.interrupted:
        n = metrics["steps"]
        total = int(round(run.scenario.duration_s / run.controller.Ts))
        print(f"platoonmpc: interrupted at t = {n * run.controller.Ts:.1f} s after {n} of "
              f"{total} steps; wrote config.json, timeseries.csv, metrics.json (no figures) "
              f"-> {out}", file=sys.stderr)
        return EXIT_CODE
    if args.json:
        return 0
    if run.scenario.platoon is None:
        print(f"{name}: {metrics['steps']} steps, e_c rms {metrics['contouring_rms_m']:.4f} m, "
              f"lane violations {metrics['lane_violations']}, QP failures "
              f"{metrics['qp_failures']} -> {out}", file=sys.stderr)
    else:
        print(f"{name}: {metrics['cars']} cars, {metrics['steps']} steps, collisions "
              f"{metrics['collisions']}, min gap {metrics['min_gap_cog_m']:.2f} m (d_safe "
              f"{metrics['d_safe_m']} m), final spacing error "
              f"{metrics['spacing_error_final_max_m']:.3f} m, lane violations "
              f"{metrics['lane_violations']}, QP failures {metrics['qp_failures']}, "
              f"{metrics['realtime_factor']:.0f}x real time -> {out}", file=sys.stderr)
    if args.net:
        lat = metrics["v2v_latency_ms_median"], metrics["v2v_latency_ms_p99"]
        print(f"{name} --net {args.net}: deadline misses {metrics['deadline_misses']}, V2V "
              f"latency median {_ms(lat[0])} / p99 {_ms(lat[1])}", file=sys.stderr)
    return 0


def _ms(v) -> str:
    return "n/a" if v is None else f"{v:.2f} ms"
