"""``platoonmpc gp collect | train | eval``: residual data, GP training, held-out evidence.

The defaults of ``collect`` and ``train`` are the recipe of the shipped model
(:mod:`platoonmpc.gp.defaults`). Use different ``--seed`` values for training and test
data so they are independent.
"""

from __future__ import annotations

import argparse
import json

from ..config import build
from ..gp.data import REGRESSORS, ResidualDataset
from ..gp.defaults import RECIPE_EXCITATION, RECIPE_SEED, RECIPE_TRAIN, collect_default, \
    default_model_path, default_nominal
from ..gp.excitation import ExcitationConfig
from ..gp.runs import dataset_from_run
from ..gp.sparse import SparseGP
from ..gp.train import TrainConfig, evaluate, train


def register(subparsers) -> None:
    """Add the ``gp`` command group."""
    gp = subparsers.add_parser("gp", help="GP residual model: collect data, train, evaluate")
    sub = gp.add_subparsers(dest="gp_command", metavar="SUBCOMMAND", parser_class=type(gp))
    sub.required = True

    c = sub.add_parser("collect", help="drive the plant with excitation, write a dataset")
    c.add_argument("--out", required=True, help="dataset file (.npz)")
    c.add_argument("--seed", type=int, default=RECIPE_SEED, help="random seed (default %(default)s)")
    c.add_argument("--duration", type=float, default=RECIPE_EXCITATION.duration_s,
                   help="seconds of excitation driving, 0 for none (default %(default)s)")
    c.add_argument("--from-run", action="append", default=[], metavar="DIR",
                   help="also take the transitions of a 'platoonmpc run' output directory "
                        "(repeatable)")
    c.set_defaults(func=_collect)

    t = sub.add_parser("train", help="fit a sparse GP to a dataset, write a model")
    t.add_argument("data", help="dataset file from 'gp collect'")
    t.add_argument("--out", required=True, help="model file (.npz)")
    t.add_argument("--inducing", type=int, default=RECIPE_TRAIN.n_inducing,
                   help="inducing points, at most 100 (default %(default)s)")
    t.add_argument("--method", choices=("fitc", "dtc"), default=RECIPE_TRAIN.method)
    t.add_argument("--n-hyper", type=int, default=RECIPE_TRAIN.n_hyper,
                   help="points for the hyper-parameter fit (default %(default)s)")
    t.add_argument("--n-iter", type=int, default=RECIPE_TRAIN.n_iter,
                   help="sparse-evidence iterations per output (default %(default)s)")
    t.add_argument("--inducing-iter", type=int, default=RECIPE_TRAIN.inducing_iter,
                   help="joint iterations moving the inducing points (default %(default)s)")
    t.add_argument("--seed", type=int, default=RECIPE_TRAIN.random_state)
    t.add_argument("--regressor", choices=sorted(REGRESSORS), default=RECIPE_TRAIN.regressor,
                   help="GP input: 'paper' = eq. (4), 'lagged' = eq. (4) + previous command "
                        "(default %(default)s)")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="held-out RMSE (nominal vs GP) and 2-sigma coverage")
    e.add_argument("model", help="model file, or 'default' for the shipped one")
    e.add_argument("data", help="dataset file not used for training")
    e.add_argument("--json", action="store_true", help="print the metrics as JSON")
    e.set_defaults(func=_eval)


def _collect(args: argparse.Namespace) -> int:
    parts = [dataset_from_run(d, default_nominal()) for d in args.from_run]
    if args.duration > 0 or not parts:
        cfg = build(ExcitationConfig, {**RECIPE_EXCITATION.model_dump(),
                                       "duration_s": args.duration})
        parts.insert(0, collect_default(args.seed, cfg))
    data = parts[0] if len(parts) == 1 else ResidualDataset.concat(parts)
    path = data.save(args.out)
    print(f"wrote {len(data)} transitions to {path}")
    return 0


def _train(args: argparse.Namespace) -> int:
    cfg = build(TrainConfig, {"n_inducing": args.inducing, "method": args.method,
                              "n_hyper": args.n_hyper, "random_state": args.seed,
                              "n_iter": args.n_iter, "inducing_iter": args.inducing_iter,
                              "regressor": args.regressor})
    gp = train(ResidualDataset.load(args.data), cfg)
    path = gp.save(args.out)
    print(f"wrote {cfg.method.upper()} GP ({gp.regressor} regressor, {len(gp.inducing_)} "
          f"inducing points) to {path}")
    return 0


def _eval(args: argparse.Namespace) -> int:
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
