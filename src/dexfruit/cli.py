"""The `dexfruit` command line: one subcommand per task, each with its own --help."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from dataclasses import replace
from pathlib import Path

from dexfruit import __version__, use_passive_openmp_waiting
from dexfruit.console import run_command
from dexfruit.data.config import HDF5ImportConfig, LeRobotExportConfig
from dexfruit.evaluation.config import HELD_OUT_SEED, EvaluateConfig, RolloutConfig
from dexfruit.options import add_field, add_fields, fields_from_args
from dexfruit.robot.config import XArmConfig
from dexfruit.robot.safety import SafetyConfig
from dexfruit.runtime.config import DeployConfig, RecordConfig, ServeConfig
from dexfruit.sim.config import START_SPREAD_MAX, CollectConfig, ScanConfig, WorldConfig
from dexfruit.tactile import GAIN

FRUITS = ("strawberry", "tomato", "blackberry")
SIZES = ("small", "medium", "large")


def _rollout(args: argparse.Namespace) -> int:
    from dexfruit.evaluation.rollout import run_rollouts

    config = RolloutConfig(**fields_from_args(RolloutConfig, args))
    report = run_rollouts(
        config,
        video_path=args.video,
        rerun_path=args.rerun,
        probe_dir=args.probe_csv,
        progress=not args.no_progress,
    )
    if not args.episodes_detail:
        report.pop("episodes")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_summary(report)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from dexfruit.evaluation.protocol import evaluate, format_failures, format_rate, format_regrasp

    rollout = replace(EVALUATION_ROLLOUT, **fields_from_args(RolloutConfig, args))
    config = EvaluateConfig(rollout=rollout, **fields_from_args(EvaluateConfig, args))
    summary = evaluate(
        config, args.out, jobs=args.jobs, clips=args.clips, progress=not args.no_progress
    )
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{summary['method']} on {summary['fruit']} ({args.out}):")
    print("| size | fresh fruit placed | failures | grasps of one fruit |")
    for size, entry in summary["sizes"].items():
        fresh, failures = format_rate(entry["fresh"]), format_failures(entry["failures"])
        print(f"| {size} | {fresh} | {failures} | {format_regrasp(entry.get('regrasp'))} |")
    print(f"| all | {format_rate(summary)} | | |")
    return 0


def _report(args: argparse.Namespace) -> int:
    from dexfruit.evaluation.report import build_report

    result = build_report(args.evaluations, args.out, args.fruitsplat, clips=args.clips)
    print(f"report: {result['index']} (Table I also in table1.md and table1.csv)")
    return 0


def _stiffness(args: argparse.Namespace) -> int:
    from dexfruit.sim.probe import read_probe_csv, stiffness_pct

    before, after = read_probe_csv(args.before), read_probe_csv(args.after)
    if len(before.spring_constants) != len(after.spring_constants):
        raise ValueError(
            f"{args.before} has {len(before.spring_constants)} probe points and {args.after} "
            f"{len(after.spring_constants)}; probe the same points before and after"
        )
    result = {
        "k_before_n_per_mm": list(before.spring_constants),
        "k_after_n_per_mm": list(after.spring_constants),
        "stiffness_pct": stiffness_pct(before, after),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for i, (k0, k1) in enumerate(zip(before.spring_constants, after.spring_constants, strict=True)):
        print(f"point {i}: k {k0:.3f} -> {k1:.3f} N/mm")
    print(f"stiffness kept: {result['stiffness_pct']:.1f} %")
    return 0


def _deploy_robot(args: argparse.Namespace):
    """The robot `deploy` drives (`--robot`), not yet connected."""
    if args.robot == "xarm":
        from dexfruit.robot.cameras import make_camera
        from dexfruit.robot.xarm import XArmRobot

        streams = ("wrist_camera", "tactile_left", "tactile_right")
        missing = ["--" + name.replace("_", "-") for name in streams if getattr(args, name) is None]
        if missing:
            raise ValueError(f"--robot xarm needs {' and '.join(missing)} ({CAMERA_SOURCES})")
        return XArmRobot(
            make_camera(args.wrist_camera),
            make_camera(args.tactile_left, tactile=True),
            make_camera(args.tactile_right, tactile=True),
            config=XArmConfig(**fields_from_args(XArmConfig, args)),
            safety=_safety_config(args),
            echo=lambda line: print(line, file=sys.stderr),
        )
    from dexfruit.robot.sim_robot import SimRobot

    world = WorldConfig(image_size=args.image_size, tactile_size=args.tactile_size)
    return SimRobot(fruit=args.fruit, size=args.size, world=world)


def _deploy_policy(args: argparse.Namespace):
    """What `deploy` asks for action chunks: a `Policy` loaded here, or the one a policy
    server answers for (`--policy-server`)."""
    if args.policy_server:
        from dexfruit.runtime.policy_client import RemotePolicy
        from dexfruit.runtime.server import read_token

        token = read_token(args.token_file) if args.token_file else None
        return RemotePolicy(args.policy_server, token=token)
    from dexfruit.policy import Policy

    return Policy.load(args.checkpoint, device=args.device)


CAMERA_SOURCES = "an OpenCV index, a /dev/video path, a video file, or realsense[:SERIAL]"


def _safety_config(args: argparse.Namespace) -> SafetyConfig:
    return SafetyConfig(**fields_from_args(SafetyConfig, args))


@contextlib.contextmanager
def _keyboard_estop(safety, stream=None):
    """While the block runs (it is given the watching thread), space presses ``safety``'s
    e-stop (the arm holds for the rest of the episode) and q presses it and ends the run as
    Ctrl-C does; on a terminal a key acts at once (cbreak mode, restored after), otherwise
    each line read does."""
    import _thread
    import os
    import threading

    stream = stream or sys.stdin
    tty_fd = stream.fileno() if stream.isatty() else None

    def read() -> str:
        if tty_fd is None:
            return stream.readline()
        return os.read(tty_fd, 1).decode(errors="replace")

    def watch() -> None:
        try:
            while key := read()[:1].lower():  # "" at the end of the input
                if key in (" ", "q"):
                    safety.emergency_stop()
                    print("e-stop: holding the arm", file=sys.stderr)
                if key == "q":
                    _thread.interrupt_main()
        except (OSError, ValueError) as err:  # no readable stdin (a service, a test)
            print(f"e-stop keys unavailable ({err}): use the arm's button", file=sys.stderr)

    saved = None
    if tty_fd is not None:
        import termios
        import tty

        saved = termios.tcgetattr(tty_fd)
        tty.setcbreak(tty_fd)
    watcher = threading.Thread(target=watch, name="e-stop keys", daemon=True)
    watcher.start()
    print("e-stop: space holds the arm, q stops the run", file=sys.stderr)
    try:
        yield watcher
    finally:
        if saved is not None:
            termios.tcsetattr(tty_fd, termios.TCSADRAIN, saved)


def _hardware(args: argparse.Namespace) -> int:
    from dexfruit.robot.check import format_check, hardware_check

    report = hardware_check(args.ip)
    print(json.dumps(report, indent=2) if args.json else format_check(report))
    return 0 if report["ready"] else 1


def _serve(args: argparse.Namespace) -> int:
    from dexfruit.runtime.server import serve

    config = ServeConfig(**fields_from_args(ServeConfig, args))
    return serve(args.checkpoint, config, device=args.device)


def _deploy(args: argparse.Namespace) -> int:
    from dexfruit.robot.safety import SafetyLayer
    from dexfruit.runtime.deploy import DeployConfig, deploy

    config = DeployConfig(**fields_from_args(DeployConfig, args), safety=_safety_config(args))
    policy = _deploy_policy(args)
    robot = _deploy_robot(args)
    safety = SafetyLayer(config.safety, robot.control_hz)
    robot.connect()
    try:  # on hardware a key e-stops; Ctrl-C (or q) ends here: disconnect stops the arm
        with _keyboard_estop(safety) if args.robot == "xarm" else contextlib.nullcontext():
            report = deploy(
                robot,
                policy,
                config,
                progress=not args.no_progress,
                safety=safety,
                rerun_path=args.rerun,
            )
    finally:
        robot.disconnect()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    stops = ", ".join(s["reason"] for s in report["safety_stops"]) or "none"
    print(
        f"{len(report['episodes'])} episodes, {report['ticks']} ticks, "
        f"{report['missed_ticks']} missed; chunk latency median "
        f"{report['median_latency_ms']:.0f} ms, max {report['max_latency_ms']:.0f} ms; "
        f"safety stops: {stops}; success {report['success_rate']:.0%}"
    )
    return 0


def _expert_teleop(robot, seed: int):
    """The simulated expert as the operator of a connected `SimRobot` (`--teleop expert`):
    a recording that needs no person, to try the command and to test it."""
    import numpy as np

    from dexfruit.robot.teleop import ScriptedTeleop
    from dexfruit.sim.controllers import expert

    catalogue = robot.env.world.catalogue
    controller = expert(catalogue, catalogue.fruit(robot.fruit))
    rng, dt = np.random.default_rng(seed), 1.0 / robot.control_hz
    return ScriptedTeleop(
        lambda obs: controller.act(obs.as_policy_input(), dt),
        lambda obs: controller.reset(obs.as_policy_input(), robot.info, rng),
    )


def _record(args: argparse.Namespace) -> int:
    from dexfruit.robot.teleop import KeyboardTeleop, SpaceMouseTeleop
    from dexfruit.runtime.record import record

    if args.teleop == "expert" and args.robot != "sim":
        raise ValueError("--teleop expert is the simulated expert: it needs --robot sim")
    config = RecordConfig(**fields_from_args(RecordConfig, args), safety=_safety_config(args))
    robot = _deploy_robot(args)
    teleop = {"keyboard": KeyboardTeleop, "spacemouse": SpaceMouseTeleop}.get(args.teleop)
    with contextlib.ExitStack() as stack:  # Ctrl-C ends here too: the arm is disconnected
        if teleop is not None:
            teleop = teleop() if args.teleop == "keyboard" else teleop(control_hz=robot.control_hz)
            teleop.connect()  # before the arm: a missing device stops nothing that moves
            stack.callback(teleop.disconnect)
        robot.connect()
        stack.callback(robot.disconnect)
        if teleop is None:
            teleop = _expert_teleop(robot, config.seed)
        summary = record(robot, teleop, args.out, config)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    stops = ", ".join(s["reason"] for s in summary["safety_stops"]) or "none"
    print(
        f"{summary['kept']} episodes stored this run, {summary['not_stored']} not stored; "
        f"{summary['episodes']} episodes ({summary['frames']} frames) in {summary['path']}; "
        f"safety stops: {stops}"
    )
    return 0


def _print_summary(report: dict) -> None:
    c = report["config"]
    name = "policy" if c.get("checkpoint") else c["controller"]
    print(
        f"{name:>15} {c['fruit']}/{c['size']}: success {report['success_rate']:.0%}, "
        f"drops {report['drop_rate']:.0%}, misses {report['miss_rate']:.0%}, "
        f"bruise {report['bruise_pct']:.2f}%, "
        f"stiffness {report['stiffness_pct']:.1f}%, "
        f"hold force {report['hold_force_n']:.2f} N, "
        f"{report['steps_per_second']:.0f} steps/s"
    )


def _reproduce(args: argparse.Namespace) -> int:
    from dexfruit.evaluation.reproduce import PROFILES, reproduce

    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    index = reproduce(
        PROFILES[args.profile], args.out, jobs=args.jobs, progress=not args.no_progress
    )
    print(f"report: {index}")
    return 0


def _tactile_energy(args: argparse.Namespace) -> int:
    from dexfruit.tactile import TAU, contact_energy, difference_image

    frame, reference = _read_pair(args.frame, args.reference)
    tau = TAU if args.tau is None else args.tau
    energy = float(contact_energy(difference_image(frame, reference, gain=args.gain)))
    result = {"energy": energy, "tau": tau, "contact": energy >= tau, "gain": args.gain}
    print(
        json.dumps(result)
        if args.json
        else f"energy {energy:.1f} (tau {tau}): {'contact' if result['contact'] else 'no contact'}"
    )
    return 0


def _read_pair(frame_path: str, reference_path: str) -> tuple:
    """A sensor frame and its reference from image files, checked to be the same size."""
    from dexfruit.tactile import read_sensor_image

    frame, reference = read_sensor_image(frame_path), read_sensor_image(reference_path)
    if frame.shape != reference.shape:
        raise ValueError(
            f"{reference_path} is {reference.shape[1]}x{reference.shape[0]} but {frame_path} "
            f"is {frame.shape[1]}x{frame.shape[0]}; both must come from the same sensor at the "
            "same resolution"
        )
    return frame, reference


def _tactile_stats(args: argparse.Namespace) -> int:
    from dexfruit.tactile import read_sensor_image
    from dexfruit.tactile.statistics import REAL_DENSETACT, change_statistics, frame_statistics

    if args.reference is None:
        frame = read_sensor_image(args.frame)
        result = {"frame": frame_statistics(frame).as_dict()}
    else:
        frame, reference = _read_pair(args.frame, args.reference)
        result = {
            "frame": frame_statistics(frame).as_dict(),
            "reference": frame_statistics(reference).as_dict(),
            "change": change_statistics(frame, reference).as_dict(),
        }
    if args.json:
        print(json.dumps(result))
        return 0
    real = {"frame": REAL_DENSETACT[0].as_dict(), "change": REAL_DENSETACT[1].as_dict()}
    real["reference"] = real["frame"]
    print(f"{'statistic':<32}{'this':>12}{'real DenseTact':>16}")
    for group, values in result.items():
        for key, value in values.items():
            ours, theirs = _fmt(value), _fmt(real[group].get(key))
            print(f"{group + '.' + key:<32}{ours:>12}{theirs:>16}")
    return 0


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, tuple | list):
        return ",".join(f"{v:.0f}" for v in value)
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _refuse_existing(paths: list[Path], overwrite: bool) -> None:
    existing = [str(p) for p in paths if p.exists()]
    if existing and not overwrite:
        verb = "exists" if len(existing) == 1 else "exist"
        raise ValueError(f"{' and '.join(existing)} already {verb}; pass --overwrite to replace")


def _tactile_render(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from PIL import Image

    from dexfruit.files import atomic_output
    from dexfruit.sim.densetact import DenseTactConfig, load_config
    from dexfruit.sim.tactile_calibration import render_pair

    base = load_config(args.config) if args.config else DenseTactConfig()
    cfg = replace(base, resolution=args.size)
    out = Path(args.out)
    paths = [out / "reference.png", out / "pressed.png"]
    _refuse_existing(paths, args.overwrite)
    for path, image in zip(paths, render_pair(cfg, args.seed), strict=True):
        with atomic_output(path) as f:
            Image.fromarray(image).save(f, format="PNG")
    print(f"wrote {paths[0]} and {paths[1]} ({args.size} px, seed {args.seed})")
    return 0


def _tactile_calibrate(args: argparse.Namespace) -> int:
    from dexfruit.sim.densetact import save_config
    from dexfruit.sim.tactile_calibration import calibrate

    pressed, reference = _read_pair(args.pressed, args.reference)
    out = Path(args.out)
    _refuse_existing([out], args.overwrite)
    calibration = calibrate(reference, pressed, progress=not args.no_progress)
    save_config(calibration.config, out)
    report = calibration.report()
    if args.json:
        print(json.dumps({"config": str(out), "statistics": report}))
        return 0
    print(f"{'statistic':<20}{'real':>10}{'fitted':>10}{'error':>10}")
    for key, row in report.items():
        print(
            f"{key:<20}{_fmt(row['target']):>10}{_fmt(row['fitted']):>10}{_fmt(row['error']):>10}"
        )
    print(f"sensor config written to {out}; use it with --tactile-config {out}")
    return 0


def _snapshot(args: argparse.Namespace) -> int:
    from dexfruit.sim.snapshot import write_snapshots

    for path in write_snapshots(Path(args.out), fruit=args.fruit, size=args.size, seed=args.seed):
        print(path)
    return 0


def _scan(args: argparse.Namespace) -> int:
    from dexfruit.sim.scan import scan_fruit

    config = ScanConfig(**fields_from_args(ScanConfig, args))
    truth = scan_fruit(args.fruit, args.size, args.seed, Path(args.out), args.grasps, config)
    print(
        f"{args.frames} frames of a {truth['fruit']['kind']} ({truth['fruit']['size']}) with "
        f"{truth['bruised_surface_pct']:.2f}% bruised surface written to {args.out}/"
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.num_workers:  # DataLoader workers need the cores; before torch loads
        use_passive_openmp_waiting()
    from dexfruit.policy.train import run_from_args

    return run_from_args(args)


def _export_policy(args: argparse.Namespace) -> int:
    from dexfruit.policy.checkpoint import export_policy

    out = export_policy(args.checkpoint, args.out, half=args.half)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    print(f"policy written to {out}/ ({size / 1e6:.1f} MB)")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from dexfruit.sim.collect import collect

    config = CollectConfig(**fields_from_args(CollectConfig, args))
    summary = collect(config, args.out, progress=not args.no_progress)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"{summary['episodes']} episodes ({summary['frames']} frames) in {summary['path']}, "
            f"{summary['bytes_on_disk'] / 1e6:.1f} MB; this run: {summary['attempts']} attempts, "
            f"expert success {summary['success_rate']:.0%}, "
            f"{summary['episodes_per_minute']:.1f} episodes/min"
        )
    if not summary["complete"]:
        print("error: gave up before reaching --episodes (too many failed demos)", file=sys.stderr)
        return 1
    return 0


def _data(args: argparse.Namespace) -> int:
    from dexfruit.data import merge_stores, store_info, validate_store

    if args.data_command == "info":
        info = store_info(args.path)
        if args.json:
            print(json.dumps(info, indent=2, default=str))
        else:
            print(
                f"{args.path}: {info['episodes']} episodes, {info['frames']} frames, "
                f"{info['bytes_on_disk'] / 1e6:.1f} MB"
            )
            for key, spec in info["keys"].items():
                print(f"  data/{key}: {spec['dtype']} {tuple(spec['shape'])}")
    elif args.data_command == "validate":
        validate_store(args.path, require_episodes=True, read=not args.quick, progress=True)
        print(f"{args.path}: OK")
    elif args.data_command == "merge":
        n = merge_stores(args.inputs, args.out, overwrite=args.overwrite)
        print(f"merged {n} episodes into {args.out}")
    elif args.data_command == "import-hdf5":
        from dexfruit.data import import_hdf5

        config = HDF5ImportConfig(**fields_from_args(HDF5ImportConfig, args))
        summary = import_hdf5(args.directory, args.out, config, progress=not args.no_progress)
        print(json.dumps(summary, indent=2, default=str))
    elif args.data_command == "export-lerobot":
        from dexfruit.data.lerobot import export_lerobot

        config = LeRobotExportConfig(**fields_from_args(LeRobotExportConfig, args))
        summary = export_lerobot(args.path, args.out, config, progress=not args.no_progress)
        print(
            f"{summary['episodes']} episodes ({summary['frames']} frames) written to "
            f"{summary['path']} as a LeRobot v3.0 dataset, {summary['bytes'] / 1e6:.1f} MB"
        )
    elif args.data_command == "import-lerobot":
        from dexfruit.data.lerobot import import_lerobot, parse_key_map

        summary = import_lerobot(
            args.dataset, args.out, parse_key_map(args.map), progress=not args.no_progress
        )
        print(f"{summary['episodes']} episodes imported into {summary['path']}")
    elif args.data_command == "view":
        from dexfruit.data.view import plot_actions, write_episode_rerun, write_episode_video

        if args.out is None and args.rerun is None:
            raise ValueError("give --out (a video) or --rerun (a recording), or both")
        if args.out is not None:
            print(write_episode_video(args.path, args.episode, args.out))
        if args.rerun is not None:
            print(write_episode_rerun(args.path, args.episode, args.rerun))
        if args.actions_plot:
            print(plot_actions(args.path, args.actions_plot))
    return 0


EVALUATION_ROLLOUT = RolloutConfig(seed=HELD_OUT_SEED)
"""`dexfruit evaluate`'s rollout defaults: trials start at the held-out seeds."""


