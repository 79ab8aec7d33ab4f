"""The ``fsai`` command line: parses options, calls the library, prints summaries.

No algorithms live here. Every :class:`~fsai_tools.errors.FsaiError` is turned into a
one-line ``error:`` message and its exit code in :func:`main`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from fsai_tools import __version__
from fsai_tools.cliparams import SEED, FiniteFloat, NameList, count, default_of
from fsai_tools.errors import FsaiError, Terminated, UsageError
from fsai_tools.pipelines.depth.registry import DEFAULT_TIERS, TIER_NAMES
from fsai_tools.weights import DEFAULT_DETECTOR

INTERNAL_ERROR_EXIT = 70  # an unexpected exception: a bug, never a user error


_INGEST = 'fsai_tools.datasets.ingest', 'IngestOptions'
_SIM = 'fsai_tools.datasets.sim.simulate', 'SimOptions'
_SCENE = 'fsai_tools.datasets.sim.scene', 'SceneConfig'
_DEPTH = 'fsai_tools.evals.depth', 'DepthOptions'
_SLAM = 'fsai_tools.evals.slam', 'SlamOptions'
_YOLO = 'fsai_tools.pipelines.detection.train', 'TrainConfig'
_KP = 'fsai_tools.pipelines.keypoints.train', 'KeypointTrainConfig'
_PRECISION_HELP = ('auto: bfloat16 autocast (channels-last) only where the device runs it '
                   'natively (CUDA with bf16; a CPU with AVX512-BF16 or AMX, confirmed by a '
                   'cached micro-benchmark), else fp32. bf16 on a CPU without those '
                   'instructions is emulated and several times slower than fp32 (a warning '
                   'gives the measured factor). The choice is printed and recorded in the '
                   'checkpoints and the --json result.')
_TOL = 'fsai_tools.evals.calib', 'Tolerances'


def _tier_names() -> list[str]:
    return list(TIER_NAMES)


def _variant_names() -> list[str]:
    from fsai_tools.pipelines.slam import VARIANTS
    return list(VARIANTS)


def _check_files(force: bool, inputs: object, outs: object = (), **files: Path | None) -> None:
    """Refuse single-file outputs before any work (keyword: the option, _ for -)."""
    from fsai_tools.outputs import check_files

    check_files(force, list(inputs), {f'--{k.replace("_", "-")}': v for k, v in files.items()},
                list(outs))


def _write_json(path: Path | None, data: object, force: bool = False,
                inputs: object = ()) -> None:
    if path is not None:
        from fsai_tools.outputs import write_json
        write_json(path, data, force, list(inputs))


def _echo(lines: list[str]) -> None:
    for line in lines:
        click.echo(line)


@click.group(context_settings={'help_option_names': ['-h', '--help'], 'max_content_width': 100})
@click.version_option(__version__, prog_name='fsai')
def cli() -> None:
    """fsai: datasets, depth, detection and SLAM evaluation for Formula Student Driverless.

    A team records ROS bags on the car or in a simulator; `fsai ingest` turns them into a
    dataset that later commands read and never change. Run `fsai COMMAND --help` for each.
    """


@cli.command()
@click.argument('sources', nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Dataset folder to create.')
@click.option('--rig', type=click.Path(path_type=Path), help='Rig YAML (else camera_info + /tf_static, else the default ZED 2i + VLP16 rig).')
@click.option('--map', 'map_csv', type=click.Path(path_type=Path), help='Surveyed cone map: EUFS CSV (x, y) or tag,latitude,longitude.')
@click.option('--labels', type=click.Path(path_type=Path), help='Box labels: YOLO folder, COCO JSON or FSOCO/Supervisely folder; files named by frame number or left stamp (ns).')
@click.option('--static', 'static_csv', type=click.Path(path_type=Path), help='Static-test CSV of measured cones: class and x,y or range_m,bearing_deg (vehicle frame).')
@click.option('--left', help='Left image topic (default: found by type and name).')
@click.option('--right', help='Right image topic.')
@click.option('--lidar', help='LiDAR topic: PointCloud2, or raw packets (velodyne_msgs/VelodyneScan, pandar_msgs/PandarScan) decoded at ingest.')
@click.option('--odom', help='Odometry topic (nav_msgs/Odometry).')
@click.option('--truth-pose', help='Ground-truth pose topic (Odometry or EUFS CarState).')
@click.option('--tolerance-ms', type=FiniteFloat(0, 1000), default=default_of(*_INGEST, 'tolerance_ms'), show_default=True, help='Max stamp difference to attach a right image or cloud to a left image.')
@click.option('--require', type=NameList(['right', 'lidar']), default='', help='Keep only frames that have these: right,lidar.')
@click.option('--skip-bad', is_flag=True, help='Skip messages that cannot be decoded (counted) instead of stopping.')
@click.option('--follow-symlinks', is_flag=True, help='Image sets: let symlinks inside the set point outside it (paths written in label files must stay inside either way).')
@click.option('--frames-from', type=click.Choice(['left', 'lidar']), help='A frame per left image, or per LiDAR sweep (a LiDAR-only dataset; the default when the bag has no camera).')
@click.option('--lidar-calibration', type=click.Path(path_type=Path), help="LiDAR packets: the sensor's calibration (Hesai angle-correction CSV, required for Pandar40P; velodyne_pointcloud YAML, default: the model's bundled one).")
@click.option('--lidar-model', help='Velodyne packets without a product id: VLP16, PuckHiRes, VLP32A/B/C, HDL32E, HDL64E_S1/S2/S3, VLS128.')
@click.option('--point-fields', help='KITTI folders: the float32 columns of velodyne/*.bin, comma-separated (default x,y,z,intensity; also ring, time, return_type; other names are read and dropped).')
@click.option('--classes', type=click.Path(path_type=Path), help='KITTI folders: YAML mapping label types to classes (e.g. "Cone_B: blue"); blue_cone, Blue, OrangeBig and the like are known.')
@click.option('--force', is_flag=True, help='Replace an existing dataset (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the summary as JSON.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def ingest(sources: tuple[Path, ...], out: Path, rig: Path | None, map_csv: Path | None,
           labels: Path | None, static_csv: Path | None, left: str | None, right: str | None,
           lidar: str | None, odom: str | None, truth_pose: str | None, tolerance_ms: float,
           require: tuple[str, ...], skip_bad: bool, follow_symlinks: bool,
           frames_from: str | None, lidar_calibration: Path | None, lidar_model: str | None,
           point_fields: str | None, classes: Path | None,
           force: bool, json_path: Path | None, quiet: bool) -> None:
    """Turn bags (ROS1 .bag, rosbag2 folders, .db3, .mcap), an image set or a KITTI 3D-object
    folder (calib/, image_2/, image_3/, velodyne/, label_2/) into a dataset.

    \b
    Examples:
      fsai ingest run1.mcap --out data/run1
      fsai ingest day2/ --out data/day2 --map survey.csv --require right,lidar
      fsai ingest fsoco_subset/ --out data/fsoco
      fsai ingest pandar_bag/ --out data/lidar --lidar-calibration Pandar40P.csv
      fsai ingest kitti_cones/training --out data/kitti --classes classes.yaml
    """
    from fsai_tools.datasets.ingest import IngestOptions
    from fsai_tools.datasets.ingest import ingest as run_ingest

    opts = IngestOptions(out=out, rig=rig, map_csv=map_csv, labels=labels, static_csv=static_csv,
                         overrides={'left': left, 'right': right, 'lidar': lidar, 'odom': odom,
                                    'truth_pose': truth_pose},
                         tolerance_ms=tolerance_ms, require=require, skip_bad=skip_bad,
                         force=force, progress=not quiet, sources=sources,
                         follow_symlinks=follow_symlinks, frames_from=frames_from,
                         lidar_calibration=lidar_calibration, lidar_model=lidar_model,
                         point_fields=point_fields, classes=classes)
    _check_files(force, opts.inputs(), [out], json=json_path)
    report = run_ingest(list(sources), opts)
    _echo(report.lines())
    _write_json(json_path, report.to_json(), force, opts.inputs())


@cli.command()
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--frames', help='Frames to draw, e.g. "0,10,20-25" (default: 10 spread over the run).')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Folder for the pictures.')
@click.option('--force', is_flag=True, help='Replace an existing --out folder.')
def show(dataset: Path, frames: str | None, out: Path, force: bool) -> None:
    """Overlay pictures: boxes with class and true range, keypoints, LiDAR points by range.

    \b
    Example:
      fsai show data/run1 --frames 0,50-55 --out look/
    """
    from fsai_tools.datasets.dataset import Dataset, DatasetError
    from fsai_tools.outputs import check_output
    from fsai_tools.overlay import parse_frames
    from fsai_tools.overlay import show as run_show

    parse_frames(frames, [])
    check_output(out, force, [dataset], 'dir', DatasetError)
    ds = Dataset(dataset)
    sel = parse_frames(frames, [int(f) for f in ds.frames['frame']])
    if not sel:
        raise UsageError(f'--frames {frames!r}: none of these frames is in {dataset}')
    paths = run_show(ds, sel, out, force)
    click.echo(f'wrote {len(paths)} pictures to {out}')


EXPORT_FORMATS = ('yolo', 'coco', 'fsoco', 'tum', 'rektnet', 'kitti', 'foxglove')


@cli.command()
@click.argument('args', nargs=-1, required=True, metavar='[FORMAT] DATASET')
@click.option('--format', 'fmt_opt', type=click.Choice(EXPORT_FORMATS), help='The format (instead of the FORMAT argument): ' + ', '.join(EXPORT_FORMATS) + '. foxglove: one MCAP file (--out FILE.mcap) and FILE.layout.json beside it.')
@click.option('--out', type=click.Path(path_type=Path), help='Folder to create (foxglove: the .mcap file). Required.')
@click.option('--point-fields', default='x,y,z,intensity', show_default=True, help='--format kitti: the float32 columns written to velodyne/*.bin (x, y, z, intensity, ring, time, return_type).')
@click.option('--runs', multiple=True, type=click.Path(path_type=Path), help='foxglove: a run folder of this dataset (detect, eval-depth, eval-slam, plan, eval-control, a reference dataset) or a folder of them; repeat for more.')
@click.option('--force', is_flag=True, help='Replace an existing folder (foxglove: the file and its layout).')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def export(args: tuple[str, ...], fmt_opt: str | None, out: Path | None, point_fields: str,
           runs: tuple[Path, ...], force: bool, quiet: bool) -> None:
    """Write a dataset as YOLO (ultralytics layout), COCO, FSOCO/Supervisely, TUM trajectories,
    MIT RekTNet crops (images/ and rektnet_label.csv), the KITTI 3D-object layout (calib/,
    image_2/, image_3/, velodyne/, label_2/, poses.txt, times.txt; read back by fsai ingest),
    or a Foxglove MCAP with the results of run folders.

    \b
    Examples:
      fsai export yolo data/run1 --out yolo_run1     # images/, labels/, data.yaml
      fsai export tum data/run1 --out traj           # odometry.tum, truth.tum
      fsai export rektnet data/run1 --out kp_run1    # crops + rektnet_label.csv (MIT's format)
      fsai export data/run1 --format kitti --out kitti_run1
      fsai export data/run1 --format foxglove --out run1.mcap --runs runs/depth --runs runs/slam
    """
    fmt, dataset = _export_args(args, fmt_opt)   # the format is checked first, then --out
    if out is None:
        raise UsageError("export: missing option '--out' (the folder to create)")
    if fmt != 'kitti' and point_fields != 'x,y,z,intensity':
        raise UsageError(f'--point-fields: only for --format kitti (not {fmt})')
    if fmt != 'foxglove' and runs:
        raise UsageError('--runs is for --format foxglove')
    if fmt == 'foxglove':
        from fsai_tools.foxglove import export_foxglove
        _echo(export_foxglove(dataset, out, list(runs), force, not quiet).lines())
        return
    from fsai_tools.datasets.export import export as run_export

    writers: dict[str, object] = {}
    if fmt == 'rektnet':      # the crops are cut by the keypoint pipeline
        from fsai_tools.pipelines.keypoints.data import write_mit_csv
        writers['rektnet'] = write_mit_csv
    if fmt == 'kitti':
        from fsai_tools.datasets.kitti import export_kitti, parse_fields
        fields = parse_fields(point_fields)
        writers['kitti'] = lambda ds, tmp: export_kitti(ds, tmp, fields, progress=not quiet)
    path = run_export(fmt, dataset, out, force=force, writers=writers)
    click.echo(f'exported {dataset} as {fmt} to {path}')


def _export_args(args: tuple[str, ...], fmt_opt: str | None) -> tuple[str, Path]:
    """(format, dataset) of ``export FORMAT DATASET`` or ``export DATASET --format F``."""
    if fmt_opt is not None:
        if len(args) != 1:
            raise UsageError(f'export --format {fmt_opt}: give one DATASET (got {" ".join(args)})')
        return fmt_opt, Path(args[0])
    if args[0] not in EXPORT_FORMATS:
        raise UsageError(f'export: FORMAT {args[0]!r} is not one of {", ".join(EXPORT_FORMATS)}; '
                         'give FORMAT DATASET or DATASET --format FORMAT')
    if len(args) != 2:
        raise UsageError(f'export {args[0]}: give one DATASET (got {" ".join(args[1:]) or "none"})')
    return args[0], Path(args[1])


@cli.command()
@click.option('--track', default='small_track', show_default=True, help='Bundled track (small_track, FSDS_Training, peanut, acceleration, skidpad), an EUFS/FSDS CSV, or random:SEED.')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='rosbag2 folder to write (metadata.yaml + .mcap).')
@click.option('--seed', type=SEED, default=default_of(*_SIM, 'seed'), show_default=True, help='Seed of every random choice: same seed, same bag.')
@click.option('--duration', type=FiniteFloat(1, 3600), help='Seconds to record, 1 to 3600 (default: the laps or the event).')
@click.option('--laps', type=count(1, 100), default=default_of(*_SIM, 'laps'), show_default=True, help='Laps of a loop track.')
@click.option('--rig', 'rig_path', type=click.Path(path_type=Path), help='Rig YAML the scene is rendered with (default: ZED 2i + VLP16).')
@click.option('--advertise-rig', type=click.Path(path_type=Path), help='Fault: write this rig into camera_info and /tf_static instead (a stale calibration).')
@click.option('--time-offset-ms', type=FiniteFloat(-1000, 1000), default=default_of(*_SIM, 'time_offset_ms'), show_default=True, help='Fault: shift the camera stamps against the LiDAR by this much.')
@click.option('--stack-output', is_flag=True, help='Also record a simulated online stack: noisy cones in base_link and a drifting pose.')
@click.option('--knocked-share', type=FiniteFloat(0, 1), default=default_of(*_SCENE, 'knocked_share'), show_default=True, help='Share of cones knocked over (0 to 1).')
@click.option('--displaced-share', type=FiniteFloat(0, 1), default=default_of(*_SCENE, 'displaced_share'), show_default=True, help='Share of cones displaced by 0.2-0.5 m (0 to 1).')
@click.option('--motion-blur', is_flag=True, help='Blur images along the motion.')
@click.option('--lidar-packets', is_flag=True, help='Record the LiDAR as raw packets instead of clouds: VLP-16 (velodyne_msgs/VelodyneScan on /velodyne_packets, the exact packet layout), or Pandar40P with --lidar-model pandar40p.')
@click.option('--lidar-model', type=click.Choice(['vlp16', 'pandar40p'], case_sensitive=False), default='vlp16', show_default=True, help='Simulated LiDAR for --lidar-packets: pandar40p writes Hesai Pandar40P packets (pandar_msgs/PandarScan on /pandar_packets, in the Hesai driver frame) and its angle-correction CSV Pandar40P.csv into --out; without --rig it is mounted with azimuth 0 forward (yaw -90 deg in /tf_static, frame hesai).')
@click.option('--start-time', help='Recording start, ISO 8601 UTC (e.g. 2026-05-14T09:30:00Z; default 2023-11-14T22:13:20Z): the season report\'s time axis.')
@click.option('--no-cameras', is_flag=True, help='SLAM-only recording: odometry, truth and cone labels from projection (no occlusion), one grey placeholder left image per frame; no rendering, right image or LiDAR.')
@click.option('--odom-bias-scale', default=default_of(*_SIM, 'odom_bias_scale'), show_default=True, type=FiniteFloat(0, 100), help='Multiply the odometry\'s speed-scale error and gyro bias (the same seeded draws): 2 doubles them.')
@click.option('--force', is_flag=True, help='Replace an existing bag (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the summary as JSON.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def simulate(track: str, out: Path, seed: int, duration: float | None, laps: int,
             rig_path: Path | None, advertise_rig: Path | None, time_offset_ms: float,
             stack_output: bool, knocked_share: float, displaced_share: float, motion_blur: bool,
             lidar_packets: bool, lidar_model: str, start_time: str | None, no_cameras: bool,
             odom_bias_scale: float, force: bool, json_path: Path | None, quiet: bool) -> None:
    """Record a simulated run: stereo JPEGs, a VLP16 cloud, odometry and exact ground truth.

    \b
    Examples:
      fsai simulate --track small_track --out runs/sim0 --seed 0
      fsai simulate --track random:7 --out runs/r7 --duration 60 --stack-output
      fsai simulate --track skidpad --out runs/skid --advertise-rig stale.yaml --time-offset-ms 30
      fsai simulate --track random:3 --out runs/r3 --duration 60 --no-cameras --odom-bias-scale 2
      fsai simulate --track random:5 --out runs/p40 --lidar-packets --lidar-model pandar40p
    """
    from fsai_tools.datasets.sim.scene import SceneConfig
    from fsai_tools.datasets.sim.simulate import SimError, SimOptions, pandar_rig, summary_lines
    from fsai_tools.datasets.sim.simulate import simulate as run_sim
    from fsai_tools.outputs import check_output
    from fsai_tools.rig import default_rig, load_rig

    from fsai_tools.datasets.dataset import parse_utc_iso
    try:
        start_ns = parse_utc_iso(start_time) if start_time is not None else None
    except ValueError:
        raise UsageError(f'--start-time {start_time!r}: not an ISO 8601 time; e.g. 2026-05-14T09:30:00Z') from None
    inputs = [p for p in (rig_path, advertise_rig) if p is not None]
    check_output(out, force, inputs, 'dir', SimError)
    _check_files(force, inputs, [out], json=json_path)
    lidar_model = lidar_model.lower()
    rig = load_rig(rig_path) if rig_path else default_rig()
    if lidar_model == 'pandar40p':
        rig = pandar_rig(rig, default_mount=rig_path is None)
    opts = SimOptions(track=track, out=out, seed=seed, duration=duration, laps=laps, rig=rig,
                      advertise_rig=load_rig(advertise_rig) if advertise_rig else None,
                      time_offset_ms=time_offset_ms, stack_output=stack_output,
                      motion_blur=motion_blur, force=force, progress=not quiet,
                      lidar_packets=lidar_packets, lidar_model=lidar_model, start_ns=start_ns,
                      scene=SceneConfig(knocked_share=knocked_share,
                                        displaced_share=displaced_share),
                      inputs=tuple(inputs), no_cameras=no_cameras,
                      odom_bias_scale=odom_bias_scale)
    summary = run_sim(opts)
    _echo(summary_lines(summary))
    _write_json(json_path, summary, force, inputs)


@cli.command('fit-curve')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', type=click.Path(path_type=Path), help='Write the curve as JSON (for eval-depth --curve).')
@click.option('--plot', type=click.Path(path_type=Path), help='PNG of the points, the curve and the residuals.')
@click.option('--by-class', is_flag=True, help='Also fit a curve per cone class.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the fit and the held-out table as JSON.')
@click.option('--force', is_flag=True, help='Replace existing --out, --plot or --json files.')
def fit_curve_cmd(dataset: Path, out: Path | None, plot: Path | None, by_class: bool,
                  json_path: Path | None, force: bool) -> None:
    """Fit the monocular depth curve z = a*h^b on upright, fully visible cones.

    h is the box height in pixels and z the optical-axis depth of the cone. The fit is in
    log space with a robust loss; points over 3 robust sigmas off are rejected and counted.
    It is fitted on the even of 6 contiguous time blocks and judged on the odd ones. Large
    orange cones get their own curve when there are enough of them.

    \b
    Example:
      fsai fit-curve data/sim0 --out curve.json --plot curve.png
    """
    from fsai_tools.evals.depth import plot_curve, run_fit_curve
    from fsai_tools.outputs import write_file

    _check_files(force, [dataset], out=out, plot=plot, json=json_path)
    rep = run_fit_curve(dataset, by_class=by_class)
    _echo(rep.lines())
    truth = _reference_truth(dataset)
    if truth is not None:
        from fsai_tools.evals.reference_report import truth_line
        click.echo(truth_line(truth))
    if out is not None:
        write_file(out, rep.curve.save, force, [dataset], '--out')
        click.echo(f'curve written to {out}')
    if plot is not None:
        write_file(plot, lambda tmp: plot_curve(rep, tmp), force, [dataset], '--plot')
    _write_json(json_path, {**rep.to_json(), **({'truth': truth} if truth else {})}, force,
                [dataset])


def _reference_truth(dataset: Path) -> dict | None:
    """The reference a derived dataset's truth is (fsai reference), or None."""
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.reference_report import reference_truth

    return reference_truth(Dataset(dataset).meta)


