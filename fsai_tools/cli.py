"""The ``fsai`` command line: parses options, calls the library, prints summaries.

No algorithms live here. Every :class:`~fsai_tools.errors.FsaiError` is turned into a
one-line ``error:`` message and its exit code in :func:`main`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from fsai_tools import __version__
from fsai_tools.errors import FsaiError, UsageError


def _write_json(path: Path | None, data: object) -> None:
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=2, default=str))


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
@click.option('--lidar', help='PointCloud2 topic.')
@click.option('--odom', help='Odometry topic (nav_msgs/Odometry).')
@click.option('--truth-pose', help='Ground-truth pose topic (Odometry or EUFS CarState).')
@click.option('--tolerance-ms', default=20.0, show_default=True, help='Max stamp difference to attach a right image or cloud to a left image.')
@click.option('--require', default='', help='Keep only frames that have these: right,lidar.')
@click.option('--skip-bad', is_flag=True, help='Skip messages that cannot be decoded (counted) instead of stopping.')
@click.option('--force', is_flag=True, help='Replace an existing dataset.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the summary as JSON.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def ingest(sources: tuple[Path, ...], out: Path, rig: Path | None, map_csv: Path | None,
           labels: Path | None, static_csv: Path | None, left: str | None, right: str | None,
           lidar: str | None, odom: str | None, truth_pose: str | None, tolerance_ms: float,
           require: str, skip_bad: bool, force: bool, json_path: Path | None, quiet: bool) -> None:
    """Turn bags (ROS1 .bag, rosbag2 folders, .db3, .mcap) or an image set into a dataset.

    \b
    Examples:
      fsai ingest run1.mcap --out data/run1
      fsai ingest day2/ --out data/day2 --map survey.csv --require right,lidar
      fsai ingest fsoco_subset/ --out data/fsoco
    """
    from fsai_tools.datasets.ingest import IngestOptions
    from fsai_tools.datasets.ingest import ingest as run_ingest

    req = tuple(r.strip() for r in require.split(',') if r.strip())
    bad = [r for r in req if r not in ('right', 'lidar')]
    if bad:
        raise UsageError(f'--require: unknown {bad[0]!r}; use right and/or lidar')
    opts = IngestOptions(out=out, rig=rig, map_csv=map_csv, labels=labels, static_csv=static_csv,
                         overrides={'left': left, 'right': right, 'lidar': lidar, 'odom': odom,
                                    'truth_pose': truth_pose},
                         tolerance_ms=tolerance_ms, require=req, skip_bad=skip_bad, force=force,
                         progress=not quiet)
    report = run_ingest(list(sources), opts)
    click.echo('\n'.join(report.lines()))
    _write_json(json_path, {'out': str(report.out), 'counts': dict(report.counts),
                            'topics': report.topics, 'notes': report.notes})


@cli.command()
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--frames', help='Frames to draw, e.g. "0,10,20-25" (default: 10 spread over the run).')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Folder for the pictures.')
def show(dataset: Path, frames: str | None, out: Path) -> None:
    """Overlay pictures: boxes with class and true range, keypoints, LiDAR points by range.

    \b
    Example:
      fsai show data/run1 --frames 0,50-55 --out look/
    """
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.overlay import parse_frames
    from fsai_tools.overlay import show as run_show

    ds = Dataset(dataset)
    sel = parse_frames(frames, [int(f) for f in ds.frames['frame']])
    if not sel:
        raise UsageError(f'--frames {frames!r}: none of these frames is in {dataset}')
    paths = run_show(ds, sel, out)
    click.echo(f'wrote {len(paths)} pictures to {out}')


@cli.command()
@click.argument('fmt', type=click.Choice(['yolo', 'coco', 'fsoco', 'tum', 'rektnet']))
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Folder to create.')
@click.option('--force', is_flag=True, help='Replace an existing folder.')
def export(fmt: str, dataset: Path, out: Path, force: bool) -> None:
    """Write a dataset as YOLO (ultralytics layout), COCO, FSOCO/Supervisely, TUM trajectories or
    MIT RekTNet crops (images/ and rektnet_label.csv).

    \b
    Examples:
      fsai export yolo data/run1 --out yolo_run1     # images/, labels/, data.yaml
      fsai export tum data/run1 --out traj           # odometry.tum, truth.tum
      fsai export rektnet data/run1 --out kp_run1    # crops + rektnet_label.csv (MIT's format)
    """
    from fsai_tools.datasets.export import export as run_export

    path = run_export(fmt, dataset, out, force=force)
    click.echo(f'exported {dataset} as {fmt} to {path}')


@cli.command()
@click.option('--track', default='small_track', show_default=True, help='Bundled track (small_track, FSDS_Training, peanut, acceleration, skidpad), an EUFS/FSDS CSV, or random:SEED.')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='rosbag2 folder to write (metadata.yaml + .mcap).')
@click.option('--seed', default=0, show_default=True, help='Seed of every random choice: same seed, same bag.')
@click.option('--duration', type=float, help='Seconds to record (default: the laps or the event).')
@click.option('--laps', default=1, show_default=True, help='Laps of a loop track.')
@click.option('--rig', 'rig_path', type=click.Path(path_type=Path), help='Rig YAML the scene is rendered with (default: ZED 2i + VLP16).')
@click.option('--advertise-rig', type=click.Path(path_type=Path), help='Fault: write this rig into camera_info and /tf_static instead (a stale calibration).')
@click.option('--time-offset-ms', default=0.0, show_default=True, help='Fault: shift the camera stamps against the LiDAR by this much.')
@click.option('--stack-output', is_flag=True, help='Also record a simulated online stack: noisy cones in base_link and a drifting pose.')
@click.option('--knocked-share', default=0.05, show_default=True, help='Share of cones knocked over.')
@click.option('--displaced-share', default=0.05, show_default=True, help='Share of cones displaced by 0.2-0.5 m.')
@click.option('--motion-blur', is_flag=True, help='Blur images along the motion.')
@click.option('--force', is_flag=True, help='Replace an existing bag.')
@click.option('--quiet', is_flag=True, help='No progress bar.')
def simulate(track: str, out: Path, seed: int, duration: float | None, laps: int,
             rig_path: Path | None, advertise_rig: Path | None, time_offset_ms: float,
             stack_output: bool, knocked_share: float, displaced_share: float, motion_blur: bool,
             force: bool, quiet: bool) -> None:
    """Record a simulated run: stereo JPEGs, a VLP16 cloud, odometry and exact ground truth.

    \b
    Examples:
      fsai simulate --track small_track --out runs/sim0 --seed 0
      fsai simulate --track random:7 --out runs/r7 --duration 60 --stack-output
      fsai simulate --track skidpad --out runs/skid --advertise-rig stale.yaml --time-offset-ms 30
    """
    from fsai_tools.datasets.sim.scene import SceneConfig
    from fsai_tools.datasets.sim.simulate import SimOptions
    from fsai_tools.datasets.sim.simulate import simulate as run_sim
    from fsai_tools.rig import default_rig, load_rig

    for name, share in (('--knocked-share', knocked_share), ('--displaced-share', displaced_share)):
        if not 0 <= share <= 1:
            raise UsageError(f'{name} {share}: must lie between 0 and 1')
    if duration is not None and duration <= 0.5:
        raise UsageError(f'--duration {duration}: record at least one second')
    opts = SimOptions(track=track, out=out, seed=seed, duration=duration, laps=laps,
                      rig=load_rig(rig_path) if rig_path else default_rig(),
                      advertise_rig=load_rig(advertise_rig) if advertise_rig else None,
                      time_offset_ms=time_offset_ms, stack_output=stack_output,
                      motion_blur=motion_blur, force=force, progress=not quiet,
                      scene=SceneConfig(knocked_share=knocked_share,
                                        displaced_share=displaced_share))
    summary = run_sim(opts)
    click.echo(f'wrote {summary["bag"]}: {summary["seconds"]} s on {summary["track"]}, '
               f'{summary["frames"]} stereo frames, {summary["clouds"]} clouds, '
               f'{summary["labels"]} cone labels ({summary["cones"]} cones, '
               f'{summary["knocked_over"]} knocked over, {summary["displaced"]} displaced)')


@cli.command('fit-curve')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', type=click.Path(path_type=Path), help='Write the curve as JSON (for eval-depth --curve).')
@click.option('--plot', type=click.Path(path_type=Path), help='PNG of the points, the curve and the residuals.')
@click.option('--by-class', is_flag=True, help='Also fit a curve per cone class.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the fit and the held-out table as JSON.')
def fit_curve_cmd(dataset: Path, out: Path | None, plot: Path | None, by_class: bool,
                  json_path: Path | None) -> None:
    """Fit the monocular depth curve z = a*h^b on upright, fully visible cones.

    h is the box height in pixels and z the optical-axis depth of the cone. The fit is in
    log space with a robust loss; points over 3 robust sigmas off are rejected and counted.
    It is fitted on the even of 6 contiguous time blocks and judged on the odd ones. Large
    orange cones get their own curve when there are enough of them.

    \b
    Example:
      fsai fit-curve data/sim0 --out curve.json --plot curve.png
    """
    from fsai_tools.evals.depth import run_fit_curve
    from fsai_tools.report import _f

    rep = run_fit_curve(dataset, by_class=by_class)
    c = rep.curve
    js = c.to_json()
    click.echo(f'z = {c.small.a:.4f} * h^{c.small.b:.4f}   (h normalized by image height: '
               f'z = {js["small"]["a_normalized_height"]:.4f} * h^{c.small.b:.4f})')
    click.echo(f'  fitted on {c.small.n} cones, {c.small.n_rejected} rejected as outliers; '
               f'log residual std {c.small.residual_std_log:.4f}')
    if c.large is not None:
        click.echo(f'  large orange: z = {c.large.a:.4f} * h^{c.large.b:.4f} ({c.large.n} cones)')
    for k, v in c.per_class.items():
        click.echo(f'  {k}: z = {v.a:.4f} * h^{v.b:.4f} ({v.n} cones)')
    h = rep.heldout
    click.echo(f'held out ({rep.n_heldout} cones): avg error {_f(h["avg_error_pct"])} %, median '
               f'{_f(h["median_error_pct"])} %, <5 % {_f(h["pct_lt5"], 1)}, <10 % '
               f'{_f(h["pct_lt10"], 1)}, <20 % {_f(h["pct_lt20"], 1)}')
    for name, b in h['by_distance'].items():
        if b['n']:
            click.echo(f'  {name:>6} m: {b["n"]:5d} cones, avg error {_f(b["avg_error_pct"])} %')
    if out is not None:
        c.save(out)
        click.echo(f'curve written to {out}')
    if plot is not None:
        from fsai_tools.evals.depth import plot_curve
        plot_curve(rep, plot)
    _write_json(json_path, {'curve': js, 'heldout': h})


@cli.command('eval-depth')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create.')
@click.option('--tiers', default=None, help='Comma-separated tiers (default: all but recorded). Names: lidar, lidar-centroid, mono-bbox, mono-pnp, stereo-{full,slender}-top{1,2}, mono-stereo, 3-tier, recorded.')
@click.option('--curve', type=click.Path(path_type=Path), help='Curve JSON from fit-curve (default: fit one on a time block the evaluation does not use).')
@click.option('--boxes', default='gt', show_default=True, help='gt, or a detections.parquet (or run folder) from fsai detect.')
@click.option('--keypoints', default='gt', show_default=True, help='gt, or RekTNet weights (fsai train rektnet, MIT\'s checkpoint, or rektnet-sim): keypoints are predicted on every box.')
@click.option('--min-score', default=0.25, show_default=True, help='With --boxes DETECTIONS: drop detections scored below this.')
@click.option('--box-noise-px', default=1.0, show_default=True, help='Gaussian noise on ground-truth box corners, modelling a detector (0 allowed).')
@click.option('--keypoint-noise-px', default=1.0, show_default=True, help='Gaussian noise on ground-truth keypoints.')
@click.option('--seed', default=0, show_default=True)
@click.option('--max-frames', type=int, help='Evaluate only the first N labelled frames.')
@click.option('--force', is_flag=True, help='Replace an existing run folder.')
@click.option('--quiet', is_flag=True)
def eval_depth(dataset: Path, out: Path, tiers: str | None, curve: Path | None, boxes: str,
               keypoints: str, min_score: float, box_noise_px: float, keypoint_noise_px: float,
               seed: int, max_frames: int | None, force: bool, quiet: bool) -> None:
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
    from fsai_tools.evals.depth import DEFAULT_TIERS, DepthOptions, run_eval_depth
    from fsai_tools.report import table1_markdown

    from fsai_tools.weights import resolve

    names = tuple(t.strip() for t in tiers.split(',')) if tiers else DEFAULT_TIERS
    if keypoints != 'gt':
        keypoints = str(resolve(keypoints))
    for name, v in (('--box-noise-px', box_noise_px), ('--keypoint-noise-px', keypoint_noise_px)):
        if v < 0:
            raise UsageError(f'{name} {v}: must be 0 or more')
    res = run_eval_depth(DepthOptions(dataset=dataset, out=out, tiers=names, curve=curve,
                                      boxes=boxes, keypoints=keypoints, box_noise_px=box_noise_px,
                                      keypoint_noise_px=keypoint_noise_px, seed=seed, force=force,
                                      progress=not quiet, max_frames=max_frames,
                                      min_score=min_score))
    click.echo(table1_markdown(res).split('\n## Average error')[0].rstrip())
    if res['detections']:
        d = res['detections']
        click.echo(f'detections (score >= {min_score:g}): {d["detections"]}, matched {d["matched"]}, '
                   f'false {d["false_detections"]}, cones missed {d["missed_cones"]}')
    bad = [c for c in res['checks'] if not c['ok']]
    click.echo(f'checks: {len(res["checks"]) - len(bad)} of {len(res["checks"])} hold'
               + (''.join(f'\n  NOT: {c["check"]} in {c["bin"]} m' for c in bad)))
    click.echo(f'run written to {out} ({res["wall_s"]} s)')


@cli.command('eval-keypoints')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--weights', required=True, type=click.Path(path_type=Path), help='RekTNet weights (fsai train rektnet, or MIT\'s checkpoint), or rektnet-sim for the shipped ones.')
@click.option('--out', type=click.Path(path_type=Path), help='Folder for metrics.json, keypoints.md, errors.parquet, crops.png, error_by_height.png.')
@click.option('--min-height', default=10.0, show_default=True, help='Evaluate boxes at least this many pixels high (MIT skips crops under 10 px).')
@click.option('--backend', type=click.Choice(['torch', 'onnx']), default='torch', show_default=True, help='onnx: onnxruntime on the exported model (cached in the user cache folder, keyed by the weights\' hash).')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the metrics as JSON.')
@click.option('--force', is_flag=True, help='Replace an existing --out folder.')
@click.option('--quiet', is_flag=True)
def eval_keypoints(dataset: Path, weights: Path, out: Path | None, min_height: float,
                   backend: str, json_path: Path | None, force: bool, quiet: bool) -> None:
    """RekTNet keypoint error on the dataset's labelled cones (their boxes, their projected
    keypoints): per keypoint mean and std in 80x80 input pixels (MIT's unit) and image pixels,
    by distance bin and for good against bad cones.

    \b
    Example:
      fsai eval-keypoints data/sim0 --weights weights/rektnet-sim.pt --out runs/kp
    """
    import json

    from fsai_tools.evals.keypoints import (keypoints_markdown, run_eval_keypoints,
                                            write_eval_keypoints)

    from fsai_tools.weights import resolve

    if out is not None and out.exists() and not force:
        raise UsageError(f'{out}: exists already; pass --force to replace it')
    res, rows, extra = run_eval_keypoints(dataset, resolve(weights), min_height,
                                          progress=not quiet, backend=backend)
    click.echo(keypoints_markdown(res).rstrip())
    if out is not None:
        write_eval_keypoints(out, force, res, rows, extra)
        click.echo(f'written to {out}')
    if json_path is not None:
        json_path.write_text(json.dumps(res, indent=2))


@cli.command('eval-slam')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder to create.')
@click.option('--variants', default=None, help='Comma-separated: ekf-nn, ekf-nn-maha, ekf-jcbb, mrpt-nn, mrpt-jcbb, recorded (default: all that can run).')
@click.option('--cones', default='gt', show_default=True, help='gt (true labels with the noise below), a depth tier name, or an estimates.parquet from eval-depth.')
@click.option('--cones-tier', default='3-tier', show_default=True, help='Which tier of an estimates.parquet to use.')
@click.option('--range-noise', default=0.15, show_default=True, help='Range sigma (m) for --cones gt.')
@click.option('--bearing-noise', default=1.0, show_default=True, help='Bearing sigma (deg) for --cones gt.')
@click.option('--miss-rate', default=0.1, show_default=True, help='Share of visible cones not observed (--cones gt).')
@click.option('--false-per-frame', default=0.3, show_default=True, help='Mean false cones per frame (--cones gt).')
@click.option('--max-range', default=20.0, show_default=True, help='Observations beyond this range are dropped (m).')
@click.option('--latency-ms', default=0.0, show_default=True, help='Measurement-update latency L.')
@click.option('--schedule', type=click.Choice(['serial', 'parallel']), default='parallel', show_default=True, help='How motion and measurement updates share time (see README).')
@click.option('--seed', default=0, show_default=True)
@click.option('--mrpt-timeout', default=300.0, show_default=True, help='Seconds before kf-slam is stopped (its JCBB is slow).')
@click.option('--force', is_flag=True, help='Replace an existing run folder.')
def eval_slam(dataset: Path, out: Path, variants: str | None, cones: str, cones_tier: str,
              range_noise: float, bearing_noise: float, miss_rate: float, false_per_frame: float,
              max_range: float, latency_ms: float, schedule: str, seed: int, mrpt_timeout: float,
              force: bool) -> None:
    """Run every SLAM variant on the same observations and score it against the truth.

    \b
    Writes slam.json, slam.md, truth.tum and <variant>.tum (evo reads them), the estimated
    maps as EUFS CSV, trajectories.png, error_over_time.png and map_error_vs_cones.png.
    \b
    Examples:
      fsai eval-slam data/sim0 --out runs/slam0
      fsai eval-slam data/sim0 --out runs/slam1 --range-noise 0.3 --bearing-noise 2
      fsai eval-slam data/sim0 --out runs/slam2 --cones 3-tier --latency-ms 60 --schedule serial
    """
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam
    from fsai_tools.pipelines.slam import VARIANTS
    from fsai_tools.report import slam_markdown

    names = tuple(v.strip() for v in variants.split(',')) if variants else None
    if names:
        bad = [v for v in names if v not in VARIANTS]
        if bad:
            raise UsageError(f'--variants: unknown {bad[0]!r}; choose from {", ".join(VARIANTS)}')
    for name, v in (('--range-noise', range_noise), ('--bearing-noise', bearing_noise),
                    ('--latency-ms', latency_ms)):
        if v < 0:
            raise UsageError(f'{name} {v}: must be 0 or more')
    res = run_eval_slam(SlamOptions(dataset=dataset, out=out, variants=names, cones=cones,
                                    cones_tier=cones_tier, range_noise=range_noise,
                                    bearing_noise_deg=bearing_noise, miss_rate=miss_rate,
                                    false_per_frame=false_per_frame, max_range=max_range,
                                    latency_ms=latency_ms, schedule=schedule, seed=seed,
                                    force=force, mrpt_timeout_s=mrpt_timeout))
    click.echo(slam_markdown(res).rstrip())
    click.echo(f'run written to {out}')


@cli.group()
def train() -> None:
    """Train the cone detector (yolo) or the keypoint network (rektnet)."""


@train.command('yolo')
@click.argument('datasets', nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder (checkpoints, results.csv, curves.png, split.json).')
@click.option('--model', 'size', type=click.Choice(['n', 's']), default='n', show_default=True)
@click.option('--epochs', default=50, show_default=True)
@click.option('--imgsz', default=640, show_default=True)
@click.option('--batch', default=16, show_default=True)
@click.option('--lr0', default=0.01, show_default=True)
@click.option('--optimizer', type=click.Choice(['sgd', 'adam']), default='sgd', show_default=True)
@click.option('--schedule', type=click.Choice(['cosine', 'linear']), default='cosine', show_default=True)
@click.option('--weights', type=click.Path(path_type=Path), help='Start from these weights (toolkit or original YOLOv5 .pt, or yolov5n-sim).')
@click.option('--device', type=click.Choice(['cpu', 'cuda']), default='cpu', show_default=True)
@click.option('--resume', is_flag=True, help='Continue from RUN/last.pt.')
@click.option('--no-augment', is_flag=True, help='Train without augmentation.')
@click.option('--crop', default=0, show_default=True, help='Train on CROP x CROP windows cut at inference scale (long side IMGSZ) instead of whole letterboxed frames: small cones keep their size at a fraction of the cost (e.g. --imgsz 1280 --crop 640).')
@click.option('--val-max', default=0, show_default=True, help='Validate on at most this many held-out frames, evenly spaced (of each --val dataset when given; 0: all).')
@click.option('--precision', type=click.Choice(['fp32', 'bf16']), default='fp32', show_default=True, help='bf16: bfloat16 autocast with channels-last tensors (about 2x faster on CPUs with AMX or AVX512-BF16).')
@click.option('--balance', is_flag=True, help='Sample frames (and crop centres) by inverse class frequency, so rare classes (large orange) are seen often enough.')
@click.option('--val', 'val_sets', multiple=True, type=click.Path(path_type=Path), help='Validate on this dataset, whole (repeatable); the DATASETS are then trained on whole, so no recording or video is split.')
@click.option('--sample-weights', help='One weight per DATASET, comma-separated (e.g. 3,1,1): each dataset\'s share of the frames drawn per epoch.')
@click.option('--epoch-frames', default=0, show_default=True, type=click.IntRange(min=0), help='Frames drawn per epoch (0: as many as there are to train on).')
@click.option('--keep-scale', is_flag=True, help='Frames smaller than IMGSZ keep their own scale (a 640x640 frame stays 640x640 while HD720 goes to 1280x736), in training and, stored with the weights, at inference.')
@click.option('--seed', default=0, show_default=True)
@click.option('--force', is_flag=True, help='Write into an existing run folder.')
def train_yolo(datasets: tuple[Path, ...], out: Path, size: str, epochs: int, imgsz: int, batch: int,
               lr0: float, optimizer: str, schedule: str, weights: Path | None, device: str,
               resume: bool, no_augment: bool, crop: int, val_max: int, precision: str,
               balance: bool, val_sets: tuple[Path, ...], sample_weights: str | None,
               epoch_frames: int, keep_scale: bool, seed: int, force: bool) -> None:
    """Train YOLOv5 on the boxes of one or more datasets (held out: the last of 6 time blocks
    of each, or the --val datasets).

    --weights may be any YOLOv5 n/s checkpoint, of any class count (an original 80-class
    yolov5n.pt, a team's 2- or 4-class model): every matching tensor is loaded and the Detect
    head is rebuilt for the toolkit's classes (one line says what was loaded and reset).

    \b
    Examples:
      fsai train yolo data/sim0 --out runs/yolo --model n --epochs 100 --imgsz 640
      fsai train yolo data/day1 data/day2 --out runs/yolo --imgsz 1280 --crop 640 --precision bf16
      fsai train yolo data/real-a data/sim0 --val data/real-b --sample-weights 3,1 \\
          --imgsz 1280 --crop 640 --keep-scale --weights yolov5n-sim --out runs/fs
    """
    from fsai_tools.datasets.concat import DatasetSet
    from fsai_tools.pipelines.detection.train import TrainConfig
    from fsai_tools.pipelines.detection.train import train as run_train

    if out.exists() and not (force or resume):
        raise UsageError(f'{out}: exists already; pass --force, or --resume to continue')
    if imgsz % 32 or crop % 64:
        raise UsageError(f'--imgsz {imgsz} / --crop {crop}: must be multiples of 32 / 64')
    try:
        mix = tuple(float(w) for w in sample_weights.split(',')) if sample_weights else ()
    except ValueError:
        raise UsageError(f'--sample-weights {sample_weights}: give numbers, e.g. 3,1,1') from None
    if mix and (len(mix) != len(datasets) or min(mix) < 0 or sum(mix) <= 0):
        raise UsageError(f'--sample-weights {sample_weights}: give one weight >= 0 per DATASET '
                         f'({len(datasets)}), not all 0')
    cfg = TrainConfig(size=size, epochs=epochs, imgsz=imgsz, batch=batch, lr0=lr0,
                      optimizer=optimizer, schedule=schedule, device=device, seed=seed,
                      augment=not no_augment, crop=crop, val_max=val_max, precision=precision,
                      balance=balance, keep_scale=keep_scale, sample_weights=mix,
                      epoch_frames=epoch_frames,
                      val_parts=tuple(range(len(datasets), len(datasets) + len(val_sets))))
    from fsai_tools.weights import resolve

    res = run_train(DatasetSet(list(datasets) + list(val_sets)), out, cfg,
                    resolve(weights) if weights is not None else None, resume, say=click.echo)
    last = res['log'][-1] if res['log'] else {}
    click.echo(f'trained {epochs} epochs in {res["wall_s"]} s; last held-out mAP@0.5 '
               f'{last.get("map50", float("nan")):.3f}; weights in {out / "best.pt"}')


@train.command('rektnet')
@click.argument('datasets', nargs=-1, type=click.Path(path_type=Path))
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder (best.pt, last.pt, results.csv, curves.png).')
@click.option('--mit-csv', type=click.Path(path_type=Path), help="Also train on MIT's rektnet_label.csv (crop images and \"[x, y]\" columns by name).")
@click.option('--mit-images', type=click.Path(path_type=Path), help='Folder of the CSV\'s crop images (default: beside the CSV).')
@click.option('--epochs', default=10, show_default=True)
@click.option('--crops-per-epoch', default=0, show_default=True, help='A fresh random draw of this many crops per epoch (0: all).')
@click.option('--batch', default=32, show_default=True)
@click.option('--lr', default=1e-3, show_default=True, help='Adam learning rate (cosine schedule).')
@click.option('--jitter', default=0.08, show_default=True, help='Crop edges moved by up to this share of the crop.')
@click.option('--geo-vert', default=0.0, show_default=True, help='Weight of the vertical collinearity term.')
@click.option('--geo-horz', default=0.0, show_default=True, help='Weight of the horizontal parallelism term.')
@click.option('--precision', type=click.Choice(['fp32', 'bf16']), default='fp32', show_default=True, help='bf16: bfloat16 autocast, channels-last (3-4x faster on CPUs with AMX).')
@click.option('--weights', type=click.Path(path_type=Path), help='Start from these RekTNet weights (toolkit or MIT checkpoint, or rektnet-sim).')
@click.option('--no-augment', is_flag=True)
@click.option('--seed', default=0, show_default=True)
@click.option('--force', is_flag=True, help='Write into an existing run folder.')
def train_rektnet(datasets: tuple[Path, ...], out: Path, mit_csv: Path | None,
                  mit_images: Path | None, epochs: int, crops_per_epoch: int, batch: int,
                  lr: float, jitter: float, geo_vert: float, geo_horz: float, precision: str,
                  weights: Path | None, no_augment: bool, seed: int, force: bool) -> None:
    """Train RekTNet (7 cone keypoints) on crops cut from datasets' labels, with crop jitter.

    Crops are the label box widened by 10 % on each side, resized to 80x80; the held-out
    crops are the last of 6 time blocks of each dataset (or 15 % of an MIT CSV's rows).

    \b
    Examples:
      fsai train rektnet data/sim0 data/sim1 --out runs/rektnet --epochs 10 --precision bf16
      fsai train rektnet --mit-csv rektnet_label.csv --out runs/mit
    """
    from fsai_tools.pipelines.keypoints.data import training_crops
    from fsai_tools.pipelines.keypoints.train import KeypointTrainConfig, train_rektnet as run

    if not datasets and mit_csv is None:
        raise UsageError('give one or more datasets, or --mit-csv')
    if out.exists() and not force:
        raise UsageError(f'{out}: exists already; pass --force to write into it')
    train_c, val_c, source = training_crops(list(datasets), mit_csv, mit_images)
    cfg = KeypointTrainConfig(epochs=epochs, batch=batch, lr=lr, crops_per_epoch=crops_per_epoch,
                              jitter=jitter, augment=not no_augment, gamma_vert=geo_vert,
                              gamma_horz=geo_horz, precision=precision, seed=seed)
    click.echo(f'{len(train_c)} training crops, {len(val_c)} held out')
    from fsai_tools.weights import resolve

    res = run(train_c, val_c, out, cfg, resolve(weights) if weights is not None else None,
              source=source)
    click.echo(f'trained {epochs} epochs in {res["wall_s"]} s; held-out error '
               f'{res["best_val_err_80px"]:.2f} px (80x80) against {res["mean_layout_err_80px"]:.2f} '
               f'for the mean layout; weights in {out / "best.pt"}')


@cli.command()
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--weights', default='yolov5n-sim', show_default=True, type=click.Path(path_type=Path), help='YOLOv5 weights (toolkit or original .pt), or the shipped yolov5n-sim.')
@click.option('--out', required=True, type=click.Path(path_type=Path), help='Run folder: detections.parquet, labels/<frame>.txt and detect.json.')
@click.option('--imgsz', type=click.IntRange(32, 4096), help='Inference size, long side (default: what the weights were trained at, else 640).')
@click.option('--conf', default=0.001, show_default=True, type=click.FloatRange(0, 1), help='Score threshold (0.001 for mAP, 0.25 for use).')
@click.option('--iou', default=0.6, show_default=True, type=click.FloatRange(0, 1), help='NMS IoU threshold.')
@click.option('--max-det', default=300, show_default=True, type=click.IntRange(1, 30000), help='Detections kept per frame after NMS.')
@click.option('--backend', type=click.Choice(['torch', 'onnx']), default='torch', show_default=True, help='onnx: onnxruntime on the exported model (cached in the user cache folder, keyed by the weights\' hash).')
@click.option('--force', is_flag=True)
@click.option('--quiet', is_flag=True, help='No progress bar.')
def detect(dataset: Path, weights: Path, out: Path, imgsz: int | None, conf: float, iou: float,
           max_det: int, backend: str, force: bool, quiet: bool) -> None:
    """Detect cones in every frame: detections.parquet (for eval-depth --boxes) and YOLO files.

    Each frame is letterboxed to a rectangle (HD720 at 1280 gives 1280x736); NMS is class-aware
    after a score pre-filter and a cap of 30 000 candidates, keeping --max-det a frame.

    \b
    Example:
      fsai detect data/sim0 --weights runs/yolo/best.pt --out runs/det
      fsai detect data/day1 --out runs/det --conf 0.25 --backend onnx   # yolov5n-sim
    """
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.common import write_atomic
    from fsai_tools.pipelines.detection.infer import Detector, InferConfig, detect_dataset
    from fsai_tools.weights import resolve

    ds = Dataset(dataset)
    det = Detector(resolve(weights), InferConfig(imgsz, conf, iou, max_det), backend)
    box = {}

    def build(tmp: Path) -> None:
        box['det'] = detect_dataset(ds, det, tmp, progress=not quiet and sys.stderr.isatty())

    write_atomic(out, force, build)
    click.echo(f'{len(box["det"])} detections in {len(ds.frames)} frames written to {out}')


@cli.command('eval-detect')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--pred', type=click.Path(path_type=Path), help='Folder of YOLO prediction files (<frame>.txt: class cx cy w h conf, normalized; fsai export yolo class ids).')
@click.option('--weights', type=click.Path(path_type=Path), help='YOLOv5 weights to run (once, scored in the same pass), or the shipped yolov5n-sim.')
@click.option('--imgsz', type=click.IntRange(32, 4096), help='Inference size with --weights (default: what they were trained at, else 640).')
@click.option('--conf', default=0.001, show_default=True, type=click.FloatRange(0, 1), help='Score threshold with --weights (0.001, as COCO scoring wants).')
@click.option('--iou', default=0.6, show_default=True, type=click.FloatRange(0, 1), help='NMS IoU threshold with --weights.')
@click.option('--max-det', default=300, show_default=True, type=click.IntRange(1, 30000), help='Detections kept per frame with --weights.')
@click.option('--backend', type=click.Choice(['torch', 'onnx']), default='torch', show_default=True, help='Runtime with --weights.')
@click.option('--out', type=click.Path(path_type=Path), help='Folder for metrics.json and pr_curve.png.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the metrics as JSON.')
@click.option('--force', is_flag=True, help='Replace an existing --out folder.')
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
    """
    from fsai_tools.datasets.dataset import Dataset
    from fsai_tools.evals.detect import (detections_of, read_yolo_predictions, run_eval_detect,
                                         summary_lines, write_report)

    if (weights is None) == (pred is None):
        raise UsageError('give one of --weights W (YOLOv5, e.g. yolov5n-sim) or --pred DIR (YOLO '
                         'prediction files)')
    ds = Dataset(dataset)
    if weights is not None:
        from fsai_tools.pipelines.detection.infer import Detector, InferConfig
        from fsai_tools.weights import resolve

        detector = Detector(resolve(weights), InferConfig(imgsz, conf, iou, max_det), backend)
        det = detections_of(ds, detector, progress=not quiet and sys.stderr.isatty())
    else:
        det = read_yolo_predictions(pred, ds)
    res = run_eval_detect(dataset, det)
    for line in summary_lines(res):
        click.echo(line)
    if out is not None:
        from fsai_tools.evals.common import write_atomic

        write_atomic(out, force, lambda tmp: write_report(tmp, res))
        click.echo(f'report written to {out}')
    _write_json(json_path, {k: v for k, v in res.items() if k != 'pr_curve'})


@cli.command('calib-check')
@click.argument('dataset', type=click.Path(path_type=Path))
@click.option('--rig', 'rig_path', type=click.Path(path_type=Path), help='Rig to check (default: the dataset\'s rig.yaml).')
@click.option('--curve', type=click.Path(path_type=Path), help='Stored curve.json to check for drift.')
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the report as JSON.')
@click.option('--write-rig', type=click.Path(path_type=Path), help='Save the corrected rig as YAML.')
@click.option('--tol-rotation-deg', default=0.5, show_default=True)
@click.option('--tol-translation-cm', default=2.0, show_default=True)
@click.option('--tol-time-ms', default=10.0, show_default=True)
@click.option('--tol-vertical-disparity-px', default=0.7, show_default=True)
@click.option('--tol-stereo-scale-pct', default=2.0, show_default=True)
@click.option('--tol-curve-drift-pct', default=2.0, show_default=True, help='Points of average error the stored curve may lose against a fresh fit.')
@click.option('--min-cones', default=30, show_default=True, help='Cones seen by both sensors needed to judge.')
def calib_check(dataset: Path, rig_path: Path | None, curve: Path | None, json_path: Path | None,
                write_rig: Path | None, tol_rotation_deg: float, tol_translation_cm: float,
                tol_time_ms: float, tol_vertical_disparity_px: float, tol_stereo_scale_pct: float,
                tol_curve_drift_pct: float, min_cones: int) -> None:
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
    from fsai_tools.evals.calib import Tolerances, run_calib_check
    from fsai_tools.rig import rig_to_dict, save_rig

    tol = Tolerances(rotation_deg=tol_rotation_deg, translation_cm=tol_translation_cm,
                     time_offset_ms=tol_time_ms, vertical_disparity_px=tol_vertical_disparity_px,
                     stereo_scale_pct=tol_stereo_scale_pct, curve_drift_pct=tol_curve_drift_pct,
                     min_cones=min_cones)
    res = run_calib_check(dataset, rig_path, curve, tol)
    width = max(len(c['name']) for c in res['checks']) if res['checks'] else 10
    for c in res['checks']:
        click.echo(f'{c["status"].upper():12s} {c["name"]:{width}s}  {c["value"]}  '
                   f'(tolerance {c["tolerance"]})')
        if c['detail'].get('why'):
            click.echo(f'{"":12s} {"":{width}s}  {c["detail"]["why"]}')
    click.echo(f'overall: {res["overall"]}')
    rig = res.pop('corrected_rig')
    if write_rig is not None:
        if rig is None:
            raise FsaiError('--write-rig: no correction could be estimated from this data')
        save_rig(rig, write_rig)
        click.echo(f'corrected rig written to {write_rig}')
    _write_json(json_path, {**res, 'corrected_rig': rig_to_dict(rig) if rig else None})
    if res['overall'] != 'pass':
        raise SystemExit(1 if res['overall'] == 'fail' else 3)


@cli.command()
@click.argument('run_a', type=click.Path(path_type=Path))
@click.argument('run_b', type=click.Path(path_type=Path))
@click.option('--json', 'json_path', type=click.Path(path_type=Path), help='Write the comparison as JSON.')
def compare(run_a: Path, run_b: Path, json_path: Path | None) -> None:
    """Two eval-depth (or eval-slam) runs side by side: each row's change with a bootstrap
    95 % interval, and which changes are outside the noise.

    \b
    Example:
      fsai compare runs/before runs/after
    """
    from fsai_tools.evals.compare import compare_runs

    res = compare_runs(run_a, run_b)
    for line in res['lines']:
        click.echo(line)
    _write_json(json_path, res)


@cli.command()
@click.option('--out', default=Path('reports/demo'), type=click.Path(path_type=Path), show_default=True, help='Reports folder (owned and replaced by the demo).')
@click.option('--work', default=Path('work/demo'), type=click.Path(path_type=Path), show_default=True, help='Cache for the bag and dataset.')
@click.option('--seed', default=0, show_default=True, help='Seed of the recording.')
def demo(out: Path, work: Path, seed: int) -> None:
    """The whole job on the bundled default track: record, ingest, evaluate, print the tables."""
    from fsai_tools.demo import run_demo

    for line in run_demo(out, work, seed):
        click.echo(line)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, turning toolkit errors into one-line messages."""
    try:
        cli.main(args=argv, prog_name='fsai', standalone_mode=False)
    except FsaiError as err:
        click.echo(f'error: {err}', err=True)
        return err.exit_code
    except click.exceptions.Abort:
        click.echo('aborted', err=True)
        return 130
    except click.ClickException as err:
        err.show()
        return 2
    except SystemExit as err:
        return int(err.code or 0)
    except KeyboardInterrupt:
        click.echo('interrupted', err=True)
        return 130
    except OSError as err:
        click.echo(f'error: {err}', err=True)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
