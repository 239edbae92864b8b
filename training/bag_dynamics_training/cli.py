# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""``bagdyn``: the command line of the offline work.

    bagdyn simulate --tasks 1 2 ... --splits train valid test --counts 800 100 100 --out DATA [--workers N]
    bagdyn render TASK_FILE.h5 --trajectory I --frames 0 20 40 60 --out PICTURE.png
    bagdyn convert FILE_OR_FOLDER... --out BAGS [--mesh]
    bagdyn inspect BAG_OR_FOLDER...
    bagdyn keypoints BUNDLE [--json]
    bagdyn train --train BAG... --valid BAG... --module apm|ppm --horizon H --run RUN_DIR
    bagdyn export --runs RUNS_DIR --out BUNDLE     (RUNS_DIR/{apm,ppm}_h{1,5})
    bagdyn evaluate --bundle BUNDLE --split NAME=BAG[,BAG] ... --out REPORT
    bagdyn zoo --tasks 1-20 --counts 64 8 16 --out ZOO [--engine ray|local] [--address RAY] [--publish REPO]
    bagdyn benchmark reader|model|simulator

Errors in the data are reported as one line naming the file and the problem,
with exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from bag_dynamics_training.errors import BagDynamicsError, ConfigError
from bag_dynamics_training.memory import keep_freed_memory
from bag_dynamics_training.model.config import CONFIG_DIR, DEVICES
from bag_dynamics_training.zoo.executors import ENGINES


def _simulate(args: argparse.Namespace) -> int:
    from bag_dynamics_training.sim.bag_mesh import BagShape
    from bag_dynamics_training.sim.episode import SimSettings
    from bag_dynamics_training.sim.generate import generate

    if len(args.counts) != len(args.splits):
        raise SystemExit("bagdyn simulate: give one --counts value per --splits value")
    settings = SimSettings(shape=BagShape(spacing=args.spacing))
    report = generate(args.tasks, args.splits, dict(zip(args.splits, args.counts, strict=True)), args.out,
                      seed=args.seed, settings=settings, workers=args.workers, progress=not args.quiet)  # fmt: skip
    for path in report.files:
        print(path)
    print(report.summary())
    return 0


def _render(args: argparse.Namespace) -> int:
    from bag_dynamics_training.sim.render import render_trajectory

    print(render_trajectory(args.file, args.trajectory, args.frames, args.out))
    return 0


def _scaling_summary(args: argparse.Namespace) -> int:
    from bag_dynamics_training.model.scaling import summarize_scaling

    points: dict[int, list[Path]] = {}
    for point in args.point:
        count, _, folders = point.partition("=")
        if not count.isdigit() or not folders:
            raise ConfigError(f"--point must be TRAJECTORIES=FOLDER[,FOLDER...], got {point!r}")
        points[int(count)] = [Path(f) for f in folders.split(",")]
    print(summarize_scaling(points, args.out, args.variant, args.title).read_text())
    return 0


