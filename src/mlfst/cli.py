"""`mlfst`: the pipeline stages (as DVC runs them) and the user-facing commands.

Each command's parser names its handler (`set_defaults(func=...)`); a handler takes the parsed
arguments and returns the exit status. The pipeline stages share one handler, `run_stage`, which
runs the `run(cfg)` of the module `STAGE_MODULES` names for the stage.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from mlfst.data.schema import DataError
from mlfst.paths import ProjectNotFound

# Pipeline stage -> the module whose `run(cfg)` it is, in pipeline order.
STAGE_MODULES: dict[str, str] = {
    "prepare": "mlfst.data.prepare",
    "label": "mlfst.data.labels",
    "split": "mlfst.data.split",
    "windows": "mlfst.data.windows",
    "train": "mlfst.model.train",
    "portable-train": "mlfst.model.portable",
    "leave-out-train": "mlfst.evaluation.stages.leave_out_train",
    "leave-out": "mlfst.evaluation.stages.leave_out",
    "evaluate": "mlfst.evaluation.stages.evaluate",
}
STAGES = tuple(STAGE_MODULES)


def _stage(name: str) -> None:
    """Run one stage with params.yaml; record its wall time and peak memory for `make bench`."""
    import resource
    import time

    from mlfst import atomic
    from mlfst.config import as_dict, load_params
    from mlfst.paths import resolve

    start = time.perf_counter()
    cfg = as_dict(load_params())
    module = importlib.import_module(STAGE_MODULES[name])
    print(f"== stage {name} ==", flush=True)
    module.run(cfg)
    wall = time.perf_counter() - start
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    atomic.write_json(resolve(f"reports/stage_times/{name}.json"),
                      {"stage": name, "wall_s": round(wall, 1), "peak_rss_mib": round(peak_mib)})
    print(f"== stage {name} done in {wall:.1f} s, peak memory {peak_mib:.0f} MiB ==", flush=True)


def run_stage(args: argparse.Namespace) -> int:
    """`mlfst <stage>`: the stage named by its parser's `stage` default."""
    _stage(args.stage)
    return 0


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
        return run_stage(args)
    from mlfst.evaluation.stages.folder import evaluate_folder

    evaluate_folder(args.flights, args.model, log_mlflow=not args.no_mlflow,
                    any_site=args.any_site)
    return 0


def _repro_check(args: argparse.Namespace) -> int:
    from mlfst.lockcheck import reproduces
    from mlfst.paths import repo_root

    problems = reproduces(repo_root(), args.rev)
    for line in problems:
        print(line, file=sys.stderr)
    if problems:
        print(f"the metrics above are not those of {args.rev}'s dvc.lock: `dvc metrics show` "
              "prints this run's", file=sys.stderr)
        return 1
    print(f"every metrics file is byte for byte the one {args.rev}'s dvc.lock records")
    return 0


def _repro(args: argparse.Namespace) -> int:
    from mlfst import repro
    from mlfst.config import as_dict, load_params

    return repro.run(as_dict(load_params()), studies=args.studies)


def _calibrate(args: argparse.Namespace) -> int:
    from mlfst.model.train import recalibrate
    from mlfst.paths import resolve

    regions = recalibrate(resolve("data/windows"), resolve("models"))
    print(f"recalibrated models/model.ckpt: {list(regions.counts)} calibration windows per cell")
    return 0


def _study_config() -> dict:
    from mlfst.config import as_dict, load_params

    return as_dict(load_params())


def _study_single_task(args: argparse.Namespace) -> int:
    from mlfst.evaluation.stages.studies import train_single_task

    print("== study single-task ==", flush=True)
    train_single_task(_study_config(), args.task)
    return 0


def _study_seed(args: argparse.Namespace) -> int:
    from mlfst.evaluation.stages.studies import train_seed

    print("== study seed ==", flush=True)
    train_seed(_study_config(), args.seed)
    return 0


def _study_leave_out(args: argparse.Namespace) -> int:
    from mlfst.evaluation.stages.leave_out import evaluate_held_out
    from mlfst.evaluation.stages.leave_out_train import train_held_out
    from mlfst.paths import resolve

    print("== study leave-out ==", flush=True)
    cfg = _study_config()
    out = resolve(f"studies/leave_out/{args.hold}")
    train_held_out(cfg, args.hold, out)
    evaluate_held_out(cfg, out, out / "results.json")
    return 0