def _add_method_options(
    p: argparse.ArgumentParser, config: RolloutConfig, one_required: bool = False
) -> None:
    """Which controller or trained policy runs, and how the policy runs (`RolloutConfig`);
    with ``one_required`` the user must name one of the two."""
    method = p.add_mutually_exclusive_group(required=True) if one_required else p
    add_field(
        method,
        config,
        "controller",
        choices=("scripted", "scripted-fixed", "expert"),
        **({"default": None} if one_required else {}),
    )
    add_field(method, config, "checkpoint", metavar="RUN_DIR")
    add_field(p, config, "latency_steps")
    add_field(p, config, "action_steps", metavar="K")
    add_field(p, config, "samples", metavar="K")
    add_field(p, config, "device")


def _add_episode_options(p: argparse.ArgumentParser, config: RolloutConfig | CollectConfig) -> None:
    """Image sizes, step limit and world options of every episode."""
    add_fields(p, config, ("image_size", "tactile_size"), doc_from=WorldConfig)
    add_field(p, config, "max_steps")
    add_field(
        p,
        config,
        "start_spread",
        doc_from=WorldConfig,
        metavar="METRES",
        note=f"At most {START_SPREAD_MAX}.",
    )
    add_field(
        p,
        config,
        "tactile_config",
        doc_from=WorldConfig,
        metavar="FILE",
        note="Use it to simulate your own sensor.",
    )