@cli.command('eval-depth')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create.')
@click.option('--tiers', type=NameList(_tier_names), default=None, help='Comma-separated tiers (default: all but recorded). Names: ' + ', '.join(TIER_NAMES) + '.')
@click.option('--curve', type=click.Path(path_type=Path), help='Curve JSON from fit-curve (default: fit one on a time block the evaluation does not use).')
@click.option('--boxes', default='gt', show_default=True, help='gt, or a detections.parquet (or run folder) from fsai detect.')
@click.option('--keypoints', default='gt', show_default=True, help='gt, or RekTNet weights (fsai train rektnet, MIT\'s checkpoint, or rektnet-sim): keypoints are predicted on every box.')
@click.option('--keypoint-backend', type=click.Choice(['auto', 'torch', 'onnx']), default='auto', show_default=True, help='With --keypoints WEIGHTS: auto is onnxruntime where installed (1.7x faster than torch measured on a 2-core AVX2 CPU, reports/rektnet_backend.md; the same keypoints within 1e-4 of the crop), else torch.')
@click.option('--min-score', type=FiniteFloat(0, 1), default=default_of(*_DEPTH, 'min_score'), show_default=True, help='With --boxes DETECTIONS: drop detections scored below this.')
@click.option('--box-noise-px', type=FiniteFloat(0, 100), default=default_of(*_DEPTH, 'box_noise_px'), show_default=True, help='Gaussian noise on ground-truth box corners, modelling a detector (0 allowed).')
@click.option('--keypoint-noise-px', type=FiniteFloat(0, 100), default=default_of(*_DEPTH, 'keypoint_noise_px'), show_default=True, help='Gaussian noise on ground-truth keypoints.')
@click.option('--seed', type=SEED, default=default_of(*_DEPTH, 'seed'), show_default=True)
@click.option('--max-frames', type=count(1), help='Evaluate only the first N labelled frames (1 or more).')
@click.option('--executor', type=click.Choice(['local', 'ray']), default='local', show_default=True, help='Where frames run: local worker processes, or Ray tasks (one very large dataset on a cluster; pip install \'fsai-tools[ray]\').')
@click.option('--address', help='Ray cluster address for --executor ray (default: start a local Ray).')
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the result (Table 1 rows, checks) as JSON.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def eval_depth(dataset: Path, out: Path, tiers: tuple[str, ...] | None, curve: Path | None,
               boxes: str, keypoints: str, keypoint_backend: str, min_score: float,
               box_noise_px: float,
               keypoint_noise_px: float, seed: int, max_frames: int | None, executor: str,
               address: str | None, force: bool, json_path: Path | None, quiet: bool) -> None:
    """Run every depth tier on every labelled cone and write Table 1.

    \b
    Writes table1.md, table1.tex, table1.csv, table1.json, summary.json, estimates.parquet,
    error_vs_distance.png and error_hist.png into --out.
    \b
    Examples:
      fsai eval-depth data/sim0 --out runs/depth0
      fsai eval-depth data/sim0 --out runs/depth1 --curve curve.json --tiers lidar,mono-bbox
      fsai eval-depth data/sim0 --out runs/det --boxes runs/yolo/detections.parquet
      fsai eval-depth data/sim0 --out runs/learned --boxes runs/det --keypoints weights/rektnet-sim.pt
    """
    from fsai_tools.evals.common import check_run_folder
    from fsai_tools.evals.depth import DepthOptions, eval_depth_lines, run_eval_depth
    from fsai_tools.weights import resolve

    if tiers == ():
        raise UsageError('--tiers: give at least one tier name')
    if address is not None and executor != 'ray':
        raise UsageError('--address is for --executor ray')
    if keypoints != 'gt':
        keypoints = str(resolve(keypoints))
    inputs = [dataset, curve, None if boxes == 'gt' else boxes, None if keypoints == 'gt' else keypoints]
    check_run_folder(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    res = run_eval_depth(DepthOptions(dataset=dataset, out=out, tiers=tiers or DEFAULT_TIERS,
                                      curve=curve, boxes=boxes, keypoints=keypoints,
                                      keypoint_backend=keypoint_backend,
                                      box_noise_px=box_noise_px,
                                      keypoint_noise_px=keypoint_noise_px, seed=seed, force=force,
                                      progress=not quiet, max_frames=max_frames,
                                      min_score=min_score, executor=executor, address=address))
    _echo(eval_depth_lines(res, min_score))
    click.echo(f'run written to {out} ({res["wall_s"]} s)')
    _write_json(json_path, res, force, inputs)


@cli.command('eval-keypoints')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--weights', required=True, type=click.Path(path_type=Path), help='RekTNet weights (fsai train rektnet, or MIT\'s checkpoint), or rektnet-sim for the shipped ones.')
@click.option('--out', type=click.Path(path_type=Path), help='Folder for metrics.json, keypoints.md, errors.parquet, crops.png, error_by_height.png.')
@click.option('--min-height', type=FiniteFloat(0, 10000), default=10.0, show_default=True, help='Evaluate boxes at least this many pixels high (MIT skips crops under 10 px).')
@click.option('--backend', type=click.Choice(['auto', 'torch', 'onnx']), default='auto', show_default=True, help='onnx: onnxruntime on the exported model (cached in the user cache folder, keyed by the weights\' hash); auto: onnx where onnxruntime is installed, else torch.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the metrics as JSON.')
@click.option('--force', is_flag=True, help='Replace an existing --out folder (and --json file).')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def eval_keypoints(dataset: Path, weights: Path, out: Path | None, min_height: float,
                   backend: str, json_path: Path | None, force: bool, quiet: bool) -> None:
    """RekTNet keypoint error on the dataset's labelled cones (their boxes, their projected
    keypoints): per keypoint mean and std in 80x80 input pixels (MIT's unit) and image pixels,
    by distance bin and for good against bad cones.

    \b
    Example:
      fsai eval-keypoints data/sim0 --weights weights/rektnet-sim.pt --out runs/kp
    """
    from fsai_tools.evals.common import check_run_folder
    from fsai_tools.evals.keypoints import (
        keypoints_markdown,
        run_eval_keypoints,
        write_eval_keypoints,
    )
    from fsai_tools.weights import resolve

    weights = resolve(weights)
    inputs = (dataset, weights)
    if out is not None:
        check_run_folder(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    res, rows, extra = run_eval_keypoints(dataset, weights, min_height, progress=not quiet,
                                          backend=backend)
    click.echo(keypoints_markdown(res).rstrip())
    if out is not None:
        write_eval_keypoints(out, force, res, rows, extra, inputs)
        click.echo(f'written to {out}')
    _write_json(json_path, res, force, inputs)


@cli.command('eval-slam')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create.')
@click.option('--variants', type=NameList(_variant_names), default=None, help='Comma-separated: ekf-nn, ekf-nn-maha, ekf-jcbb, mrpt-nn, mrpt-jcbb, recorded (default: all that can run).')
@click.option('--cones', default='gt', show_default=True, help='gt (true labels with the noise below), a depth tier name, or an estimates.parquet from eval-depth.')
@click.option('--cones-tier', type=str, default=default_of(*_SLAM, 'cones_tier'), show_default=True, help='Which tier of an estimates.parquet to use (one the file holds).')
@click.option('--range-noise', type=FiniteFloat(0, 10), default=default_of(*_SLAM, 'range_noise'), show_default=True, help='Range sigma (m) for --cones gt.')
@click.option('--bearing-noise', type=FiniteFloat(0, 90), default=default_of(*_SLAM, 'bearing_noise_deg'), show_default=True, help='Bearing sigma (deg) for --cones gt.')
@click.option('--miss-rate', type=FiniteFloat(0, 1, max_open=True), default=default_of(*_SLAM, 'miss_rate'), show_default=True, help='Share of visible cones not observed (--cones gt), 0 to below 1.')
@click.option('--false-per-frame', type=FiniteFloat(0, 100), default=default_of(*_SLAM, 'false_per_frame'), show_default=True, help='Mean false cones per frame (--cones gt).')
@click.option('--max-range', type=FiniteFloat(0, 200, min_open=True), default=default_of(*_SLAM, 'max_range'), show_default=True, help='Observations beyond this range are dropped (m).')
@click.option('--latency-ms', type=FiniteFloat(0, 2000), default=default_of(*_SLAM, 'latency_ms'), show_default=True, help='Measurement-update latency L.')
@click.option('--schedule', type=click.Choice(['serial', 'parallel']), default=default_of(*_SLAM, 'schedule'), show_default=True, help='How motion and measurement updates share time (see docs/slam.md).')
@click.option('--seed', type=SEED, default=default_of(*_SLAM, 'seed'), show_default=True)
@click.option('--mrpt-timeout', type=FiniteFloat(0, 86400, min_open=True), default=default_of(*_SLAM, 'mrpt_timeout_s'), show_default=True, help='Seconds before kf-slam is stopped (its JCBB is slow).')
@click.option('--noise', default='auto', show_default=True, help='Noise model of every variant: auto (fitted on the true poses of the first 20 % of the run, which is then not scored) or a noise.yaml (every run folder holds the one it used).')
@click.option('--noise-from', type=click.Path(path_type=Path, exists=True, file_okay=False), help='With --noise auto: fit on this dataset\'s whole run instead (all of this run is scored).')
@click.option('--no-bias-states', is_flag=True, help='The 3-state EKF (no odometry-scale and gyro-bias states), for comparison.')
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the result (one row per variant) as JSON.')
def eval_slam(dataset: Path, out: Path, variants: tuple[str, ...] | None, cones: str,
              cones_tier: str, range_noise: float, bearing_noise: float, miss_rate: float,
              false_per_frame: float, max_range: float, latency_ms: float, schedule: str,
              seed: int, mrpt_timeout: float, noise: str, noise_from: Path | None,
              no_bias_states: bool, force: bool, json_path: Path | None) -> None:
    """Run every SLAM variant on the same observations and score it against the truth.

    \b
    Writes slam.json, slam.md, truth.tum and <variant>.tum (evo reads them), the estimated
    maps as EUFS CSV, trajectories.png, error_over_time.png and map_error_vs_cones.png.
    \b
    Examples:
      fsai eval-slam data/sim0 --out runs/slam0
      fsai eval-slam data/sim0 --out runs/slam1 --range-noise 0.3 --bearing-noise 2
      fsai eval-slam data/sim0 --out runs/slam2 --cones 3-tier --latency-ms 60 --schedule serial
      fsai eval-slam data/sim1 --out runs/slam3 --noise runs/slam0/noise.yaml
      fsai eval-slam data/sim1 --out runs/slam4 --noise-from data/sim0 --no-bias-states
    """
    from fsai_tools.evals.common import check_run_folder
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam
    from fsai_tools.report import slam_markdown

    if variants == ():
        raise UsageError('--variants: give at least one variant name')
    if noise_from is not None and noise != 'auto':
        raise UsageError('--noise-from fits a noise model: use it with --noise auto, not '
                         f'with --noise {noise}')
    inputs = [dataset, cones if Path(cones).exists() else None,  # gt or a tier: no file
              noise if noise != 'auto' else None, noise_from]
    check_run_folder(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    res = run_eval_slam(SlamOptions(dataset=dataset, out=out, variants=variants, cones=cones,
                                    cones_tier=cones_tier, range_noise=range_noise,
                                    bearing_noise_deg=bearing_noise, miss_rate=miss_rate,
                                    false_per_frame=false_per_frame, max_range=max_range,
                                    latency_ms=latency_ms, schedule=schedule, seed=seed,
                                    force=force, mrpt_timeout_s=mrpt_timeout, noise=noise,
                                    noise_from=noise_from, bias_states=not no_bias_states))
    click.echo(slam_markdown(res).rstrip())
    click.echo(f'run written to {out}')
    _write_json(json_path, res, force, inputs)


_REF = 'fsai_tools.evals.reference', 'ReferenceOptions'


@cli.command('reference')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Derived dataset to create (the parent is never changed; its images and clouds are hardlinked).')
@click.option('--noise', default='auto', show_default=True, help='Odometry noise model: auto (the model\'s defaults, the LiDAR sighting noise fitted on the solve\'s residuals) or a noise.yaml as eval-slam writes (its measurement section is then the sighting noise).')
@click.option('--min-sightings', type=count(1, 100000), default=default_of(*_REF, 'min_sightings'), show_default=True, help='Cones seen in fewer sweeps are dropped from the map.')
@click.option('--detector', default=default_of(*_REF, 'detector'), show_default=True, help='YOLOv5 weights (a file or a shipped name) for the colour vote and the label boxes, or none (colour unknown, every box the projected cone model).')
@click.option('--detector-every', type=count(1, 100000), default=default_of(*_REF, 'detector_every'), show_default=True, help='Run the detector on every n-th camera frame only (its votes colour the map; those frames\' labels take its matching boxes, the others the projected cone model).')
@click.option('--backend', type=click.Choice(['auto', 'torch', 'onnx']), default='auto', show_default=True, help='Runtime of the detector: auto is onnxruntime where installed (15 s of CPU where torch took 27 s, 60 frames at the default detector\'s 1280 px, docs/reference.md), else torch.')
@click.option('--detections', type=click.Path(path_type=Path), help='Reuse a fsai detect run folder (detect.json, detections.parquet, labels/) of this dataset made with the default detector instead of running it: its frames vote and give boxes (boxes kept from score 0.25, NMS 0.45 applied again); anything else is refused.')
@click.option('--max-label-range', type=FiniteFloat(0, 200, min_open=True), default=default_of(*_REF, 'max_label_range'), show_default=True, help='Map cones farther from the left camera get no label (m).')
@click.option('--max-rounds', type=count(1, 100), default=default_of(*_REF, 'max_rounds'), show_default=True, help='Solve and re-associate at most this often (it stops when the association no longer changes).')
@click.option('--no-gnss', is_flag=True, help='Leave a recorded GNSS fix out of the graph.')
@click.option('--force', is_flag=True, help='Replace an existing derived dataset (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write reference.json here too.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def reference(dataset: Path, out: Path, noise: str, min_sightings: int, detector: str,
              detector_every: int, backend: str, detections: Path | None, max_label_range: float,
              max_rounds: int, no_gnss: bool, force: bool, json_path: Path | None,
              quiet: bool) -> None:
    """Truth from the car's own sensors: LiDAR cones and odometry of the whole recording in one
    GTSAM factor graph, written as a derived dataset that every evaluation command reads.

    \b
    Writes DATASET_REF with map.csv (sigma as variances), reference_map.parquet, the reference
    trajectory as the true pose (frames.parquet, odometry.parquet truth rows, with sigmas),
    labels.parquet (source reference, pos_sigma, box_source), reference.md/.json/.png.
    \b
    Examples:
      fsai reference data/day1 --out data/day1-ref
      fsai reference data/day1 --out data/day1-ref --noise runs/slam0/noise.yaml --force
      fsai reference data/sim0 --out data/sim0-ref --detector none --min-sightings 5
      fsai detect data/day1 --out runs/det && fsai reference data/day1 --out data/day1-ref --detections runs/det
    """
    from fsai_tools.evals.reference import ReferenceOptions, run_reference
    from fsai_tools.evals.reference_report import markdown

    inputs = [dataset, noise if noise != 'auto' else None, detections]
    _check_files(force, inputs, [out], json=json_path)
    res = run_reference(ReferenceOptions(dataset=dataset, out=out, noise=noise,
                                         min_sightings=min_sightings, detector=detector,
                                         detector_every=detector_every, backend=backend,
                                         detections=detections,
                                         max_label_range=max_label_range, max_rounds=max_rounds,
                                         gnss=not no_gnss, force=force, progress=not quiet),
                        log=click.echo)
    click.echo(markdown(res).split('![map')[0].rstrip())
    click.echo(f'derived dataset written to {out}')
    _write_json(json_path, res, force, inputs)

_LIMITS = 'fsai_tools.pipelines.planning.path', 'SpeedLimits'
_CTL = 'fsai_tools.evals.control', 'ControlOptions'
_SENSOR = 'fsai_tools.pipelines.planning.local', 'SensorModel'
_STANLEY = 'fsai_tools.pipelines.control.stanley', 'StanleyGains'
_PP = 'fsai_tools.pipelines.control.pure_pursuit', 'PurePursuitGains'
_VEHICLE = 'fsai_tools.pipelines.control.vehicle', 'VehicleParams'  # steer rate in rad/s, delay in s
_PLAN_METHODS = ['delaunay', 'pairs', 'min-curvature']
_CONTROL_TIERS = ['gt', 'lidar', 'mono-bbox', 'stereo', '3-tier']  # planning.local.TIER_NOISE


def _controller_names() -> list[str]:
    from fsai_tools.pipelines.control import CONTROLLERS
    return list(CONTROLLERS)


def _map_inputs(*specs: str | None) -> list[Path]:
    """The MAP-like arguments that are files or folders (bundled names and random:SEED are not)."""
    return [Path(s) for s in specs if s and Path(s).exists()]


@cli.command('plan')
@click.argument('map_spec', metavar='MAP')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create (path.csv, plan.json, plan.png).')
@click.option('--method', type=click.Choice(_PLAN_METHODS), default='delaunay', show_default=True, help='Delaunay midpoints (the paper), cone-pair midpoints (the older baseline), or the minimum-curvature line inside the track.')
@click.option('--a-lat', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_lat'), show_default=True, help='Lateral acceleration limit of the speed profile (m/s^2), above 0 to 50.')
@click.option('--a-acc', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_acc'), show_default=True, help='Acceleration limit (m/s^2), above 0 to 50.')
@click.option('--a-brake', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_brake'), show_default=True, help='Braking limit (m/s^2), above 0 to 50.')
@click.option('--v-max', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_LIMITS, 'v_max'), show_default=True, help='Top speed (m/s), above 0 to 100.')
@click.option('--truth', 'truth_spec', help='Score the path against this map\'s boundaries (e.g. the dataset when MAP is a SLAM map); default MAP itself.')
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the summary (plan.json\'s content) as JSON.')
def plan_cmd(map_spec: str, out: Path, method: str, a_lat: float, a_acc: float, a_brake: float,
             v_max: float, truth_spec: str | None, force: bool, json_path: Path | None) -> None:
    """Plan a path on a cone map and write it with its speed profile.

    MAP is a dataset folder (its true map), an EUFS/FSDS track CSV, a SLAM run's map CSV
    (eval-slam's VARIANT_map.csv), a bundled track name or random:SEED. Blue cones are the
    left boundary, yellow the right; cones without a colour are given their side's colour.

    \b
    Writes path.csv (s_m, x_m, y_m, heading_rad, curvature_radpm, speed_mps), plan.json
    (n_midpoints, length, max curvature, lap time, deviation from the centre line) and
    plan.png (cones, triangulation, path coloured by speed).

    \b
    Examples:
      fsai plan data/sim0 --out runs/plan0
      fsai plan small_track --out runs/plan1 --method min-curvature
      fsai plan runs/slam0/ekf-jcbb_map.csv --out runs/plan2 --method pairs --json plan2.json
    """
    from fsai_tools.evals.plan import (
        check_plan_out,
        load_cone_map,
        plan_lines,
        run_plan,
        write_plan,
    )
    from fsai_tools.pipelines.planning.planner import PlanParams

    inputs = _map_inputs(map_spec, truth_spec)
    check_plan_out(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    limits = _speed_limits(a_lat, a_acc, a_brake, v_max)
    truth = load_cone_map(truth_spec) if truth_spec else None
    cmap = load_cone_map(map_spec, start=truth.start if truth else None)
    res = run_plan(cmap, PlanParams(method=method, limits=limits), truth)
    write_plan(res, out, force, inputs)
    click.echo('\n'.join(plan_lines(res)))
    click.echo(f'written to {out}')
    _write_json(json_path, res.summary, force, inputs)


@cli.command('eval-control')
@click.argument('map_spec', metavar='MAP')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create.')
@click.option('--controllers', type=NameList(_controller_names), default='stanley,pure-pursuit', show_default=True, help='Comma-separated: stanley, pure-pursuit.')
@click.option('--event', type=click.Choice(['trackdrive', 'autocross', 'skidpad', 'acceleration']), default=None, help='Default: skidpad or acceleration for those maps, else trackdrive.')
@click.option('--laps', type=count(1, 1000), default=None, help='Laps, 1 to 1000 (default: trackdrive 10, others 1).')
@click.option('--plan-from', 'plan_from', default=default_of(*_CTL, 'plan_from'), show_default=True, help='truth, or a map CSV (e.g. runs/slam0/ekf-jcbb_map.csv) to plan on; cones hit and off-course are always judged on MAP.')
@click.option('--method', type=click.Choice(_PLAN_METHODS), default=default_of(*_CTL, 'method'), show_default=True, help='Planner of the global path (laps 2 to N of trackdrive).')
@click.option('--local', is_flag=True, help='Plan every lap online from the cones in view (trackdrive plans lap 1 so anyway; autocross and acceleration always do).')
@click.option('--tier', type=click.Choice(_CONTROL_TIERS), default='3-tier', show_default=True, help='Depth tier whose range and bearing noise the cones in view get.')
@click.option('--sensor-range', type=FiniteFloat(0, 500, min_open=True), default=default_of(*_SENSOR, 'max_range'), show_default=True, help='Cones seen up to this range (m), above 0 to 500.')
@click.option('--fov', type=FiniteFloat(0, 360, min_open=True), default=default_of(*_SENSOR, 'fov_deg'), show_default=True, help='Field of view (deg) centred on the heading, above 0 to 360.')
@click.option('--remove-cones', type=FiniteFloat(0, 1, max_open=True), default=default_of(*_CTL, 'remove_share'), show_default=True, help='Share of cones the car never sees (seeded), 0 to below 1.')
@click.option('--wrong-colours', type=FiniteFloat(0, 1, max_open=True), default=default_of(*_CTL, 'wrong_colour_share'), show_default=True, help='Share of blue/yellow cones seen with the other colour (seeded), 0 to below 1.')
@click.option('--model', type=click.Choice(['kinematic', 'dynamic']), default=default_of(*_VEHICLE, 'model'), show_default=True, help='Vehicle model: the simulator\'s kinematic bicycle, or a dynamic bicycle with linear tyres.')
@click.option('--steer-rate', type=FiniteFloat(0, 3600, min_open=True), default=60.0, show_default=True, help='Steering-rate limit (deg/s), above 0 to 3600.')
@click.option('--delay-ms', type=FiniteFloat(0, 2000), default=50.0, show_default=True, help='Actuator delay (ms), 0 to 2000.')
@click.option('--a-lat', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_lat'), show_default=True, help='Speed profile: lateral acceleration (m/s^2).')
@click.option('--a-acc', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_acc'), show_default=True, help='Speed profile: acceleration (m/s^2).')
@click.option('--a-brake', type=FiniteFloat(0, 50, min_open=True), default=default_of(*_LIMITS, 'a_brake'), show_default=True, help='Speed profile: braking (m/s^2).')
@click.option('--v-max', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_LIMITS, 'v_max'), show_default=True, help='Speed profile: top speed (m/s).')
@click.option('--stanley-k', type=FiniteFloat(0, 100), default=default_of(*_STANLEY, 'k'), show_default=True, help='Stanley cross-track gain, 0 to 100 (the default is the tuned value).')
@click.option('--stanley-soft', type=FiniteFloat(0, 100), default=default_of(*_STANLEY, 'k_soft'), show_default=True, help='Stanley softening speed k_s (m/s), 0 to 100.')
@click.option('--pp-k', type=FiniteFloat(0, 10), default=default_of(*_PP, 'k'), show_default=True, help='Pure Pursuit look-ahead per speed (s), 0 to 10.')
@click.option('--pp-lfc', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_PP, 'l_fc'), show_default=True, help='Pure Pursuit minimum look-ahead (m), above 0 to 100.')
@click.option('--cone-penalty', type=FiniteFloat(0, 3600), default=default_of(*_CTL, 'cone_penalty_s'), show_default=True, help='Seconds per cone hit.')
@click.option('--off-course-penalty', type=FiniteFloat(0, 3600), default=default_of(*_CTL, 'off_course_penalty_s'), show_default=True, help='Seconds per off-course.')
@click.option('--seed', type=SEED, default=default_of(*_CTL, 'seed'), show_default=True, help='Seed of the observation noise and the removed/recoloured cones.')
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the result (rows and settings) as JSON.')
def eval_control(map_spec: str, out: Path, controllers: tuple[str, ...], event: str | None,
                 laps: int | None, plan_from: str, method: str, local: bool, tier: str,
                 sensor_range: float, fov: float, remove_cones: float, wrong_colours: float,
                 model: str, steer_rate: float, delay_ms: float, a_lat: float, a_acc: float,
                 a_brake: float, v_max: float, stanley_k: float, stanley_soft: float,
                 pp_k: float, pp_lfc: float, cone_penalty: float, off_course_penalty: float,
                 seed: int, force: bool, json_path: Path | None) -> None:
    """Drive an event closed-loop with each controller and score it on the true cones.

    MAP is the truth (a dataset, a track CSV, a bundled track or random:SEED). The path is
    planned on --plan-from; trackdrive plans lap 1 online from the cones in view, then
    drives laps 2 to N on that path. Skidpad runs the trigger state machine (two laps
    right, two left; the second on each circle is timed); acceleration plans online only.

    \b
    Writes control.json ({"rows": [...]}, one per controller), control.md, settings.json,
    driven.csv, driven.png (driven line coloured by cross-track error) and cte.png.

    \b
    Examples:
      fsai eval-control small_track --out runs/ctl0 --laps 3
      fsai eval-control data/sim0 --out runs/ctl1 --plan-from runs/slam0/ekf-jcbb_map.csv
      fsai eval-control skidpad --out runs/ctl2 --json ctl2.json
      fsai eval-control random:4 --out runs/ctl3 --event autocross --remove-cones 0.1 --wrong-colours 0.05
    """
    import dataclasses
    import math

    from fsai_tools.evals.control import (
        ControlOptions,
        check_control_out,
        control_markdown,
        control_result,
        run_eval_control,
        write_control,
    )
    from fsai_tools.pipelines.control.closed_loop import ControlParams
    from fsai_tools.pipelines.planning.local import SensorModel

    if not controllers:
        raise UsageError(f'--controllers: give at least one of {", ".join(_controller_names())}')
    inputs = _map_inputs(map_spec, None if plan_from == 'truth' else plan_from)
    check_control_out(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    base = ControlParams()
    prm = dataclasses.replace(
        base, limits=_speed_limits(a_lat, a_acc, a_brake, v_max),
        vehicle=dataclasses.replace(base.vehicle, model=model, steer_rate=math.radians(steer_rate),
                                    delay=delay_ms / 1000),
        stanley=dataclasses.replace(base.stanley, k=stanley_k, k_soft=stanley_soft),
        pure_pursuit=dataclasses.replace(base.pure_pursuit, k=pp_k, l_fc=pp_lfc))
    opts = ControlOptions(controllers=controllers, event=event, laps=laps, plan_from=plan_from,
                          method=method, local=local,
                          sensor=SensorModel.for_tier(tier, max_range=sensor_range, fov_deg=fov),
                          remove_share=remove_cones, wrong_colour_share=wrong_colours,
                          cone_penalty_s=cone_penalty, off_course_penalty_s=off_course_penalty,
                          seed=seed, params=prm)
    res = run_eval_control(map_spec, opts)
    write_control(res, out, force, inputs)
    click.echo(control_markdown(res).rstrip())
    click.echo(f'run written to {out}')
    _write_json(json_path, control_result(res), force, inputs)


def _speed_limits(a_lat: float, a_acc: float, a_brake: float, v_max: float) -> object:
    from fsai_tools.pipelines.planning.path import SpeedLimits

    for name, v in (('--a-lat', a_lat), ('--a-acc', a_acc), ('--a-brake', a_brake),
                    ('--v-max', v_max)):
        if not v > 0:
            raise UsageError(f'{name} {v}: must be more than 0')
    return SpeedLimits(a_lat=a_lat, a_acc=a_acc, a_brake=a_brake, v_max=v_max)


@cli.group()
def train() -> None:
    """Train the cone detector (yolo) or the keypoint network (rektnet)."""


@train.command('yolo')
@click.argument('datasets', nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder (checkpoints, results.csv, curves.png, split.json).')
@click.option('--model', 'size', type=click.Choice(['n', 's']), default=default_of(*_YOLO, 'size'), show_default=True)
@click.option('--epochs', type=count(1, 10000), default=default_of(*_YOLO, 'epochs'), show_default=True)
@click.option('--imgsz', type=count(32, 4096), default=default_of(*_YOLO, 'imgsz'), show_default=True, help='Training size, long side (a multiple of 32).')
@click.option('--batch', type=count(1, 1024), default=default_of(*_YOLO, 'batch'), show_default=True)
@click.option('--lr0', type=FiniteFloat(0, 1), default=default_of(*_YOLO, 'lr0'), show_default=True, help='Initial learning rate (0 loads and evaluates the weights without changing them).')
@click.option('--optimizer', type=click.Choice(['sgd', 'adam']), default=default_of(*_YOLO, 'optimizer'), show_default=True)
@click.option('--schedule', type=click.Choice(['cosine', 'linear']), default=default_of(*_YOLO, 'schedule'), show_default=True)
@click.option('--weights', type=click.Path(path_type=Path), help='Start from these weights (toolkit or original YOLOv5 .pt, or a shipped name: yolov5n-fs, yolov5n-sim).')
@click.option('--device', type=click.Choice(['cpu', 'cuda']), default=default_of(*_YOLO, 'device'), show_default=True)
@click.option('--resume', is_flag=True, help='Continue from RUN/last.pt.')
@click.option('--no-augment', is_flag=True, help='Train without augmentation.')
@click.option('--crop', type=count(0, 4096), default=default_of(*_YOLO, 'crop'), show_default=True, help='Train on CROP x CROP windows cut at inference scale (long side IMGSZ) instead of whole letterboxed frames: small cones keep their size at a fraction of the cost (e.g. --imgsz 1280 --crop 640).')
@click.option('--val-max', type=count(0), default=default_of(*_YOLO, 'val_max'), show_default=True, help='Validate on at most this many held-out frames, evenly spaced (of each --val dataset when given; 0: all).')
@click.option('--precision', type=click.Choice(['auto', 'fp32', 'bf16']), default=default_of(*_YOLO, 'precision'), show_default=True, help=_PRECISION_HELP)
@click.option('--balance', is_flag=True, help='Sample frames (and crop centres) by inverse class frequency, so rare classes (large orange) are seen often enough.')
@click.option('--val', 'val_sets', multiple=True, type=click.Path(path_type=Path), help='Validate on this dataset, whole (repeatable); the DATASETS are then trained on whole, so no recording or video is split.')
@click.option('--sample-weights', help='One weight per DATASET, comma-separated (e.g. 3,1,1): each dataset\'s share of the frames drawn per epoch.')
@click.option('--epoch-frames', type=count(0), default=default_of(*_YOLO, 'epoch_frames'), show_default=True, help='Frames drawn per epoch (0: as many as there are to train on).')
@click.option('--keep-scale', is_flag=True, help='Frames smaller than IMGSZ keep their own scale (a 640x640 frame stays 640x640 while HD720 goes to 1280x736), in training and, stored with the weights, at inference.')
@click.option('--seed', type=SEED, default=default_of(*_YOLO, 'seed'), show_default=True)
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the training log as JSON.')
def train_yolo(datasets: tuple[Path, ...], out: Path, size: str, epochs: int, imgsz: int, batch: int,
               lr0: float, optimizer: str, schedule: str, weights: Path | None, device: str,
               resume: bool, no_augment: bool, crop: int, val_max: int, precision: str,
               balance: bool, val_sets: tuple[Path, ...], sample_weights: str | None,
               epoch_frames: int, keep_scale: bool, seed: int, force: bool,
               json_path: Path | None) -> None:
    """Train YOLOv5 on the boxes of one or more datasets (held out: the last of 6 time blocks
    of each, or the --val datasets).

    --weights may be any YOLOv5 n/s checkpoint, of any class count (an original 80-class
    yolov5n.pt, a team's 2- or 4-class model): every matching tensor is loaded and the Detect
    head is rebuilt for the toolkit's classes (one line says what was loaded and reset).

    \b
    Examples:
      fsai train yolo data/sim0 --out runs/yolo --model n --epochs 100 --imgsz 640
      fsai train yolo data/day1 data/day2 --out runs/yolo --imgsz 1280 --crop 640 --precision auto
      fsai train yolo data/real-a data/sim0 --val data/real-b --sample-weights 3,1 \\
          --imgsz 1280 --crop 640 --keep-scale --weights yolov5n-sim --out runs/fs
    """
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.outputs import check_output
    from fsai_tools.pipelines.detection.checkpoint import CheckpointError
    from fsai_tools.pipelines.detection.train import TrainConfig, summary_lines
    from fsai_tools.pipelines.detection.train import train as run_train
    from fsai_tools.weights import resolve

    if imgsz % 32 or crop % 64:
        raise UsageError(f'--imgsz {imgsz} / --crop {crop}: must be multiples of 32 / 64')
    if resume and not (out / 'last.pt').is_file():
        raise UsageError(f'--resume: {out / "last.pt"} does not exist; train without --resume')
    try:
        mix = tuple(float(w) for w in sample_weights.split(',')) if sample_weights else ()
    except ValueError:
        raise UsageError(f'--sample-weights {sample_weights}: give numbers, e.g. 3,1,1') from None
    if mix and (len(mix) != len(datasets) or not all(math.isfinite(w) and w >= 0 for w in mix)
                or sum(mix) <= 0):
        raise UsageError(f'--sample-weights {sample_weights}: give one finite weight >= 0 per '
                         f'DATASET ({len(datasets)}), not all 0')
    weights = resolve(weights) if weights is not None else None
    inputs = [*datasets, *val_sets, weights]
    if out.exists() and not (force or resume):
        raise CheckpointError(f'{out}: exists already; pass --force to replace it, or --resume '
                              'to continue it')
    check_output(out, True, inputs, 'dir', CheckpointError)
    _check_files(force, inputs, [out], json=json_path)
    cfg = TrainConfig(size=size, epochs=epochs, imgsz=imgsz, batch=batch, lr0=lr0,
                      optimizer=optimizer, schedule=schedule, device=device, seed=seed,
                      augment=not no_augment, crop=crop, val_max=val_max, precision=precision,
                      balance=balance, keep_scale=keep_scale, sample_weights=mix,
                      epoch_frames=epoch_frames,
                      val_parts=tuple(range(len(datasets), len(datasets) + len(val_sets))))
    res = run_train(DatasetSet(list(datasets) + list(val_sets)), out, cfg, weights, resume,
                    force=force, inputs=tuple(p for p in inputs if p is not None),
                    say=click.echo)
    _echo(summary_lines(res, out))
    _write_json(json_path, res, force, inputs)


@train.command('rektnet')
@click.argument('datasets', nargs=-1, type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder (best.pt, last.pt, results.csv, curves.png).')
@click.option('--mit-csv', type=click.Path(path_type=Path), help="Also train on MIT's rektnet_label.csv (crop images and \"[x, y]\" columns by name).")
@click.option('--mit-images', type=click.Path(path_type=Path), help='Folder of the CSV\'s crop images (default: beside the CSV).')
@click.option('--epochs', type=count(1, 10000), default=default_of(*_KP, 'epochs'), show_default=True)
@click.option('--crops-per-epoch', type=count(0), default=default_of(*_KP, 'crops_per_epoch'), show_default=True, help='A fresh random draw of this many crops per epoch (0: all).')
@click.option('--batch', type=count(1, 4096), default=default_of(*_KP, 'batch'), show_default=True)
@click.option('--lr', type=FiniteFloat(0, 1, min_open=True), default=default_of(*_KP, 'lr'), show_default=True, help='Adam learning rate (cosine schedule).')
@click.option('--jitter', type=FiniteFloat(0, 0.5), default=default_of(*_KP, 'jitter'), show_default=True, help='Crop edges moved by up to this share of the crop.')
@click.option('--geo-vert', type=FiniteFloat(0, 100), default=default_of(*_KP, 'gamma_vert'), show_default=True, help='Weight of the vertical collinearity term.')
@click.option('--geo-horz', type=FiniteFloat(0, 100), default=default_of(*_KP, 'gamma_horz'), show_default=True, help='Weight of the horizontal parallelism term.')
@click.option('--precision', type=click.Choice(['auto', 'fp32', 'bf16']), default=default_of(*_KP, 'precision'), show_default=True, help=_PRECISION_HELP)
@click.option('--weights', type=click.Path(path_type=Path), help='Start from these RekTNet weights (toolkit or MIT checkpoint, or rektnet-sim).')
@click.option('--no-augment', is_flag=True)
@click.option('--seed', type=SEED, default=default_of(*_KP, 'seed'), show_default=True)
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the training result as JSON.')
def train_rektnet(datasets: tuple[Path, ...], out: Path, mit_csv: Path | None,
                  mit_images: Path | None, epochs: int, crops_per_epoch: int, batch: int,
                  lr: float, jitter: float, geo_vert: float, geo_horz: float, precision: str,
                  weights: Path | None, no_augment: bool, seed: int, force: bool,
                  json_path: Path | None) -> None:
    """Train RekTNet (7 cone keypoints) on crops cut from datasets' labels, with crop jitter.

    Crops are the label box widened by 10 % on each side, resized to 80x80; the held-out
    crops are the last of 6 time blocks of each dataset (or 15 % of an MIT CSV's rows).

    \b
    Examples:
      fsai train rektnet data/sim0 data/sim1 --out runs/rektnet --epochs 10
      fsai train rektnet --mit-csv rektnet_label.csv --out runs/mit
    """
    from fsai_tools.outputs import check_output
    from fsai_tools.pipelines.keypoints.checkpoint import KeypointError
    from fsai_tools.pipelines.keypoints.data import training_crops
    from fsai_tools.pipelines.keypoints.train import KeypointTrainConfig, summary_lines
    from fsai_tools.pipelines.keypoints.train import train_rektnet as run
    from fsai_tools.weights import resolve

    if not datasets and mit_csv is None:
        raise UsageError('give one or more datasets, or --mit-csv')
    weights = resolve(weights) if weights is not None else None
    inputs = [*datasets, mit_csv, mit_images, weights]
    check_output(out, force, inputs, 'dir', KeypointError)
    _check_files(force, inputs, [out], json=json_path)
    train_c, val_c, source = training_crops(list(datasets), mit_csv, mit_images)
    cfg = KeypointTrainConfig(epochs=epochs, batch=batch, lr=lr, crops_per_epoch=crops_per_epoch,
                              jitter=jitter, augment=not no_augment, gamma_vert=geo_vert,
                              gamma_horz=geo_horz, precision=precision, seed=seed)
    click.echo(f'{len(train_c)} training crops, {len(val_c)} held out')
    res = run(train_c, val_c, out, cfg, weights, source=source, force=force,
              inputs=tuple(p for p in inputs if p is not None), say=click.echo)
    _echo(summary_lines(res, out, epochs))
    _write_json(json_path, res, force, inputs)


@cli.command()
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--weights', default=DEFAULT_DETECTOR, show_default=True, type=click.Path(path_type=Path), help='YOLOv5 weights (toolkit or original .pt), or a shipped name: yolov5n-fs (real and simulated frames), yolov5n-sim (simulated only).')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder: detections.parquet, labels/<frame>.txt and detect.json.')
@click.option('--imgsz', type=count(32, 4096), help='Inference size, long side (default: what the weights were trained at, else 640).')
@click.option('--conf', type=FiniteFloat(0, 1), default=0.001, show_default=True, help='Score threshold (0.001 for mAP, 0.25 for use).')
@click.option('--iou', type=FiniteFloat(0, 1), default=0.6, show_default=True, help='NMS IoU threshold.')
@click.option('--max-det', type=count(1, 30000), default=300, show_default=True, help='Detections kept per frame after NMS.')
@click.option('--backend', type=click.Choice(['torch', 'onnx']), default='torch', show_default=True, help='onnx: onnxruntime on the exported model (cached in the user cache folder, keyed by the weights\' hash).')
@click.option('--force', is_flag=True, help='Replace an existing run folder (and --json file).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the counts as JSON.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def detect(dataset: Path, weights: Path, out: Path, imgsz: int | None, conf: float, iou: float,
           max_det: int, backend: str, force: bool, json_path: Path | None, quiet: bool) -> None:
    """Detect cones in every frame: detections.parquet (for eval-depth --boxes) and YOLO files.

    Each frame is letterboxed to a rectangle (HD720 at 1280 gives 1280x736); NMS is class-aware
    after a score pre-filter and a cap of 30 000 candidates, keeping --max-det a frame.

    \b
    Example:
      fsai detect data/sim0 --weights runs/yolo/best.pt --out runs/det
      fsai detect data/day1 --out runs/det --conf 0.25 --backend onnx   # yolov5n-fs
    """
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.common import check_run_folder, write_atomic
    from fsai_tools.pipelines.detection.infer import Detector, InferConfig, detect_dataset
    from fsai_tools.weights import resolve

    weights = resolve(weights)
    inputs = [dataset, weights]
    check_run_folder(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    ds = Dataset(dataset)
    det = Detector(weights, InferConfig(imgsz, conf, iou, max_det), backend)
    box = {}

    def build(tmp: Path) -> None:
        box['det'] = detect_dataset(ds, det, tmp, progress=not quiet)

    write_atomic(out, force, build, inputs)
    click.echo(f'{len(box["det"])} detections in {len(ds.frames)} frames written to {out}')
    _write_json(json_path, {'out': str(out), 'detections': len(box['det']),
                            'frames': len(ds.frames)}, force, inputs)


@cli.command('eval-detect')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--pred', type=click.Path(path_type=Path), help='Folder of YOLO prediction files (<frame>.txt: class cx cy w h conf, normalized; fsai export yolo class ids).')
@click.option('--weights', type=click.Path(path_type=Path), help='YOLOv5 weights to run (once, scored in the same pass), or a shipped name (yolov5n-fs, yolov5n-sim); without --pred, yolov5n-fs.')
@click.option('--imgsz', type=count(32, 4096), help='Inference size with --weights (default: what they were trained at, else 640).')
@click.option('--conf', type=FiniteFloat(0, 1), default=0.001, show_default=True, help='Score threshold with --weights (0.001, as COCO scoring wants).')
@click.option('--iou', type=FiniteFloat(0, 1), default=0.6, show_default=True, help='NMS IoU threshold with --weights.')
@click.option('--max-det', type=count(1, 30000), default=300, show_default=True, help='Detections kept per frame with --weights.')
@click.option('--backend', type=click.Choice(['torch', 'onnx']), default='torch', show_default=True, help='Runtime with --weights.')
@click.option('--out', type=click.Path(path_type=Path), help='Folder for metrics.json and pr_curve.png.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the metrics as JSON.')
@click.option('--force', is_flag=True, help='Replace an existing --out folder or --json file.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def eval_detect(dataset: Path, pred: Path | None, weights: Path | None, imgsz: int | None,
                conf: float, iou: float, max_det: int, backend: str, out: Path | None,
                json_path: Path | None, force: bool, quiet: bool) -> None:
    """Detection mAP@0.5 and mAP@0.5:0.95 by COCO's definition (as pycocotools) and by
    YOLOv5's, per class, per distance bin and for good against bad cones.

    \b
    Example:
      fsai eval-detect data/sim0 --pred yolo_run/labels --out runs/det
      fsai eval-detect data/real --weights runs/fs/best.pt --out runs/deteval
      fsai eval-detect data/day1 --out runs/deteval            # the shipped yolov5n-fs
    """
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.common import check_run_folder
    from fsai_tools.evals.detect import (
        detections_of,
        read_yolo_predictions,
        run_eval_detect,
        summary_lines,
        write_report,
    )
    from fsai_tools.weights import resolve

    if weights is not None and pred is not None:
        raise UsageError('give one of --weights W (YOLOv5, e.g. yolov5n-fs) or --pred DIR (YOLO '
                         'prediction files), not both')
    if pred is None and weights is None:
        weights = Path(DEFAULT_DETECTOR)
    weights = resolve(weights) if weights is not None else None
    inputs = [dataset, pred, weights]
    if out is not None:
        check_run_folder(out, force, inputs)
    _check_files(force, inputs, [out], json=json_path)
    ds = Dataset(dataset)
    if weights is not None:
        from fsai_tools.pipelines.detection.infer import Detector, InferConfig

        detector = Detector(weights, InferConfig(imgsz, conf, iou, max_det), backend)
        click.echo(f'weights: {weights.stem} ({weights})')
        det = detections_of(ds, detector, progress=not quiet)
    else:
        det = read_yolo_predictions(pred, ds)
    res = run_eval_detect(dataset, det)
    if weights is not None:
        res['weights'] = str(weights)
    _echo(summary_lines(res))
    if out is not None:
        write_report(out, res, force, inputs)
        click.echo(f'report written to {out}')
    _write_json(json_path, {k: v for k, v in res.items() if k != 'pr_curve'}, force, inputs)


@cli.command('calib-check')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--rig', 'rig_path', type=click.Path(path_type=Path), help='Rig to check (default: the dataset\'s rig.yaml).')
@click.option('--curve', type=click.Path(path_type=Path), help='Stored curve.json to check for drift.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the report as JSON.')
@click.option('--write-rig', type=click.Path(path_type=Path), help='Save the corrected rig as YAML.')
@click.option('--tol-rotation-deg', type=FiniteFloat(0, 45, min_open=True), default=default_of(*_TOL, 'rotation_deg'), show_default=True)
@click.option('--tol-translation-cm', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_TOL, 'translation_cm'), show_default=True)
@click.option('--tol-time-ms', type=FiniteFloat(0, 1000, min_open=True), default=default_of(*_TOL, 'time_offset_ms'), show_default=True)
@click.option('--tol-vertical-disparity-px', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_TOL, 'vertical_disparity_px'), show_default=True)
@click.option('--tol-stereo-scale-pct', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_TOL, 'stereo_scale_pct'), show_default=True)
@click.option('--tol-curve-drift-pct', type=FiniteFloat(0, 100, min_open=True), default=default_of(*_TOL, 'curve_drift_pct'), show_default=True, help='Points of average error the stored curve may lose against a fresh fit.')
@click.option('--min-cones', type=count(1, 100000), default=default_of(*_TOL, 'min_cones'), show_default=True, help='Cones seen by both sensors needed to judge.')
@click.option('--force', is_flag=True, help='Replace existing --json or --write-rig files.')
def calib_check(dataset: Path, rig_path: Path | None, curve: Path | None, json_path: Path | None,
                write_rig: Path | None, tol_rotation_deg: float, tol_translation_cm: float,
                tol_time_ms: float, tol_vertical_disparity_px: float, tol_stereo_scale_pct: float,
                tol_curve_drift_pct: float, min_cones: int, force: bool) -> None:
    """After a sensor remount: is the rig still calibrated, and what to fix.

    \b
    Checks LiDAR-to-camera (reprojection of LiDAR cone clusters against the image, with the
    estimated extrinsic correction and camera height), the camera-LiDAR time offset, stereo
    rectification and scale against the LiDAR, and a stored monocular curve's drift.
    Exit 0 when every check passes, 1 when one fails, 3 when the data cannot tell.
    \b
    Example:
      fsai calib-check data/after_remount --curve curve.json --write-rig fixed.yaml
    """
    from fsai_tools.evals.calib import CalibOptions, Tolerances, run_calib_check
    from fsai_tools.outputs import write_file
    from fsai_tools.rig import save_rig

    inputs = [dataset, rig_path, curve]
    _check_files(force, inputs, json=json_path, write_rig=write_rig)
    tol = Tolerances(rotation_deg=tol_rotation_deg, translation_cm=tol_translation_cm,
                     time_offset_ms=tol_time_ms, vertical_disparity_px=tol_vertical_disparity_px,
                     stereo_scale_pct=tol_stereo_scale_pct, curve_drift_pct=tol_curve_drift_pct,
                     min_cones=min_cones)
    res = run_calib_check(CalibOptions(dataset, rig_path, curve, tol))
    _echo(res.lines())
    _write_json(json_path, res.to_json(), force, inputs)
    if write_rig is not None:
        if res.corrected_rig is None:
            raise FsaiError('--write-rig: no correction could be estimated from this data')
        rig = res.corrected_rig
        write_file(write_rig, lambda tmp: save_rig(rig, tmp), force, inputs, '--write-rig')
        click.echo(f'corrected rig written to {write_rig}')
    if res.exit_code:
        raise SystemExit(res.exit_code)


@cli.command()
@click.argument('run_a', type=click.Path(path_type=Path))
@click.argument('run_b', type=click.Path(path_type=Path))
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the comparison as JSON.')
@click.option('--force', is_flag=True, help='Replace an existing --json file.')
def compare(run_a: Path, run_b: Path, json_path: Path | None, force: bool) -> None:
    """Two eval-depth (or eval-slam) runs side by side: each row's change with a bootstrap
    95 % interval, and which changes are outside the noise.

    \b
    Example:
      fsai compare runs/before runs/after
    """
    from fsai_tools.evals.compare import compare_runs

    _check_files(force, [run_a, run_b], json=json_path)
    res = compare_runs(run_a, run_b)
    _echo(res['lines'])
    _write_json(json_path, res, force, [run_a, run_b])


@cli.command('run-many')
@click.argument('spec', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Season folder: DIR/<input>/<step>[/<grid point>] run folders, season.md, season.json, season.png.')
@click.option('--executor', type=click.Choice(['local', 'ray']), default='local', show_default=True, help='local: a process pool on this machine; ray: tasks on a Ray cluster (pip install \'fsai-tools[ray]\').')
@click.option('--address', help='Ray cluster address (host:6379 from `ray start --head`; default: start a local Ray).')
@click.option('--max-parallel', type=click.IntRange(min=1), help='Jobs at once (default: the cores, or the cluster\'s CPUs).')
@click.option('--force', is_flag=True, help='Replace outputs that exist with other options or inputs (up-to-date ones are always skipped).')
def run_many_cmd(spec: Path, out: Path, executor: str, address: str | None,
                 max_parallel: int | None, force: bool) -> None:
    """Run steps over many recordings and option grids; write a season report.

    SPEC (YAML) lists inputs (globs of bags or datasets) and steps (ingest, detect,
    eval-detect, eval-depth, eval-slam, eval-keypoints, fit-curve, calib-check, train yolo)
    with their options under the CLI's names and optional grids (one job per combination).
    A job whose output exists with the same key (input identity + options) is skipped; a
    failed job is reported and the others go on. See docs/run-many.md for the SPEC format.

    \b
    Examples:
      fsai run-many season.yaml --out season/
      fsai run-many season.yaml --out /mnt/season/out --executor ray --address head:6379
    """
    from fsai_tools.runmany.run import run_many

    report = run_many(spec, out, executor, address, max_parallel, force, entry='fsai_tools.cli')
    click.echo('\n'.join(report.lines()))
    if report.failed:
        raise SystemExit(1)


@cli.command()
@click.option('--out', default=Path('reports/demo'), type=click.Path(path_type=Path), show_default=True, help='Reports folder (owned and replaced by the demo).')
@click.option('--work', default=Path('work/demo'), type=click.Path(path_type=Path), show_default=True, help='Cache for the bag and dataset.')
@click.option('--seed', type=SEED, default=0, show_default=True, help='Seed of the recording.')
@click.option('--profile', is_flag=True, help='Print the wall time of each step (simulate, ingest, each evaluation) at the end.')
def demo(out: Path, work: Path, seed: int, profile: bool) -> None:
    """The whole job on the bundled default track: record, ingest, evaluate, print the tables."""
    from fsai_tools.demo import run_demo

    for line in run_demo(out, work, seed, profile):
        click.echo(line)


def _raise_terminated(signum: int, _frame: object) -> None:
    raise Terminated(signum)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, turning toolkit errors into one-line messages.

    SIGTERM and SIGHUP raise :class:`~fsai_tools.errors.Terminated` (a KeyboardInterrupt),
    so temporary outputs are removed as on Ctrl-C. Any other exception is a bug: it is
    reported in one line (exit 70) unless ``FSAI_DEBUG=1`` asks for the traceback.
    """
    import os
    import signal
    import threading

    # a command names an old-frame dataset once (Dataset.announce_cloud_frame marks the
    # environment so that its worker processes stay quiet): each command starts unmarked
    for key in [k for k in os.environ if k.startswith('FSAI_CLOUD_FRAME_NOTED_')]:
        del os.environ[key]
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, _raise_terminated)
    try:
        cli.main(args=argv, prog_name='fsai', standalone_mode=False)
    except FsaiError as err:
        click.echo(f'error: {err}', err=True)
        return err.exit_code
    except click.exceptions.Abort as err:
        if isinstance(err.__context__, Terminated):  # click turns a signal into Abort
            click.echo(f'terminated by {signal.Signals(err.__context__.signum).name}', err=True)
            return 128 + err.__context__.signum
        click.echo('interrupted', err=True)
        return 130
    except click.ClickException as err:
        ctx = getattr(err, 'ctx', None)
        hint = f' (see {ctx.command_path} --help)' if ctx is not None else ''
        click.echo(f'error: {" ".join(err.format_message().split())}{hint}', err=True)
        return err.exit_code if err.exit_code != 1 else 2
    except SystemExit as err:
        return int(err.code or 0)
    except Terminated as err:
        click.echo(f'terminated by {signal.Signals(err.signum).name}', err=True)
        return 128 + err.signum
    except KeyboardInterrupt:
        click.echo('interrupted', err=True)
        return 130
    except OSError as err:
        click.echo(f'error: {err}', err=True)
        return 1
    except Exception as err:  # the one top-level handler: a bug, told in one line
        if os.environ.get('FSAI_DEBUG', '') not in ('', '0'):
            raise
        text = ' '.join(str(err).split())[:300]
        click.echo(f'internal error ({type(err).__name__}: {text}); this is a bug in fsai: '
                   'run with FSAI_DEBUG=1 for the traceback', err=True)
        return INTERNAL_ERROR_EXIT
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