def _study_report(args: argparse.Namespace) -> int:
    from mlfst.evaluation.stages.study_report import report

    print("== study report ==", flush=True)
    report(_study_config())
    return 0


def _tune(args: argparse.Namespace) -> int:
    from mlfst.tune import main as tune_main

    return tune_main(args)


def _monitor(args: argparse.Namespace) -> int:
    from mlfst.monitor.entry import monitor_main

    return monitor_main(args.source, args.model, args.backend, args.speed, args.alert_m,
                        args.id_column, args.threads, args.bf16, args.level, args.alert,
                        args.gamma, args.ground_alt, args.mavlink, args.duration,
                        args.idle_timeout)


def _live(args: argparse.Namespace) -> int:
    from mlfst.live.app import live_main

    return live_main(args.sources, args.model, args.backend, args.speed, args.alert_m,
                     args.id_column, args.threads, args.bf16, args.level, args.alert,
                     args.gamma, args.ground_alt, args.host, args.port, args.stale_s)


def _export(args: argparse.Namespace) -> int:
    from mlfst.model.export import run_export

    onnx, side = run_export(args.model, args.format, args.out, args.quantize)
    print(f"wrote {onnx} and {side}")
    return 0


def _data_download(args: argparse.Namespace) -> int:
    from mlfst.data.download import download

    download(args.dest)
    return 0


def _validate(args: argparse.Namespace) -> int:
    from mlfst.data.validate import FlightRules, format_report, validate_paths

    rules, source = FlightRules(), "defaults (no params.yaml found)"
    try:
        from mlfst.config import as_dict, load_params

        rules = FlightRules.from_config(as_dict(load_params()), use_site=not args.any_site)
        source = "params.yaml"
    except (RuntimeError, FileNotFoundError):
        pass  # outside a project: the checks that need no configuration
    lim = rules.limits
    print(f"checks from {source}: gaps over {rules.max_gap_s:g} s, at least "
          f"{rules.min_steps or 1} steps at {rules.hz:g} Hz, site {rules.site or 'any'}; "
          f"plausible: speed <= {lim.max_speed_mps:g} m/s, between fixes <= "
          f"{lim.max_jump_speed_mps:g} m/s, acceleration <= {lim.max_acceleration_mps2:g} "
          f"m/s^2, angular rate <= {lim.max_angular_rate_rps:g} rad/s, height "
          f"{list(lim.height_m)} m above the ground (a ground_alt column, else the first fix; "
          f"lower by {lim.height_m[1]:g} m when that is in the air), battery "
          f"{list(lim.battery_voltage_v)} V, stamps <= {lim.max_time_jump_s:g} s ahead")
    text, ok = format_report(validate_paths(args.paths, rules, args.routes))
    print(text)
    return 0 if ok else 1


