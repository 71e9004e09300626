"""``platoonmpc gp collect | train | eval``: residual data, GP training, held-out evidence.

The defaults of ``collect`` and ``train`` are the recipe of the shipped model
(:mod:`platoonmpc.gp.defaults`). Use different ``--seed`` values for training and test
data so they are independent. ``--out`` is written exactly as given (any name; the
format is ``.npz`` whatever the suffix), atomically: Ctrl-C leaves no file (a dataset or
a model is one artefact: half of one is not written), exit code 130.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
from pathlib import Path

from ..gp.settings import RECIPE_EXCITATION, RECIPE_SEED, RECIPE_TRAIN, REGRESSORS


def register(subparsers) -> None:
    """Add the ``gp`` command group."""
    from ..cli import plain

    gp = subparsers.add_parser("gp", help="GP residual model: collect data, train, evaluate",
                               description=plain(__doc__))
    sub = gp.add_subparsers(dest="gp_command", metavar="SUBCOMMAND", parser_class=type(gp))
    sub.required = True

    c = sub.add_parser("collect", help="drive the plant with excitation, write a dataset")
    c.add_argument("--out", required=True, help="dataset file, written as given (.npz format)")
    c.add_argument("--seed", type=int, default=RECIPE_SEED, help="random seed (default %(default)s)")
    c.add_argument("--duration", type=float, default=RECIPE_EXCITATION.duration_s,
                   help="seconds of excitation driving, 0 for none: then only the --from-run "
                        "data (default %(default)s)")
    c.add_argument("--from-run", action="append", default=[], metavar="DIR",
                   help="also take the transitions of a 'platoonmpc run' output directory "
                        "(repeatable)")
    c.set_defaults(func=_collect)

    t = sub.add_parser("train", help="fit a sparse GP to a dataset, write a model")
    t.add_argument("data", help="dataset file from 'gp collect'")
    t.add_argument("--out", required=True, help="model file, written as given (.npz format)")
    t.add_argument("--inducing", type=int, default=RECIPE_TRAIN.n_inducing,
                   help="inducing points, at most 100 (default %(default)s)")
    t.add_argument("--method", choices=("fitc", "dtc"), default=RECIPE_TRAIN.method,
                   help="sparse approximation: fitc (FITC, the exact prior variance at each "
                        "training point) or dtc (DTC/SoR, cheaper, overconfident far from the "
                        "inducing points) (default %(default)s)")
    t.add_argument("--n-hyper", type=int, default=RECIPE_TRAIN.n_hyper,
                   help="points for the hyper-parameter fit (default %(default)s)")
    t.add_argument("--n-iter", type=int, default=RECIPE_TRAIN.n_iter,
                   help="sparse-evidence iterations per output (default %(default)s)")
    t.add_argument("--inducing-iter", type=int, default=RECIPE_TRAIN.inducing_iter,
                   help="joint iterations moving the inducing points (default %(default)s)")
    t.add_argument("--seed", type=int, default=RECIPE_TRAIN.random_state,
                   help="seed of the hyper-parameter subset and of the k-means initial "
                        "inducing points (default %(default)s)")
    t.add_argument("--regressor", choices=sorted(REGRESSORS), default=RECIPE_TRAIN.regressor,
                   help="GP input: 'paper' = eq. (4), 'lagged' = eq. (4) + previous command "
                        "(default %(default)s)")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="held-out RMSE (nominal vs GP) and 2-sigma coverage")
    e.add_argument("model", help="model file, or 'default' for the shipped one")
    e.add_argument("data", help="dataset file not used for training")
    e.add_argument("--json", action="store_true", help="print the metrics as JSON")
    e.set_defaults(func=_eval)


def _check_out(out: str) -> Path:
    """Before any work: ``--out`` is a file this process can create or replace."""
    from ..sim.output import OutputError, check_writable_parent

    path = Path(out)
    if path.is_dir():
        raise OutputError(f"--out {path}: is a directory")
    return check_writable_parent(path)


def _save_exactly(obj, out: str) -> Path:
    """``obj.save`` to exactly ``out`` (the savers append ``.npz`` to another suffix):
    saved beside it under a temporary ``.npz`` name, then renamed (atomic)."""
    from ..sim.output import OutputError

    path = _check_out(out)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.npz")
    try:
        written = obj.save(tmp)
        os.replace(written, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"--out {path}: cannot write it ({err.strerror or err})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _collect(args: argparse.Namespace) -> int:
    from ..config import build
    from ..errors import ConfigError
    from ..gp.data import ResidualDataset
    from ..gp.defaults import collect_default, default_nominal
    from ..gp.runs import dataset_from_run
    from ..gp.settings import ExcitationConfig

    if args.duration < 0:
        raise ConfigError(f"--duration must be >= 0, got {args.duration:g}")
    if args.duration == 0 and not args.from_run:
        raise ConfigError("--duration 0 (no excitation driving) needs data from at least "
                          "one --from-run DIR")
    _check_out(args.out)
    if args.duration > 0:
        cfg = build(ExcitationConfig, {**RECIPE_EXCITATION.model_dump(),
                                       "duration_s": args.duration})
    parts = [dataset_from_run(d, default_nominal()) for d in args.from_run]
    if args.duration > 0:
        parts.insert(0, collect_default(args.seed, cfg))
    data = parts[0] if len(parts) == 1 else ResidualDataset.concat(parts)
    path = _save_exactly(data, args.out)
    print(f"wrote {len(data)} transitions to {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    from ..config import build
    from ..gp.data import ResidualDataset
    from ..gp.settings import TrainConfig
    from ..gp.train import train

    _check_out(args.out)
    cfg = build(TrainConfig, {"n_inducing": args.inducing, "method": args.method,
                              "n_hyper": args.n_hyper, "random_state": args.seed,
                              "n_iter": args.n_iter, "inducing_iter": args.inducing_iter,
                              "regressor": args.regressor})
    gp = train(ResidualDataset.load(args.data), cfg)
    path = _save_exactly(gp, args.out)
    print(f"wrote {cfg.method.upper()} GP ({gp.regressor} regressor, {len(gp.inducing_)} "
          f"inducing points) to {path}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from ..gp.data import ResidualDataset
    from ..gp.defaults import default_model_path
    from ..gp.sparse import SparseGP
    from ..gp.train import evaluate

    path = default_model_path() if args.model == "default" else args.model
    metrics = evaluate(SparseGP.load(path), ResidualDataset.load(args.data))
    if args.json:
        print(json.dumps(metrics, indent=2))
        return 0
    print(f"{len(metrics['outputs'])} outputs, {metrics['n']} held-out transitions, "
          f"{metrics['regressor']} regressor")
    for i, name in enumerate(metrics["outputs"]):
        print(f"  {name:8s} rmse nominal {metrics['rmse_nominal'][i]:.4g}  "
              f"gp {metrics['rmse_gp'][i]:.4g}  reduction {metrics['rmse_reduction'][i]:6.1%}  "
              f"2-sigma coverage {metrics['coverage_2sigma'][i]:6.1%}")
    return 0
