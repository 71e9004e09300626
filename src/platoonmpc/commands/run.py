"""``platoonmpc run SCENARIO``: a closed-loop scenario on the plant, with outputs.

Writes ``config.json`` (full resolved config, seed, versions), ``timeseries.csv``,
``metrics.json`` and figures to ``--out`` (default ``runs/<scenario>-<time>``);
``--config FILE`` replays a run's ``config.json`` (or a scenario file); ``--gp on|off``
switches the GP residual model and its tightening (docs/gp.md); ``--controller nmpc``
runs the full-NMPC baseline instead of the RTI controller; with the GP on, config.json
records the model file and its SHA-256 and ``margins.png`` shows the margins.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..errors import ConfigError


def register(subparsers) -> None:
    from ..sim.scenario import SCENARIOS

    p = subparsers.add_parser("run", help="run a closed-loop scenario on the plant",
                              description=__doc__)
    p.add_argument("scenario", nargs="?", choices=SCENARIOS, help="bundled scenario")
    p.add_argument("--config", help="scenario file or a run's config.json (replay)")
    p.add_argument("--out", help="output directory (default runs/<scenario>-<time>)")
    p.add_argument("--seed", type=int, help="override the plant seed")
    p.add_argument("--gp", choices=("on", "off"), help="GP model in the controller (default: "
                   "the scenario's controller.gp.enabled)")
    p.add_argument("--controller", choices=("rti", "nmpc"), help="rti: SQP/RTI with QPs; nmpc: "
                   "the NLP solved to convergence (default: the scenario's controller.kind)")
    p.add_argument("--json", action="store_true", help="print metrics.json to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..mpc.gp_layer import model_file
    from ..road.files import load_road
    from ..sim.metrics import compute_metrics
    from ..records import software_versions
    from ..sim.output import write_csv, write_json
    from ..sim.runner import run_single
    from ..sim.scenario import load_run_config, scenario_file
    from ..vehicle import PAPER_CAR

    if args.config is None and args.scenario is None:
        raise ConfigError("give a SCENARIO or --config FILE")
    run = load_run_config(args.config or scenario_file(args.scenario))
    if args.seed is not None:
        run = run.replace(scenario={"seed": args.seed})
    if args.gp is not None:
        run = run.replace(controller={"gp": {"enabled": args.gp == "on"}})
    if args.controller is not None:
        run = run.replace(controller={"kind": args.controller})
    gp_on = run.controller.gp.enabled
    name = run.scenario.name
    out = Path(args.out) if args.out else Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    meta = {"run": run.model_dump(mode="json"), "provenance": software_versions()}
    if gp_on:
        meta["gp_model"] = model_file(run.controller.gp)
    write_json(out / "config.json", meta)
    progress = not args.quiet and sys.stderr.isatty()
    horizon: dict = {}
    log, counters = run_single(run, progress=progress, horizon_log=horizon)
    ref = load_road(run.scenario.road).lane_reference(run.scenario.lane)
    metrics = compute_metrics(log, counters, ref, PAPER_CAR, run.controller.limits.mu,
                              run.controller.Ts, gp_enabled=gp_on)
    write_csv(out / "timeseries.csv", log)
    write_json(out / "metrics.json", metrics)
    if not args.no_figures:
        from ..viz.figures import run_figures
        run_figures(log, ref, out)
        if horizon:
            from ..viz.gp import margin_figure
            margin_figure(horizon, out)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(f"{name}: {metrics['steps']} steps, e_c rms {metrics['contouring_rms_m']:.4f} m, "
              f"lane violations {metrics['lane_violations']}, QP failures "
              f"{metrics['qp_failures']} -> {out}", file=sys.stderr)
    return 0