def _monitor_options(p: argparse.ArgumentParser) -> None:
    """The options of `mlfst monitor`, which `mlfst live` takes too."""
    p.add_argument("--model", help="checkpoint, .onnx, MLflow run id, runs:/ID/model or "
                                   "models:/NAME/VERSION (default models/model.ckpt)")
    p.add_argument("--backend", choices=("auto", "torch", "onnxruntime"), default="auto",
                   help="auto: onnxruntime for .onnx, torch otherwise")
    p.add_argument("--speed", type=float, help="replay speed: 1 real time, 0 as fast as it can "
                                               "(default 1 for a file, 0 for stdin)")
    p.add_argument("--alert-m", type=float, help="alert when the drone is more than this many "
                                                 "metres from where it was predicted 1 s earlier")
    p.add_argument("--alert", action="store_true",
                   help="alert when the drone leaves the region predicted 1, 2 or 3 s earlier "
                        "(its error_m at h over the radius_m given h s before)")
    p.add_argument("--level", type=float, default=None,
                   help="the prediction regions' level: radius_m holds the drone this often "
                        "(default the model's evaluate.region_level; any calibrated level, 0.50 "
                        "to 0.99 in steps of 0.01)")
    p.add_argument("--gamma", type=float, default=None,
                   help="the online regions' step: each error paired with its radius moves that "
                        "drone's and horizon's log radius by gamma * (miss - (1 - level)), never "
                        "below the calibrated radius; 0 keeps the calibrated radii (default "
                        "evaluate.online_gamma)")
    p.add_argument("--id-column", default="drone", help="the drone id column (default drone)")
    p.add_argument("--ground-alt", type=float,
                   help="the drones' ground altitude (m, as position_z): height is judged "
                        "against it (a ground_alt column gives it per drone; without either, "
                        "against the first fix, or below it when that is in the air)")
    p.add_argument("--threads", type=int, default=1,
                   help="inference threads (default 1: on a shared CPU more threads spin-wait "
                        "against other work; 2 on a dedicated 2-core machine)")
    p.add_argument("--bf16", action="store_true",
                   help="torch backend in bfloat16: ~2-3x the fleet throughput on CPUs with AMX "
                        "/ AVX-512 BF16; probabilities move by up to ~0.01, positions by cm")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mlfst", description=__doc__.partition("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("params", help="compose conf/ into params.yaml")
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. experiment=paper")
    p.add_argument("--check", action="store_true", help="exit 1 if params.yaml is out of date")
    p.set_defaults(func=_params)
    p = sub.add_parser("repro", help="every stage, as `dvc repro` runs them, the two "
                                     "independent arms side by side (make repro)")
    p.add_argument("--studies", action="store_true",
                   help="then studies/dvc.yaml's studies, two at a time, and their report "
                        "(make studies)")
    p.set_defaults(func=_repro)
    p = sub.add_parser("repro-check", help="after `make repro`: exit 1 unless every metrics "
                                           "file equals the committed dvc.lock's")
    p.add_argument("--rev", default="HEAD", help="the commit whose dvc.lock to compare with")
    p.set_defaults(func=_repro_check)
    for name in STAGES[:-1]:
        sub.add_parser(name, help=f"run the {name} stage with params.yaml").set_defaults(
            func=run_stage, stage=name)
    p = sub.add_parser("evaluate", help="the evaluate stage, or a trained model on any flights")
    p.add_argument("--flights", help="a folder of flights in the CMU per-flight format "
                                     "(flights/*.csv or *.csv, parameters.csv optional) and/or "
                                     "autopilot logs (.ulg, .bin, .tlog, CSVs with a column map)")
    p.add_argument("--model", help="checkpoint (default models/model.ckpt, or "
                                   "models_portable/model.ckpt when a log lacks the battery or "
                                   "wind the default reads)")
    p.add_argument("--no-mlflow", action="store_true", help="do not record an MLflow run")
    p.add_argument("--any-site", action="store_true",
                   help="with --flights: also evaluate flights outside the model's data.site "
                        "(left out with a warning otherwise)")
    p.set_defaults(func=_evaluate, stage="evaluate")
    p = sub.add_parser("calibrate", help="the trained model's regions again on the calibration "
                                         "windows, without training (models/model.ckpt)")
    p.set_defaults(func=_calibrate)
    p = sub.add_parser("tune", help="Optuna study over loss weights and window sizes (make tune)")
    p.add_argument("--n-trials", type=int, help="the study's total of finished trials")
    p.add_argument("--study", help="study name (a rerun continues it)")
    p.add_argument("--workers", type=int, help="worker processes on the study")
    p.add_argument("--storage", help="Optuna storage: a journal file (default optuna-journal.log)"
                                     " or a database URL (postgresql+psycopg://...)")
    p.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    p.add_argument("overrides", nargs="*", help="Hydra overrides: tune.* or the base config")
    p.set_defaults(func=_tune)
    p = sub.add_parser("validate", help="check flight CSVs, autopilot logs, parameters.csv or "
                                        "folders; exit 0 only when every file is usable")
    p.add_argument("paths", nargs="+", help="flight CSVs, PX4 / ArduPilot logs (.ulg, .bin, "
                                            ".tlog), parameters.csv, or folders of them")
    p.add_argument("--routes", nargs="+", help="in a folder, only the flights on these routes")
    p.add_argument("--any-site", action="store_true", help="skip the data.site check")
    p.set_defaults(func=_validate)
    p = sub.add_parser("monitor", help="live state and 3-s trajectory from streaming telemetry "
                                       "(one JSON line per step)")
    p.add_argument("source", nargs="?",
                   help="a flight CSV in the CMU per-flight format, an autopilot log (.ulg, "
                        ".bin, .tlog; replayed at --speed), or - for CSV rows on stdin with a "
                        "drone id column (several drones at once); or none, with --mavlink")
    p.add_argument("--mavlink", metavar="CONN",
                   help="read a live MAVLink link instead: any pymavlink connection string "
                        "(udpin:127.0.0.1:14550, tcp:HOST:5760, /dev/ttyUSB0,57600, ...); each "
                        "system id is a drone named sys<id>, its rows as a .tlog of the same "
                        "messages gives them (after its first 2 s, which say its sources, "
                        "rates and missing channels once); stops on Ctrl-C or SIGTERM")
    p.add_argument("--duration", type=float, metavar="S",
                   help="with --mavlink: stop after S seconds (default: run until stopped)")
    p.add_argument("--idle-timeout", type=float, metavar="S",
                   help="with --mavlink: stop when no message has come for S seconds (from the "
                        "start, or the last message; default: wait for ever)")
    _monitor_options(p)
    p.set_defaults(func=_monitor)
    p = sub.add_parser("live", help="the monitor's fleet on a web page (loopback unless --host "
                                    "is given): plan view, predictions, alerts")
    p.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="flight CSVs (each a drone, replayed at --speed) and/or - for CSV rows "
                        "on stdin with a drone id column")
    _monitor_options(p)
    p.add_argument("--port", type=int, default=8050, help="default 8050; 0 for a free one")
    p.add_argument("--host", default="127.0.0.1",
                   help="the address to serve on (default 127.0.0.1, this machine only; "
                        "0.0.0.0 serves other machines)")
    p.add_argument("--stale-s", type=float, default=2.0,
                   help="mark a drone stale after this many seconds without a row (default 2)")
    p.set_defaults(func=_live)
    p = sub.add_parser("export", help="the model for other runtimes (ONNX for onnxruntime)")
    p.add_argument("--format", choices=("onnx",), default="onnx")
    p.add_argument("--model", help="checkpoint (default models/model.ckpt)")
    p.add_argument("--out", default="exports/model.onnx",
                   help="the .onnx to write; its metadata goes beside it as .json")
    p.add_argument("--quantize", action="store_true", help="int8 weights (faster, less exact)")
    p.set_defaults(func=_export)
    p = sub.add_parser("study", help="the studies beside the pipeline (make studies): "
                                     "single-task models, other split seeds, their report")
    study = p.add_subparsers(dest="study", required=True)
    q = study.add_parser("single-task", help="the default model trained on one task only")
    q.add_argument("--task", choices=("trajectory", "state"), required=True)
    q.set_defaults(func=_study_single_task)
    q = study.add_parser("seed", help="split, windows and training with another seed")
    q.add_argument("--seed", type=int, required=True)
    q.set_defaults(func=_study_seed)
    q = study.add_parser("leave-out", help="a model with every flight of one planned value "
                                           "held out, and every baseline on those flights")
    q.add_argument("--hold", required=True,
                   help="COLUMN=VALUE: speed, altitude, payload or date, e.g. speed=12")
    q.set_defaults(func=_study_leave_out)
    q = study.add_parser("report", help="evaluate the studies: reports/studies/")
    q.set_defaults(func=_study_report)
    p = sub.add_parser("data-download", help="fetch flights.zip and parameters.csv from figshare")
    p.add_argument("--dest", default="data/raw")
    p.set_defaults(func=_data_download)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    from mlfst.model import distributed

    if not distributed.is_rank_zero():
        # a DDP rank that Lightning (or a launcher) started by running this command: it trains
        # with rank zero and does nothing else
        from mlfst.model.train import rank_worker

        return rank_worker()
    try:
        return int(args.func(args))
    except (DataError, ProjectNotFound) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return _stdout_gone()
    except OSError as exc:  # the operating system says no: one line, the path and the cause
        if exc.errno == errno.EPIPE:
            return _stdout_gone()
        where = exc.filename if exc.filename is not None else "<stdout>"
        cause = "file not found" if isinstance(exc, FileNotFoundError) else (
            exc.strerror or str(exc)).lower()
        target = f" -> {exc.filename2}" if exc.filename2 is not None else ""
        print(f"error: {where}{target}: {cause}", file=sys.stderr)
        return 1


def _stdout_gone() -> int:
    """stdout's reader went away (`mlfst ... | head`): exit quietly, stdout on /dev/null so
    that the interpreter's last flush does not complain."""
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())