def _subset(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.subset import subset_bag

    print(subset_bag(args.bag, args.out, args.episodes))
    return 0


def _import_recording(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.recording import RecordingTopics, import_recording
    from bag_dynamics_training.keypoints import KeypointSpec
    from bag_dynamics_training.tasks import task

    topics = RecordingTopics(args.keypoints_topic, args.spheres_topic, args.action_topic)
    bag = import_recording(args.recording, args.out, KeypointSpec.load(args.spec), task(args.task), args.split,
                           topics=topics, gap_s=args.gap, min_frames=args.min_frames)  # fmt: skip
    print(bag)
    return 0


def _convert(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.convert import convert_folder, convert_task_file

    for source in args.sources:
        if source.is_dir():
            bags = convert_folder(source, args.out, include_mesh=args.mesh, progress=not args.quiet)
        else:
            bags = [convert_task_file(source, args.out, include_mesh=args.mesh, progress=not args.quiet)]
        for bag in bags:
            print(bag)
    return 0


def _keypoints(args: argparse.Namespace) -> int:
    from bag_dynamics_training.model.bundle import load_bundle
    from bag_dynamics_training.model.perception import as_json, keypoint_table, text

    table = keypoint_table(load_bundle(args.bundle))
    print(as_json(table) if args.json else text(table))
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from bag_dynamics_training.bags.inspect import report

    print(report(args.bags))
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from bag_dynamics_training.model.train import train
    from bag_dynamics_training.process import configure_training_process

    names = ("module", "horizon", "seed", "device", "max_epochs", "max_batches_per_epoch", "threads", "patience")
    config = _config_from(args.config, args, names)
    configure_training_process(config.threads)
    summary = train(config, args.train, args.valid, args.run, progress=not args.quiet)
    print(json.dumps({k: v for k, v in summary.items() if k not in ("bags", "content_keys", "normalization")}))
    return 0


def _config_from(path: Path | None, args: argparse.Namespace, names: tuple[str, ...]) -> object:
    import dataclasses

    from bag_dynamics_training.model.config import load_train_config

    overrides = {name: getattr(args, name) for name in names if getattr(args, name) is not None}
    return dataclasses.replace(load_train_config(path), **overrides)


def _ablate(args: argparse.Namespace) -> int:
    from bag_dynamics_training.model.ablation import VARIANTS, ablate

    base = _config_from(args.config, args, ("seed", "max_epochs", "max_batches_per_epoch", "patience"))
    result = ablate(base, args.train, args.valid, args.test, args.out, variants=args.variants or tuple(VARIANTS),
                    workers=args.workers, metric=f"{args.choose_by}_error_m")  # fmt: skip
    print((Path(args.out) / "ablation.md").read_text())
    print(f"chosen: {result['chosen']}")
    return 0


def _ablate_summary(args: argparse.Namespace) -> int:
    import json

    from bag_dynamics_training.model.ablation import copy_outputs, summarize

    results = {}
    for folder in args.ablations:
        path = folder / "ablation.json"
        if not path.is_file():
            raise BagDynamicsError(f"{path}: missing; has `bagdyn ablate` finished there?")
        name = folder.name
        results[name] = json.loads(path.read_text())
        copy_outputs(folder, args.out / name)
    given = {k: v for k, v in (("title", args.title), ("base", args.base)) if v is not None}
    print(summarize(results, args.out, **given).read_text())
    return 0


def _plan(args: argparse.Namespace) -> int:
    import torch

    from bag_dynamics_training.planning.experiment import REPORT, Experiment, PlanningConfig

    torch.set_num_threads(args.threads)
    config = PlanningConfig(starts=args.starts, candidates=args.candidates, steps=args.steps, mode=args.mode,
                            seed=args.seed, oracle=not args.no_oracle, cem_iterations=args.cem_iterations,
                            replan_every=args.replan_every)  # fmt: skip
    success = None if args.success_mm is None else args.success_mm / 1000
    Experiment(args.bundle, config, args.out).run(progress=not args.quiet, success_m=success)
    print((Path(args.out) / REPORT).read_text())
    return 0


def _goal(args: argparse.Namespace) -> int:
    from bag_dynamics_training.planning.goal import make_goal, write_goal
    from bag_dynamics_training.sim.bag_mesh import BagShape
    from bag_dynamics_training.sim.episode import SimSettings

    settings = SimSettings(shape=BagShape(spacing=args.spacing)) if args.spacing else None
    keypoints, action = make_goal(args.task, args.seed, args.steps, settings)
    write_goal(args.out, keypoints)
    print(f"{args.out}: the bag's {len(keypoints)} keypoints after {action} from seed {args.seed}'s scene")
    return 0


def _rescore(args: argparse.Namespace) -> int:
    import torch

    from bag_dynamics_training.planning.rescore import Rescoring

    torch.set_num_threads(args.threads)
    Rescoring(args.run, args.bundle, args.mode).run(args.out, progress=not args.quiet)
    print((Path(args.out) / "rescore.md").read_text())
    return 0


def _zoo(args: argparse.Namespace) -> int:
    from bag_dynamics_training.model.config import load_train_config
    from bag_dynamics_training.sim.bag_mesh import BagShape
    from bag_dynamics_training.sim.episode import SimSettings
    from bag_dynamics_training.zoo.config import ZooConfig, parse_tasks
    from bag_dynamics_training.zoo.engine import Zoo
    from bag_dynamics_training.zoo.errors import ZooInterruptedError

    # Only what was given: the defaults live in ZooConfig and the config files.
    given = {name: getattr(args, name) for name in ("seed", "ppm_epochs", "apm_epochs", "batches", "steps", "device")
             if getattr(args, name) is not None}  # fmt: skip
    if args.counts is not None:
        given["counts"] = tuple(args.counts)
    if args.ppm_config is not None:
        given["ppm"] = load_train_config(args.ppm_config)
    if args.apm_config is not None:
        given["apm"] = load_train_config(args.apm_config)
    if args.spacing is not None:
        given["sim"] = SimSettings(shape=BagShape(spacing=args.spacing))
    if args.ablate:
        given["ablate"] = tuple(args.ablate)
    config = ZooConfig(**given)
    zoo = Zoo(config, args.out, parse_tasks(args.tasks), publish_root=args.publish)
    try:
        result = zoo.run(engine=args.engine, address=args.address, cpus=args.cpus, progress=not args.quiet,
                         retrain=args.retrain)  # fmt: skip
    except ZooInterruptedError as error:
        print(f"bagdyn zoo: {error}", file=sys.stderr)
        return 130
    for index in result.skipped:
        print(f"task {index}: already published with these settings (skipped)")
    for index in result.done:
        print(f"task {index}: done ({Path(args.out) / f'task{index}' / 'report' / 'report.md'})")
    for index, error in result.failed.items():
        print(f"task {index}: FAILED {error} (log: {Path(args.out) / f'task{index}' / 'logs'})", file=sys.stderr)
    return 1 if result.failed else 0


def _export(args: argparse.Namespace) -> int:
    from bag_dynamics_training.model.export import export_runs

    print(export_runs(args.runs, args.out))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import torch

    from bag_dynamics_training.model.report import evaluate_bundle_on_bags

    torch.set_num_threads(max(1, args.threads))
    splits = {}
    for item in args.split:
        name, _, bags = item.partition("=")
        if not bags:
            raise SystemExit(f"bagdyn evaluate: --split takes NAME=BAG[,BAG...], got {item!r}")
        splits[name] = [Path(b) for b in bags.split(",")]
    print(evaluate_bundle_on_bags(args.bundle, splits, args.out, steps=args.steps))
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from bag_dynamics_training import benchmarks

    benchmarks.run(args.what, args)
    return 0


def schema_topics() -> tuple[str, str, str]:
    from bag_dynamics_training.bags import schema

    return schema.KEYPOINTS_TOPIC, schema.SPHERES_TOPIC, schema.ACTION_TOPIC


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bagdyn", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)

    simulate = commands.add_parser("simulate", help="generate task files with the MuJoCo bag world")
    simulate.add_argument("--tasks", nargs="+", type=int, required=True, help="task indices 1..20 (Table I)")
    simulate.add_argument("--splits", nargs="+", default=["train", "valid", "test"], help="splits to generate")
    simulate.add_argument("--counts", nargs="+", type=int, default=[800, 100, 100], help="trajectories per split")
    simulate.add_argument("--seed", type=int, default=0, help="base seed; each trajectory derives its own")
    simulate.add_argument(
        "--out", type=Path, required=True, help="folder for the task files (resumed; a larger count grows a file)"
    )
    simulate.add_argument(
        "--spacing", type=float, default=0.02, help="mesh resolution in metres (0.0145: ~1277 vertices)"
    )
    simulate.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)), help="simulation processes")
    simulate.add_argument("--quiet", action="store_true", help="no progress bar")
    simulate.set_defaults(handler=_simulate)

    render = commands.add_parser("render", help="draw frames of a trajectory to a PNG")
    render.add_argument("file", type=Path, help="a task file (HDF5)")
    render.add_argument("--trajectory", type=int, default=0, help="index of the trajectory in the file")
    render.add_argument("--frames", nargs="+", type=int, default=[0, 20, 40, 60], help="frames to draw")
    render.add_argument("--out", type=Path, required=True, help="PNG to write")
    render.set_defaults(handler=_render)

    convert = commands.add_parser("convert", help="task files (HDF5) -> rosbag2 MCAP bags")
    convert.add_argument("sources", nargs="+", type=Path, help="task files or folders of them")
    convert.add_argument("--out", type=Path, required=True, help="folder for the bags")
    convert.add_argument("--mesh", action="store_true", help="also record the full mesh (about 40x larger)")
    convert.add_argument("--quiet", action="store_true", help="no progress bars")
    convert.set_defaults(handler=_convert)

    record = commands.add_parser(
        "import-recording", help="a robot's recording of the node's input topics -> a dataset bag to train on"
    )
    record.add_argument("recording", type=Path, help="rosbag2 folder with the keypoint, sphere and action topics")
    record.add_argument("--spec", type=Path, required=True, help="keypoint spec JSON (keypoint order and edges)")
    record.add_argument("--task", type=int, required=True, help="task index 1..20: controlled object, handles, bag")
    record.add_argument("--split", choices=["train", "valid", "test"], default="train", help="split it is recorded as")
    record.add_argument("--out", type=Path, required=True, help="dataset bag folder to create")
    record.add_argument("--gap", type=float, default=1.0, help="a pause (s) in the keypoint stream ends an episode")
    record.add_argument("--min-frames", type=int, default=6, help="shorter episodes are left out")
    record.add_argument("--keypoints-topic", default=schema_topics()[0], help="keypoint cloud topic")
    record.add_argument("--spheres-topic", default=schema_topics()[1], help="sphere cloud topic")
    record.add_argument("--action-topic", default=schema_topics()[2], help="action topic")
    record.set_defaults(handler=_import_recording)

    keypoints = commands.add_parser("keypoints", help="print the keypoints a bundle takes, in order (for perception)")
    keypoints.add_argument("bundle", type=Path, help="a bundle folder")
    keypoints.add_argument("--json", action="store_true", help="as JSON")
    keypoints.set_defaults(handler=_keypoints)

    scaling = commands.add_parser("scaling-summary", help="a data-scaling curve from ablate folders of one variant")
    scaling.add_argument(
        "--point",
        action="append",
        required=True,
        help="TRAJECTORIES=FOLDER: a finished `bagdyn ablate` folder trained on that many",
    )
    scaling.add_argument("--variant", default="base", help="the variant row of each folder (default base)")
    scaling.add_argument("--title", default="", help="the table's heading")
    scaling.add_argument("--out", type=Path, required=True, help="folder for README.md and scaling.png")
    scaling.set_defaults(handler=_scaling_summary)

    subset = commands.add_parser("subset", help="the first N episodes of a dataset bag as a bag (data-scaling runs)")
    subset.add_argument("bag", type=Path, help="a dataset bag folder")
    subset.add_argument("--episodes", type=int, required=True, help="how many of its first episodes to keep")
    subset.add_argument("--out", type=Path, required=True, help="the new bag folder")
    subset.set_defaults(handler=_subset)

    inspect = commands.add_parser("inspect", help="print what bags hold")
    inspect.add_argument("bags", nargs="+", type=Path, help="bag folders or folders of them")
    inspect.set_defaults(handler=_inspect)

    train = commands.add_parser("train", help="train one module (APM or PPM) at one horizon")
    train.add_argument("--train", nargs="+", type=Path, required=True, help="training bags")
    train.add_argument("--valid", nargs="+", type=Path, required=True, help="validation bags")
    train.add_argument("--run", type=Path, required=True, help="run folder (resumed when it exists)")
    train.add_argument("--module", choices=["apm", "ppm"], help="which module (default: the config's)")
    train.add_argument("--horizon", type=int, help="prediction horizon in steps, 1 or 5 (default: the config's)")
    train.add_argument("--config", type=Path, help="JSON with TrainConfig fields (and 'model': ModelConfig fields)")
    train.add_argument("--seed", type=int, help="seed (default: the config's, 0)")
    train.add_argument("--device", choices=["cpu", "cuda"], help="torch device (default: the config's, cpu)")
    train.add_argument("--max-epochs", type=int, help="epoch cap (default: the config's)")
    train.add_argument("--max-batches-per-epoch", type=int, help="batch cap per epoch; 0: all (default: the config's)")
    train.add_argument(
        "--patience", type=int, help="early stopping: epochs without improvement (default: the config's)"
    )
    train.add_argument("--threads", type=int, help="torch threads (default: the config's, 1)")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    train.set_defaults(handler=_train)

    ablation = commands.add_parser("ablate", help="PPM h=1 variants (inputs, noise, sizes) at one budget, scored")
    ablation.add_argument("--train", nargs="+", type=Path, required=True, help="training bags")
    ablation.add_argument("--valid", nargs="+", type=Path, required=True, help="validation bags")
    ablation.add_argument("--test", nargs="+", type=Path, required=True, help="test bags (scored)")
    ablation.add_argument("--out", type=Path, required=True, help="folder of the runs and the table (resumed)")
    ablation.add_argument("--config", type=Path, help="base TrainConfig JSON (default: the TrainConfig defaults)")
    ablation.add_argument("--variants", nargs="+", help="names from bag_dynamics_training.model.ablation.VARIANTS")
    ablation.add_argument("--max-epochs", type=int, help="epoch cap per variant (default: the config's)")
    ablation.add_argument("--max-batches-per-epoch", type=int, help="batch cap per epoch (default: the config's)")
    ablation.add_argument("--patience", type=int, help="early stopping patience (default: the config's)")
    ablation.add_argument("--seed", type=int, help="seed of every variant (default: the config's, 0)")
    ablation.add_argument("--workers", type=int, default=1, help="runs trained at once, one torch thread each")
    ablation.add_argument("--choose-by", choices=["test", "rollout"], default="test",
                          help="choose by the single-step (test) or the 60-step rollout error")  # fmt: skip
    ablation.set_defaults(handler=_ablate)

    summary = commands.add_parser("ablate-summary", help="one table and figure across the ablations of several tasks")
    summary.add_argument("ablations", nargs="+", type=Path, help="finished `bagdyn ablate` folders (named by task)")
    summary.add_argument("--out", type=Path, required=True, help="folder for README.md, ablation.png and copies")
    summary.add_argument("--title", default=None, help="the table's heading (default: the recipe ablation's)")
    summary.add_argument("--base", default=None, help="what the base variant is, in words (default: the recipe's)")
    summary.set_defaults(handler=_ablate_summary)

    zoo = commands.add_parser("zoo", help="every stage of one task or many, on Ray (local or a cluster) or in local "
                                           "processes; resumed")  # fmt: skip
    zoo.add_argument(
        "--tasks",
        nargs="+",
        required=True,
        help="task indices or ranges, worked on in this order: 1-20, or 11 13 1-20, or 2,4",
    )
    zoo.add_argument("--counts", nargs=3, type=int, help="trajectories: train valid test (default 64 8 16)")
    zoo.add_argument("--out", type=Path, required=True, help="zoo folder, task<N>/ per task (resumed)")
    zoo.add_argument("--ppm-config", type=Path,
                     help=f"PPM TrainConfig JSON (default {CONFIG_DIR.name}/default.json)")  # fmt: skip
    zoo.add_argument("--apm-config", type=Path, help=f"APM TrainConfig JSON (default {CONFIG_DIR.name}/apm.json)")
    zoo.add_argument("--ppm-epochs", type=int, help="PPM epoch cap (default 24)")
    zoo.add_argument("--apm-epochs", type=int, help="APM epoch cap (default 5)")
    zoo.add_argument("--batches", type=int, help="batch cap per epoch; 0: all (default 60)")
    zoo.add_argument("--steps", type=int, help="long-horizon evaluation steps (default 60)")
    zoo.add_argument("--spacing", type=float, help="mesh resolution in metres (default 0.02)")
    zoo.add_argument("--seed", type=int, help="base seed of simulation and training (default 0)")
    zoo.add_argument("--retrain", action="store_true",
                     help="take other training settings than the zoo was started with: tasks trained otherwise are "
                          "trained again on their data (old runs kept under task<N>/previous/)")  # fmt: skip
    zoo.add_argument("--engine", choices=ENGINES, default="ray",
                     help="ray: a local Ray or the cluster at --address (default); local: child processes of this "
                          "one, without Ray")  # fmt: skip
    zoo.add_argument("--address", help="a running Ray cluster (e.g. auto or ray://HEAD:10001); default: a local Ray")
    zoo.add_argument("--cpus", type=int, help="a local Ray's CPUs, or the local engine's processes (default: all)")
    zoo.add_argument("--device", choices=DEVICES, help="torch device of the trainings (default cpu)")
    zoo.add_argument("--ablate", nargs="+", metavar="VARIANT",
                     help="PPM variants (bagdyn ablate's) each task trains and scores on its validation split "
                          "before its PPMs, which then take the variant chosen (default: none)")  # fmt: skip
    zoo.add_argument("--publish", type=Path, help="repository root: copy each finished task in, write models/README.md")
    zoo.add_argument("--quiet", action="store_true", help="no progress bar")
    zoo.set_defaults(handler=_zoo)

    export = commands.add_parser("export", help="export four trained runs as a TorchScript bundle")
    export.add_argument("--runs", type=Path, required=True, help="folder holding apm_h1, ppm_h1, apm_h5, ppm_h5")
    export.add_argument("--out", type=Path, required=True, help="bundle folder to create (must not exist)")
    export.set_defaults(handler=_export)

    evaluate = commands.add_parser("evaluate", help="single-step and long-horizon errors of a bundle")
    evaluate.add_argument("--bundle", type=Path, required=True, help="the bundle to evaluate")
    evaluate.add_argument(
        "--split", action="append", required=True, help="NAME=BAG[,BAG...], e.g. test=bags/s1_..._test"
    )
    evaluate.add_argument("--out", type=Path, required=True, help="report folder (report.md, CSV, PNG)")
    evaluate.add_argument("--steps", type=int, default=60, help="long-horizon rollout length (default 60)")
    evaluate.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: the pool stalls when another process holds a core)",
    )
    evaluate.set_defaults(handler=_evaluate)

    plan = commands.add_parser("plan", help="model-predictive pushes or openings: plan with a bundle, run in MuJoCo")
    plan.add_argument(
        "--bundle", type=Path, required=True, help="a pushing (1, 2, 11, 12) or opening (7, 8, 17, 18) task's bundle"
    )
    plan.add_argument("--out", type=Path, required=True, help="result folder (report.md, plans.png; resumed)")
    plan.add_argument("--starts", type=int, default=10, help="seeded start scenes (default 10)")
    plan.add_argument("--candidates", type=int, default=32, help="candidate actions per start (default 32)")
    plan.add_argument("--steps", type=int, default=60, help="planning horizon in steps of 0.1 s (default 60)")
    plan.add_argument("--mode", default="mixed-horizon", help="rollout mode (default mixed-horizon)")
    plan.add_argument("--seed", type=int, default=0, help="seed of the start scenes and candidates (default 0)")
    plan.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    plan.add_argument(
        "--no-oracle",
        action="store_true",
        help="simulate only the chosen and the random push, not every candidate (faster, no regret)",
    )
    plan.add_argument("--cem-iterations", type=int, default=0,
                      help="also plan by the cross-entropy method (this many iterations of --candidates) against "
                           "random shooting at the same model calls, both executed (default 0: not)")  # fmt: skip
    plan.add_argument("--replan-every", type=int, default=0,
                      help="also run each start in a closed loop, replanning every this many frames from the "
                           "simulated state (default 0: open loop only; adds to an open-loop folder)")  # fmt: skip
    plan.add_argument("--success-mm", type=float, default=None,
                      help="the report's success: final shape within this distance of the goal (default 20 mm for "
                           "pushes, 5 for openings; changes the report only)")  # fmt: skip
    plan.add_argument("--quiet", action="store_true", help="no progress bar")
    plan.set_defaults(handler=_plan)

    goal = commands.add_parser("goal", help="a goal shape for the planner node: a hidden action from a seed's scene")
    goal.add_argument("--task", type=int, required=True, help="a pushing or opening task")
    goal.add_argument("--seed", type=int, required=True, help="the start scene (bag_world's seed parameter)")
    goal.add_argument("--out", type=Path, required=True, help="the .npy the planner node's goal_path names")
    goal.add_argument("--steps", type=int, default=60, help="frames the hidden action runs (default 60)")
    goal.add_argument("--spacing", type=float, default=None,
                      help="mesh resolution in metres, as bag_world's spacing (default: the dataset's)")  # fmt: skip
    goal.set_defaults(handler=_goal)

    rescore = commands.add_parser(
        "rescore", help="another bundle or mode choosing among a finished oracle plan run's candidates, no simulation"
    )
    rescore.add_argument("--run", type=Path, required=True, help="a bagdyn plan folder run with the oracle")
    rescore.add_argument("--bundle", type=Path, required=True, help="the bundle that chooses (the run's task)")
    rescore.add_argument("--mode", default="mixed-horizon", help="rollout mode (default mixed-horizon)")
    rescore.add_argument("--out", type=Path, required=True, help="folder for rescore.md and rescore.json")
    rescore.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    rescore.add_argument("--quiet", action="store_true", help="no progress bar")
    rescore.set_defaults(handler=_rescore)

    benchmark = commands.add_parser("benchmark", help="print speed figures")
    benchmark.add_argument("what", choices=["reader", "model", "simulator"], help="what to time")
    benchmark.add_argument("--episodes", type=int, default=50, help="reader: episodes to convert and read")
    benchmark.add_argument("--repeats", type=int, default=20, help="model: timed repetitions")
    benchmark.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="model: torch thread counts")
    benchmark.add_argument(
        "--candidates",
        type=int,
        nargs="+",
        default=[64],
        help="model: candidate action sequences per planner batch (30 and 60 steps each)",
    )
    benchmark.add_argument(
        "--bag",
        type=Path,
        default=Path(__file__).resolve().parents[2] / "models/task1/test_bag",
        help="model: the bag whose frames are the scenes (default: the committed task 1 test bag)",
    )
    benchmark.add_argument(
        "--bundle",
        type=Path,
        nargs="+",
        help="model: trained bundles to time beside the default and paper-size models (on --bag's frames: pass "
        "the bundle's task's bag)",
    )
    benchmark.add_argument("--spacing", type=float, nargs="+", default=[0.02], help="simulator: mesh resolutions")
    benchmark.add_argument("--trajectories", type=int, default=2, help="simulator: trajectories per process")
    benchmark.add_argument("--candidate", nargs="+", metavar="FIELD=VALUE",
                           help="simulator: compare PhysicsConfig changes (e.g. timestep=0.0125) with the current "
                           "settings on the same seeds, instead of timing")  # fmt: skip
    benchmark.set_defaults(handler=_benchmark)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # For the whole process, at its entry point: model passes reuse freed pages (memory.py).
    keep_freed_memory()
    try:
        return args.handler(args)
    except BagDynamicsError as error:
        print(f"bagdyn {args.command}: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