def _add_robot_options(p: argparse.ArgumentParser) -> None:
    """--robot and what `_deploy_robot` builds it from (the xArm, its cameras, the safety
    limits; the simulated fruit), for every command that drives a robot."""
    p.add_argument("--robot", choices=("sim", "xarm"), default="sim", help="the robot to drive")
    xarm = p.add_argument_group("the xArm (--robot xarm)")
    add_field(xarm, XArmConfig, "ip", "--xarm-ip")
    add_field(xarm, XArmConfig, "mode", "--xarm-mode")
    add_field(xarm, XArmConfig, "speed", "--xarm-speed", metavar="MM_S")
    add_field(xarm, XArmConfig, "start_pose", nargs=6, metavar=("X", "Y", "Z", "R", "P", "Y"))
    add_field(xarm, XArmConfig, "dry_run")
    for name in ("wrist_camera", "tactile_left", "tactile_right"):
        xarm.add_argument("--" + name.replace("_", "-"), metavar="SOURCE", help=CAMERA_SOURCES)
    limits = p.add_argument_group("safety limits (SafetyConfig; also the xArm controller's)")
    for name in ("workspace_low", "workspace_high"):
        add_field(limits, SafetyConfig, name, metavar=("X", "Y", "Z"))
    add_fields(limits, SafetyConfig, ("max_speed", "overload_energy"))
    add_field(p, RolloutConfig(), "fruit", choices=FRUITS, note="(--robot sim)")
    add_field(p, RolloutConfig(), "size", choices=SIZES, note="(--robot sim)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dexfruit",
        description="DexFruit: gentle robotic fruit handling with optical touch, in simulation "
        "and (later) on real hardware. Run `dexfruit COMMAND --help` for each command.",
    )
    parser.add_argument("--version", action="version", version=f"dexfruit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "rollout",
        help="run episodes of a grasp controller and print metrics",
        description="Run N pick-and-place episodes in the simulated world and print the "
        "paper's metrics: success rate, drop rate, true bruised surface % and % stiffness "
        "kept (stiffness probe after vs before).",
    )
    rollout = RolloutConfig()
    _add_method_options(p, rollout)
    add_field(p, rollout, "fruit", choices=FRUITS)
    add_field(p, rollout, "size", choices=SIZES)
    add_fields(p, rollout, ("episodes", "seed", "same_fruit"))
    p.add_argument("--video", metavar="PATH", help="write the first episodes as .gif or .mp4")
    p.add_argument(
        "--rerun",
        metavar="RRD",
        help="record the first episodes for the rerun viewer (.rrd): images, difference "
        "images, contact energy against tau, pose, action and jaw",
    )
    p.add_argument(
        "--probe-csv",
        metavar="DIR",
        help="write the stiffness probe of the fruit before its first episode and after its "
        "last as DIR/before.csv and DIR/after.csv (`dexfruit stiffness` reads them)",
    )
    _add_episode_options(p, rollout)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--episodes-detail", action="store_true", help="include per-episode records in the output"
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_rollout)

    p = sub.add_parser(
        "evaluate",
        help="the paper's protocol for one method on one fruit: success, bruise %%, stiffness %%",
        description="Evaluate one method (a trained policy or a scripted controller) on one "
        "fruit kind with the paper's protocol (Section V). Per size class: --fresh "
        "independent trials, each a fresh fruit from its own seed, for the success rate "
        "(with a 95 % confidence interval and how each failure happened); then --trials "
        "grasps of one fruit instance so damage builds up, for the true bruised surface % "
        "and the % stiffness kept after the last grasp. Records go to OUT/records.jsonl as "
        "trials finish (re-running the same command resumes), the summary to "
        "OUT/summary.json.",
    )
    _add_method_options(p, EVALUATION_ROLLOUT, one_required=True)
    add_field(p, EVALUATION_ROLLOUT, "fruit", choices=FRUITS, required=True)
    add_field(p, EvaluateConfig, "sizes", choices=SIZES)
    add_fields(p, EvaluateConfig, ("fresh", "trials"), metavar="N")
    add_field(p, EvaluateConfig, "stiffness")
    add_field(
        p,
        EVALUATION_ROLLOUT,
        "seed",
        note="Fresh trials use seed, seed+1, ..., the regrasp fruit seed+FRESH; no shipped "
        f"policy's demos used seeds {HELD_OUT_SEED}-{HELD_OUT_SEED + 999}.",
    )
    p.add_argument("--out", required=True, help="folder for config, records and summary")
    p.add_argument("--jobs", type=int, default=1, help="trials run at a time in separate processes")
    p.add_argument(
        "--clips",
        type=int,
        default=1,
        metavar="N",
        help="episodes filmed per size class into OUT/clips/ (wrist and tactile views; "
        "default: %(default)s)",
    )
    _add_episode_options(p, EVALUATION_ROLLOUT)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser(
        "report",
        help="Table I, the results chart and clips of `dexfruit evaluate` folders as a web page",
        description="Turn `dexfruit evaluate` folders (one method on one fruit each) into a "
        "report folder that works offline: index.html with Table I in the paper's layout "
        "(the paper's own figures beside ours, the best in bold), success per size class "
        "with 95 % intervals, stiffness kept and bruise after the regrasps, clips of "
        "trials and where every number came from; also table1.md and table1.csv.",
    )
    p.add_argument("evaluations", nargs="+", metavar="EVAL_DIR", help="`dexfruit evaluate` folders")
    p.add_argument("--out", required=True, help="report folder (created; files replaced)")
    p.add_argument(
        "--fruitsplat",
        nargs="*",
        default=[],
        metavar="DIR",
        help="FruitSplat before/after folders of `dexfruit reproduce` (OUT/fruitsplat/*)",
    )
    p.add_argument(
        "--clips",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="copy the evaluations' filmed trials into the page; --no-clips keeps it small "
        "enough to commit (default: %(default)s)",
    )
    p.set_defaults(func=_report)

    p = sub.add_parser(
        "deploy",
        help="run a trained policy on a robot at 10 Hz, with overlapped inference and safety",
        description="The policy loop the hardware uses: each tick reads an observation, sends "
        "the planned action through the safety layer (workspace box, speed, acceleration and "
        "turn limits, tactile overload, stale streams, e-stop; a stop holds the arm) and "
        "sleeps to the next deadline, while the next chunk is computed in a worker thread. "
        "--robot sim is the simulated world, --robot xarm the xArm7 with its cameras (try "
        "--dry-run first; space e-stops, q or Ctrl-C stops the run). docs/hardware.md has the "
        "safety defaults and the first-run checklist.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", metavar="RUN_DIR", help="policy to run here")
    source.add_argument(
        "--policy-server",
        metavar="HOST:PORT",
        help="ask a `dexfruit serve` (e.g. on a GPU box) for the chunks instead",
    )
    add_field(p, ServeConfig, "token_file", metavar="FILE", note="(--policy-server)")
    deploy_config = DeployConfig()
    add_fields(p, deploy_config, ("episodes", "seed", "max_ticks"))
    _add_robot_options(p)
    add_field(p, RolloutConfig(), "device")
    add_fields(p, RolloutConfig(), ("image_size", "tactile_size"), doc_from=WorldConfig)
    p.add_argument(
        "--rerun",
        metavar="OUT.rrd",
        help="record every tick (cameras, tactile difference and energy, pose, the target "
        "sent) for the rerun viewer",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_deploy)

    p = sub.add_parser(
        "record",
        help="record teleoperated demonstrations on a robot into an episode store",
        description="Teleoperate a robot at 10 Hz and store each episode in the zarr "
        "episode store `dexfruit collect` writes (same keys and image sizes; re-running with "
        "the same --out appends). Every target goes through the safety layer; each stored "
        "action is the target actually sent; the tactile references are taken at each "
        "episode's start. Keys: Enter starts an episode and stops it (kept), Backspace or x "
        "discards it, Esc or Q quits (an episode in progress is discarded); w/s a/d r/f "
        "move the tool in x/y/z, q/e turn it, space or c closes the jaw, o opens it. "
        "docs/hardware.md has the SpaceMouse set-up.",
    )
    _add_robot_options(p)
    p.add_argument(
        "--teleop",
        choices=("keyboard", "spacemouse", "expert"),
        default="keyboard",
        help="who drives: the keyboard, a SpaceMouse (episode keys on the keyboard), or "
        "expert: the simulated expert, no person needed (--robot sim only) "
        "(default: %(default)s)",
    )
    p.add_argument("--out", required=True, help="store path, e.g. data/strawberry-teleop.zarr")
    add_fields(
        p,
        RecordConfig(),
        ("episodes", "seed", "max_ticks", "image_size", "tactile_size", "keep_failed"),
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_record)

    p = sub.add_parser(
        "serve",
        help="answer `deploy --policy-server` with a policy's action chunks (for a GPU box)",
        description="Serve a trained policy to a robot PC without a GPU: `dexfruit deploy "
        "--policy-server HOST:PORT` on the robot PC sends observation windows and gets action "
        "chunks back, over TCP in length-prefixed frames (JSON header and numpy .npz body, "
        "never pickle). Listens on 127.0.0.1 unless --host says otherwise: reach it through "
        "an SSH tunnel, or give --token-file. docs/hardware.md has the protocol.",
    )
    p.add_argument("--checkpoint", required=True, metavar="RUN_DIR", help="policy to serve")
    add_field(p, RolloutConfig(), "device")
    add_fields(p, ServeConfig, ("host", "port"))
    add_field(p, ServeConfig, "token_file", metavar="FILE")
    add_fields(p, ServeConfig, ("max_message_mb", "read_timeout_s"))
    p.set_defaults(func=_serve)

    p = sub.add_parser(
        "stiffness",
        help="%% stiffness kept from two probe recordings (a rig's, or the simulator's)",
        description="Read two probe recordings (CSV with columns point, angle_deg, "
        "displacement_mm, force_n; angle_deg optional; one or many readings per point) made "
        "before and after handling, fit k = F / d per point (least squares through the "
        "origin) and print k per point and the paper's % stiffness kept (mean k after / mean "
        "k before). `dexfruit rollout --probe-csv DIR` writes the simulator's probe in the "
        "same format.",
    )
    p.add_argument("before", help="probe recording before handling (.csv)")
    p.add_argument("after", help="probe recording after handling (.csv)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_stiffness)

    p = sub.add_parser(
        "reproduce",
        help="the paper's study end to end: policies, evaluation, FruitSplat scans, report",
        description="Every stage of the paper's study into OUT, each cached and resumed where "
        "it stopped: the policies (shipped in models/ where they fit, else expert demos and "
        "training), the evaluation protocol for each policy and baseline, turntable scans of "
        "one handled fruit before and after its regrasps, FruitSplat on both, and the report "
        "page (OUT/report/index.html). Profiles: smoke (a tiny trained policy, every stage in "
        "minutes), demo (the shipped policy and a trimmed protocol, the main job), quick (the "
        "full protocol at cpu-profile sizes, hours) and paper (the paper's policy settings, "
        "for GPUs).",
    )
    p.add_argument("--profile", choices=("smoke", "demo", "quick", "paper"), default="demo")
    p.add_argument("--out", required=True, help="run folder (resumed if it holds this profile)")
    p.add_argument(
        "--jobs", type=int, default=2, help="evaluation processes (default: %(default)s)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_reproduce)

    p = sub.add_parser(
        "tactile", help="tactile tools: contact energy, appearance statistics, calibration"
    )
    tsub = p.add_subparsers(dest="tactile_command", required=True, metavar="TOOL")
    e = tsub.add_parser(
        "energy",
        help="contact energy of a sensor frame against its reference",
        description="Contact energy E = sum(g^2) of the difference image g = |gray(frame) - "
        "gray(reference)| x gain / 255, normalised to 224x224 pixels so the paper's "
        "tau = 500 holds at any resolution. Use it to calibrate tau on a real DenseTact.",
    )
    e.add_argument("--reference", required=True, help="image of the unpressed sensor")
    e.add_argument("frame", help="image to test for contact")
    e.add_argument("--tau", type=float, default=None, help="contact threshold (default 500)")
    e.add_argument("--gain", type=float, default=GAIN, help="difference gain (default %(default)s)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_tactile_energy)

    e = tsub.add_parser(
        "stats",
        help="appearance statistics of a sensor frame, beside a real DenseTact's",
        description="Statistics on the inner disc (radius 0.4 x image side): mean R, G, B, grey "
        "std (illumination gradient), texture std (grey minus its 3 px Gaussian blur) and "
        "speckle half-width (first x-lag where the texture's autocorrelation < 0.5); with "
        "--reference also how much the frame changed (mean |grey change|, share of pixels "
        "changed by more than 10, 99th percentile, pixel noise) and the contact energy. "
        "Compare your sensor with the simulator (`dexfruit tactile render`).",
    )
    e.add_argument("frame", help="sensor image (PNG/JPEG; 16-bit grey is scaled to 8 bits)")
    e.add_argument("--reference", help="image of the same sensor unpressed")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=_tactile_stats)

    e = tsub.add_parser(
        "render",
        help="synthesise an unpressed and a pressed DenseTact frame",
        description="Write OUT/reference.png and OUT/pressed.png from the DenseTact synthesis: "
        "the pressed frame is the holding-grasp-sized press (a 15 mm-radius sphere 0.3 mm "
        "into the dome's apex, the depth a medium strawberry's hold presses the gel).",
    )
    e.add_argument("--size", type=int, default=256, help="image side in pixels")
    e.add_argument("--seed", type=int, default=0, help="draws the dot pattern and the noise")
    e.add_argument(
        "--config",
        metavar="FILE",
        help="sensor config (TOML) to render instead of "
        "the built-in one, e.g. from `dexfruit tactile calibrate`",
    )
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--overwrite", action="store_true", help="replace existing PNGs in OUT")
    e.set_defaults(func=_tactile_render)

    e = tsub.add_parser(
        "calibrate",
        help="fit the DenseTact synthesis to your own sensor's frames",
        description="Fit the synthesis (LED colours and powers, illumination gradient, dot "
        "size and contrast, camera noise, shading gain) to one undeformed frame and one frame "
        "of a light holding press (a fruit or a ~3 cm ball pressed gently into the dome's "
        "centre, about 0.3 mm), write the fitted sensor config, and report how close the "
        "fitted synthesis comes on every statistic of `dexfruit tactile stats`. Use the "
        "result with `collect`/`rollout --tactile-config FILE` or "
        "gym.make(..., tactile_config=FILE). Takes about a minute at 256 px.",
    )
    e.add_argument("reference", help="image of the unpressed sensor")
    e.add_argument("pressed", help="image of the same sensor under a light holding press")
    e.add_argument("--out", required=True, metavar="FILE", help="sensor config to write (.toml)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing FILE")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=_tactile_calibrate)

    from dexfruit.policy.config import add_arguments as add_train_arguments

    p = sub.add_parser(
        "train",
        help="train a tactile diffusion policy on an episode store",
        description="Train a diffusion policy (variants: vision, touch, vision_touch, dexfruit = "
        "the paper's vision/touch switch; state = a simulator-only reference on the privileged "
        "fruit position) on an episode store. Profiles: cpu (small, this "
        "machine) and paper (the paper's settings, for GPUs; multi-GPU: `accelerate launch -m "
        "dexfruit.policy.train ...`). Logs to RUN_DIR/metrics.csv and RUN_DIR/tb (TensorBoard); "
        "checkpoints in RUN_DIR/checkpoints; --resume continues.",
    )
    add_train_arguments(p)
    p.set_defaults(func=_train)

    p = sub.add_parser(
        "export-policy",
        help="copy a trained policy's inference files (no optimiser state) to a folder",
        description="Write the EMA weights, config, normaliser and data fingerprint of a "
        "checkpoint (or a run's last one) to OUT, e.g. models/strawberry/dexfruit, so it can "
        "ship and be loaded by `dexfruit rollout --checkpoint OUT` and Policy.load(OUT). "
        "Other files in OUT (a model card) are kept; the copy is atomic.",
    )
    p.add_argument("checkpoint", help="a `dexfruit train` run directory or a checkpoint")
    p.add_argument("out", help="destination folder")
    p.add_argument(
        "--half",
        action="store_true",
        help="store the weights as float16 (half the size; loaded back as float32)",
    )
    p.set_defaults(func=_export_policy)

    p = sub.add_parser(
        "collect",
        help="record expert demonstrations in the simulator into an episode store",
        description="Record demonstrations of the simulated expert (the tactile grasp; every "
        "episode draws its start pose, fruit instance and size and the expert's speed) into "
        "a crash-safe zarr episode store. Only successful demos are kept unless "
        "--keep-failed. Re-running with the same --out resumes.",
    )
    collect = CollectConfig()
    add_field(p, collect, "fruit", choices=FRUITS, required=True)
    add_field(
        p,
        collect,
        "sizes",
        "--size",
        choices=SIZES,
        action="append",
        nargs=None,
        default=None,
        note="Repeat the option for several classes.",
    )
    add_field(p, collect, "episodes")
    add_field(p, collect, "seed")
    p.add_argument("--out", required=True, help="store path, e.g. data/strawberry.zarr")
    add_field(p, collect, "keep_failed")
    add_field(p, collect, "action_noise", metavar="METRES")
    add_field(p, collect, "speed_spread", metavar="M_PER_S")
    add_field(p, collect, "gripper_noise", metavar="CLOSURE")
    add_field(p, collect, "gripper_pause_rate", "--gripper-pauses", metavar="RATE")
    add_field(p, collect, "early_close_rate", "--early-close", metavar="SHARE")
    add_field(p, collect, "hold_noise", metavar="METRES")
    _add_episode_options(p, collect)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_collect)

    p = sub.add_parser("data", help="inspect, check, merge, import, export and view episode stores")
    dsub = p.add_subparsers(dest="data_command", required=True, metavar="TOOL")
    d = dsub.add_parser("info", help="episodes, frames, keys and size of a store")
    d.add_argument("path")
    d.add_argument("--json", action="store_true")
    d = dsub.add_parser(
        "validate", help="check a store is complete and consistent, reading every chunk"
    )
    d.add_argument("path")
    d.add_argument(
        "--quick",
        action="store_true",
        help="check the layout and that every chunk file exists, without decoding the data",
    )
    d = dsub.add_parser("merge", help="merge stores with the same schema into a new one")
    d.add_argument("out")
    d.add_argument("inputs", nargs="+")
    d.add_argument("--overwrite", action="store_true")
    d = dsub.add_parser(
        "import-hdf5",
        help="import the paper's HDF5 recordings (episode_N.hdf5) into a store",
        description="Import real recordings in the paper's format (pose (T,7) xyz + w-first "
        "quaternion, gripper, LZF images (T,3,H,W) rs_wrist_rgb, dt_left, dt_right): poses "
        "become 10-D, actions the next commanded pose, images are resized with the policy's "
        "own resize, tactile references are each sensor's first frame.",
    )
    d.add_argument("directory")
    d.add_argument("out")
    hdf5 = HDF5ImportConfig()
    add_field(d, hdf5, "size", "--image-size")
    add_fields(d, hdf5, ("every", "source_hz", "gripper_units", "fruit", "size_class"))
    d.add_argument("--no-progress", action="store_true")
    d = dsub.add_parser(
        "export-lerobot",
        help="write a store as a LeRobotDataset v3.0 (parquet + mp4), for LeRobot's policies",
        description="Write every episode of STORE as a LeRobot v3.0 dataset in OUT_DIR: "
        "meta/info.json, stats.json, tasks.parquet and episodes, data/ parquet (action, "
        "observation.state, observation.contact_energy, ...) and one H.264 video stream per "
        "camera under videos/ (wrist, both tactile sensors and each sensor's reference frame, "
        "from which the tactile difference is recomputed). docs/episode-store.md has the "
        "layout and the round trip's measured loss.",
    )
    d.add_argument("path", metavar="STORE")
    d.add_argument("out", metavar="OUT_DIR")
    export = LeRobotExportConfig()
    add_field(d, export, "fps", metavar="HZ")
    add_fields(d, export, ("crf", "pix_fmt", "gop", "robot_type", "overwrite"))
    d.add_argument("--no-progress", action="store_true")
    d = dsub.add_parser(
        "import-lerobot",
        help="bring a LeRobotDataset v3.0 into a new store",
        description="Read a LeRobot v3.0 dataset (one exported by `export-lerobot`, or a "
        "recording made with LeRobot's tools) into a new episode store. --map names the "
        "dataset's feature for a store key where they differ, e.g. --map "
        "wrist_rgb=observation.images.front pose=observation.state; a tactile reference the "
        "dataset lacks becomes each episode's first frame of that sensor.",
    )
    d.add_argument("dataset", metavar="DATASET_DIR")
    d.add_argument("out", metavar="OUT_STORE")
    d.add_argument("--map", nargs="+", metavar="KEY=FEATURE", help="store key = dataset feature")
    d.add_argument("--no-progress", action="store_true")
    d = dsub.add_parser(
        "view", help="video or rerun recording of one episode (+ a plot of actions across episodes)"
    )
    d.add_argument("path")
    d.add_argument("--episode", type=int, default=0)
    d.add_argument("--out", help=".mp4 or .gif")
    d.add_argument(
        "--rerun",
        metavar="RRD",
        help="also (or instead) write a rerun recording (.rrd): images, difference images, "
        "contact energy against tau, pose, action and jaw on one timeline; open it with "
        "`rerun RRD`",
    )
    d.add_argument("--actions-plot", metavar="PNG", help="also plot all episodes' actions")
    p.set_defaults(func=_data)

    p = sub.add_parser(
        "scan",
        help="render a turntable capture of a simulated fruit, with ground truth",
        description="Render a 360-degree turntable capture of one simulated fruit (fresh, or "
        "after --grasps over-squeezing grasps): DIR/video.mp4, DIR/images/, a nerfstudio-style "
        "DIR/transforms.json, and DIR/ground_truth.json with the true bruised surface % and "
        "per-frame fruit and bruise masks (DIR/masks/) from the simulator's damage state.",
    )
    p.add_argument("--fruit", choices=FRUITS, default="strawberry")
    p.add_argument("--size", choices=SIZES, default="medium")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--grasps",
        type=int,
        default=0,
        help="damaging grasps (6 mm per finger past contact) before the scan",
    )
    add_field(p, ScanConfig, "frames")
    add_field(p, ScanConfig, "image_size")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_scan)

    p = sub.add_parser(
        "hardware", help="the rig's devices: which cameras, RealSense, SpaceMouse and xArm answer"
    )
    hsub = p.add_subparsers(dest="hardware_command", required=True, metavar="TOOL")
    h = hsub.add_parser(
        "check",
        help="list the devices this machine reaches and say what is missing (nothing moves)",
        description="Open every /dev/video* node with OpenCV (V4L2) and read a frame, list "
        "RealSense serial numbers, try importing pyspacemouse and, given --xarm-ip, connect to "
        "the xArm for its firmware version and error codes (nothing is sent that moves or "
        "enables it). Exit code 0 when a camera answers and, if asked, the xArm did; 1 "
        "otherwise.",
    )
    add_field(h, XArmConfig, "ip", "--xarm-ip", default=None, note="Give it to check the arm.")
    h.add_argument("--json", action="store_true", help="print one JSON object")
    h.set_defaults(func=_hardware)

    p = sub.add_parser(
        "snapshot",
        help="render pictures of the scene and the tactile images",
        description="Render the scene overview, the wrist camera view and the DenseTact "
        "images before and at contact, as PNGs.",
    )
    p.add_argument("--out", default="docs/images")
    p.add_argument("--fruit", choices=FRUITS, default="strawberry")
    p.add_argument("--size", choices=SIZES, default="medium")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_snapshot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(args.func, args, "dexfruit")


if __name__ == "__main__":
    sys.exit(main())
