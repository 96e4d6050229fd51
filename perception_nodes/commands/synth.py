"""`perception synth export | contact-sheet` and `perception bench synth`."""
from __future__ import annotations

import argparse


def register(groups: dict) -> None:
    ex = groups["synth"].add_parser("export",
                                    help="write a synthetic dataset (format: perception_nodes/synth/dataset.py)")
    ex.add_argument("--out", required=True, help="output directory")
    ex.add_argument("--frames", type=int, default=100)
    ex.add_argument("--seed", type=int, default=None, help="first scene seed (default: start of --split)")
    ex.add_argument("--split", choices=("train", "val", "test"), default=None,
                    help="seed range the scenes must come from (train 0.., val 1e6.., test 2e6..)")
    ex.add_argument("--width", type=int, default=1280)
    ex.add_argument("--height", type=int, default=720)
    ex.add_argument("--drive", action="store_true", help="export consecutive frames of Drive(seed) instead of scenes")
    ex.add_argument("--fps", type=float, default=10.0, help="frame rate of --drive")
    ex.set_defaults(func=_export)

    cs = groups["synth"].add_parser("contact-sheet", help="PNG of varied frames beside their depth and class maps")
    cs.add_argument("--out", required=True, help="output PNG")
    cs.add_argument("--rows", type=int, default=8)
    cs.add_argument("--seed", type=int, default=None, help="first candidate seed (default DEFAULT_TEST_SEED)")
    cs.add_argument("--cell-width", type=int, default=480)
    # the trainers' scene options (synth/variety.py add_arguments; not imported here: --help stays light)
    cs.add_argument("--wide-world", action="store_true", help="the wide world's roads (World(seed, wide=True))")
    cs.add_argument("--parked-cars", action="store_true", help="cars parked at the kerbs (World(seed, parked=True))")
    cs.add_argument("--random-camera", action="store_true",
                    help="each scene through synth.camera.random_camera(seed) (GT drawn on the image too, the "
                         "hood's ego mask outlined)")
    cs.add_argument("--sensor-effects", type=float, default=0.0, metavar="STRENGTH",
                    help="the images through synth.sensor.sensor_effects at this strength (0 off .. 1)")
    cs.set_defaults(func=_contact_sheet)

    bs = groups["bench"].add_parser("synth", help="render speed of the synthetic world (frames/s, one core)")
    bs.add_argument("--frames", type=int, default=40)
    bs.add_argument("--seed", type=int, default=None)
    bs.add_argument("--json", default=None, help="also write the figures as JSON")
    bs.set_defaults(func=_bench)


def _seed_range(args: argparse.Namespace) -> int:
    from perception_nodes.synth import SPLITS

    seed = args.seed
    if args.split is not None:
        rng = SPLITS[args.split]
        seed = rng.start if seed is None else seed
        if seed not in rng or seed + args.frames - 1 not in rng:
            raise ValueError(f"seeds {seed}..{seed + args.frames - 1} are outside the {args.split} split {rng}")
    return 0 if seed is None else seed


def _export(args: argparse.Namespace) -> int:
    import time

    from perception_nodes.synth import CameraModel, Drive, render_scene
    from perception_nodes.synth.dataset import export

    seed = _seed_range(args)
    cam = CameraModel().scaled(args.width, args.height)
    t0 = time.perf_counter()

    def frames():
        drive = Drive(seed, camera=cam, fps=args.fps) if args.drive else None
        for i in range(args.frames):
            yield drive.frame(i) if drive else render_scene(seed + i, cam)
            if (i + 1) % 100 == 0:
                print(f"{i + 1}/{args.frames} frames", flush=True)

    info = {"split": args.split, "seed": seed, "drive": bool(args.drive), "fps": args.fps if args.drive else None}
    out = export(args.out, frames(), info, cam)
    print(f"wrote {args.frames} frames ({args.width}x{args.height}, seed {seed}) to {out} "
          f"in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


def _contact_sheet(args: argparse.Namespace) -> int:
    from pathlib import Path

    import cv2

    from perception_nodes.synth import DEFAULT_TEST_SEED
    from perception_nodes.synth.viz import contact_sheet

    if not 0.0 <= args.sensor_effects <= 1.0:
        raise ValueError(f"--sensor-effects {args.sensor_effects} must be in [0, 1]")
    sheet = contact_sheet(DEFAULT_TEST_SEED if args.seed is None else args.seed, args.rows, args.cell_width,
                          random_camera=args.random_camera, sensor_strength=args.sensor_effects,
                          wide=args.wide_world, parked=args.parked_cars)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, sheet)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})", flush=True)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.synth import DEFAULT_TEST_SEED
    from perception_nodes.synth.bench import bench_render

    seed = DEFAULT_TEST_SEED if args.seed is None else args.seed
    rows, figures = [], {"frames": args.frames, "seed": seed}
    for name, w, h, drive in (("scenes", 1280, 720, False), ("drive", 1280, 720, True), ("scenes", 320, 180, False)):
        r = bench_render(seed, args.frames, w, h, drive)
        rows.append([name, f"{w}x{h}", args.frames, r["fps_wall"], r["fps_cpu"], r["ms_per_frame_cpu"]])
        figures[f"{name}_{w}x{h}"] = r
    report.print_table("synthetic world render speed (one core: cv2 1 thread, CPU affinity 1 core)",
                       ["mode", "size", "frames", "frames/s (wall)", "frames/s (CPU time)", "ms/frame (CPU)"], rows)
    report.write_json(args.json, figures)
    return 0
