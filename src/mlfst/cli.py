"""`mlfst`: the pipeline stages (as DVC runs them) and the user-facing commands."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from mlfst.schema import DataError

STAGES = ("prepare", "label", "split", "windows", "train", "evaluate")


def _stage(name: str) -> None:
    from mlfst.config import as_dict, load_params

    cfg = as_dict(load_params())
    module = __import__(f"mlfst.{ {'label': 'labels'}.get(name, name) }", fromlist=["run"])
    print(f"== stage {name} ==", flush=True)
    module.run(cfg)


def _params(args: argparse.Namespace) -> int:
    from mlfst.config import compose_config, to_params_yaml
    from mlfst.paths import repo_root

    text = to_params_yaml(compose_config(args.overrides))
    target = repo_root() / "params.yaml"
    if args.check:
        if not target.exists() or target.read_text() != text:
            print(f"{target} is out of date with conf/: run `make params`", file=sys.stderr)
            return 1
        print("params.yaml matches conf/")
        return 0
    from mlfst import atomic

    atomic.write_text(target, text)
    print(f"wrote {target} from conf/" + (f" with {' '.join(args.overrides)}"
                                          if args.overrides else ""))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    if args.flights is None:
        _stage("evaluate")
        return 0
    from mlfst.evaluate import evaluate_folder

    evaluate_folder(args.flights, args.model, log_mlflow=not args.no_mlflow)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mlfst", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("params", help="compose conf/ into params.yaml")
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. experiment=paper")
    p.add_argument("--check", action="store_true", help="exit 1 if params.yaml is out of date")
    for name in STAGES[:-1]:
        sub.add_parser(name, help=f"run the {name} stage with params.yaml")
    p = sub.add_parser("evaluate", help="the evaluate stage, or a trained model on any flights")
    p.add_argument("--flights", help="a folder of flights in the CMU per-flight format "
                                     "(flights/*.csv or *.csv, parameters.csv optional)")
    p.add_argument("--model", help="checkpoint (default models/model.ckpt)")
    p.add_argument("--no-mlflow", action="store_true", help="do not record an MLflow run")
    p = sub.add_parser("tune", help="Optuna study over loss weights and window sizes (make tune)")
    p.add_argument("--n-trials", type=int, help="the study's total of finished trials")
    p.add_argument("--study", help="study name (a rerun continues it)")
    p.add_argument("--workers", type=int, help="worker processes on the study")
    p.add_argument("--storage", help="Optuna storage URL (default sqlite:///optuna.db)")
    p.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    p.add_argument("overrides", nargs="*", help="Hydra overrides: tune.* or the base config")
    p = sub.add_parser("data-download", help="fetch flights.zip and parameters.csv from figshare")
    p.add_argument("--dest", default="data/raw")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        if args.command == "params":
            return _params(args)
        if args.command == "evaluate":
            return _evaluate(args)
        if args.command == "tune":
            from mlfst.tune import main as tune_main

            return tune_main(args)
        if args.command == "data-download":
            from mlfst.download import download

            download(args.dest)
            return 0
        _stage(args.command)
        return 0
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
