"""`aden estimate photo1.jpg photo2.jpg ...`: ask a running pose service, print the ranked hypotheses.

REST by default (--url, or ADEN_URL), gRPC with --grpc (--target, or ADEN_TARGET). --geometry has the
photos' matches guide the ranking (and reports each photo's inlier matches); --json prints the answer as
JSON; --plot draws the cameras and hypotheses; --export writes COLMAP or nerfstudio files.
--stream sends a capture session instead (gRPC StreamPoses): a folder of frames (sorted by name), a video file,
or frame files, one frame at a time; each frame's status is printed as it is answered, then the final poses.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from service.client.export import DEFAULT_FOV_DEG, FORMATS, export, intrinsics_of, read_colmap, read_nerfstudio
from service.client.frames import frames_of
from service.client.grpc_transport import DEFAULT_TARGET, GrpcClient
from service.client.inputs import parse_boxes_text
from service.client.rest import DEFAULT_URL, RestClient
from service.client.results import ImageEstimate, PoseEstimate, PoseServiceError, StreamUpdate


def _header(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"give a header as NAME=VALUE, got {text!r}")
    return name.strip(), value


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from error
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def _intrinsics(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"give FX,FY,CX,CY in pixels, got {text!r}") from error
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"give 4 numbers FX,FY,CX,CY, got {text!r}")
    return values


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "images",
        nargs="+",
        type=Path,
        help="2-10 photos of one object, in view order; with --stream: a folder of frames, a video, or frame files",
    )
    parser.add_argument(
        "--stream",
        action="store_true",
        help="a capture session over gRPC (StreamPoses): the frames one at a time, each frame's status as it is "
        "answered, then every frame's poses; any number of frames up to the server's limit",
    )
    parser.add_argument(
        "--intrinsics",
        type=_intrinsics,
        default=None,
        metavar="FX,FY,CX,CY",
        help="with --stream --geometry: every frame's camera intrinsics, pixels (default: EXIF, else a 60° field of "
        "view)",
    )
    parser.add_argument("--grpc", action="store_true", help="call the gRPC API instead of REST")
    parser.add_argument("--url", default=None, help=f"REST base url (ADEN_URL; default {DEFAULT_URL})")
    parser.add_argument("--target", default=None, help=f"gRPC host:port (ADEN_TARGET; default {DEFAULT_TARGET})")
    parser.add_argument("--top-k", type=_positive(int), default=None, help="hypotheses per image (server default 5)")
    parser.add_argument(
        "--boxes", default=None, help="JSON list, one [x0, y0, x1, y1] (pixels) or null per image; or @FILE"
    )
    parser.add_argument("--timeout", type=_positive(float), default=None, help="deadline of the request, seconds")
    parser.add_argument(
        "--geometry",
        action="store_true",
        help="the photos' SIFT matches guide the ranking (the server's geometry switch; extra latency); the table "
        "then gives each photo's inlier matches with the first that its best hypothesis explains",
    )
    parser.add_argument(
        "--header", type=_header, action="append", default=[], metavar="NAME=VALUE", help="extra header / metadata"
    )
    parser.add_argument(
        "--api-key", default=None, help="sent as X-API-Key (ADEN_API_KEY), for a server that needs keys"
    )
    parser.add_argument("--json", action="store_true", help="print the answer as JSON instead of a table")
    parser.add_argument("--plot", type=Path, default=None, metavar="OUT.png", help="draw cameras and hypotheses")
    parser.add_argument(
        "--export", nargs=2, default=None, metavar=("FORMAT", "DIR"), help=f"write {' or '.join(FORMATS)} files to DIR"
    )
    parser.add_argument(
        "--ground-truth",
        type=Path,
        default=None,
        help="known poses for --plot: a transforms.json, a COLMAP text model folder, or a JSON list of "
        "{rotation, translation} (OpenCV world-to-camera), one per image",
    )
    parser.add_argument(
        "--fov", type=_positive(float), default=DEFAULT_FOV_DEG, help="assumed field of view (deg) for --export"
    )


def format_table(estimate: PoseEstimate) -> str:
    geometry = any(image.geometry_inliers is not None for image in estimate.images)
    lines = [
        f"model {estimate.model.name} ({estimate.model.preset}, {estimate.model.version}) over {estimate.transport}; "
        f"request {estimate.request_id}; {estimate.timing.total_s * 1000:.0f} ms on the server "
        f"(queue {estimate.timing.queue_s * 1000:.0f}, inference {estimate.timing.inference_s * 1000:.0f})",
        f"convention: {estimate.camera_convention}",
        "",
        # prob: the ranking's probability, which the rows descend by; disc: the discriminator's, what modes sum.
        f"{'image':<24} {'rank':>4} {'prob':>7} {'disc':>7} {'angle':>7}  {'quaternion xyzw':<31}  "
        f"{'camera centre':<24}" + ("  inliers" if geometry else ""),
    ]
    for image in estimate.images:
        for rank, h in enumerate(image.hypotheses, start=1):
            name = f"{image.index}: {image.name}" if rank == 1 else ""
            q = " ".join(f"{v:+.3f}" for v in h.quaternion_xyzw)
            c = " ".join(f"{v:+.3f}" for v in h.camera_center)
            disc = "" if h.discriminator_probability is None else f"{h.discriminator_probability:7.4f}"
            line = f"{name[:24]:<24} {rank:>4} {h.probability:7.4f} {disc:>7} {h.angle_deg:6.1f}°  {q:<31}  {c:<24}"
            if geometry and rank == 1 and image.geometry_inliers is not None:
                line += f"  {image.geometry_inliers:>7}"
            lines.append(line)
        lines += _mode_lines(image)
    if estimate.confidence is not None:
        lines += [
            "",
            f"set confidence (smallest mass within 15° of the best, photos after the first): {estimate.confidence:.4f}",
        ]
    return "\n".join(lines)


def _mode_lines(image: ImageEstimate) -> list[str]:
    """The photo's modes under its hypotheses: probability, spread, size and angle of each representative."""
    if not image.modes:
        return []
    flag = " symmetric (a far second mode of comparable mass)" if image.symmetric else ""
    mass = f"mass within 15° of the best {image.mass_within_15deg:.4f}" if image.mass_within_15deg is not None else ""
    lines = [f"{'':<24} modes: {mass}{';' if mass and flag else ''}{flag}"]
    for k, mode in enumerate(image.modes, start=1):
        lines.append(
            f"{'':<24} {'m' + str(k):>4} {'':>7} {mode.probability:7.4f} {mode.angle_deg:6.1f}°  "
            f"spread {mode.spread_deg:5.1f}°, {mode.size} hypotheses"
        )
    return lines


def load_ground_truth(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Known poses as OpenCV world-to-camera (R, t), from any of the formats `--export` writes, or JSON."""
    if not path.exists():
        raise PoseServiceError("bad_input", f"--ground-truth {path}: no such file or folder")
    try:
        if path.is_dir():
            for folder in (path, path / "sparse" / "0"):
                if (folder / "images.txt").is_file():
                    return [(f.rotation, f.translation) for f in read_colmap(folder)]
            if (path / "transforms.json").is_file():
                return [(f.rotation, f.translation) for f in read_nerfstudio(path)]
            raise PoseServiceError("bad_input", f"--ground-truth {path}: no images.txt or transforms.json inside")
        body = json.loads(path.read_text())
        if isinstance(body, dict) and "frames" in body:
            return [(f.rotation, f.translation) for f in read_nerfstudio(path)]
        poses = []
        for entry in body:
            rotation = np.asarray(entry["rotation"], dtype=np.float64).reshape(3, 3)
            poses.append((rotation, np.asarray(entry["translation"], dtype=np.float64).reshape(3)))
        return poses
    except PoseServiceError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError) as error:
        message = f"--ground-truth {path} cannot be read as poses ({type(error).__name__}: {error})"
        raise PoseServiceError("bad_input", message) from error


def _headers(args: argparse.Namespace) -> dict[str, str]:
    headers = dict(args.header)
    key = args.api_key or os.environ.get("ADEN_API_KEY")
    if key:
        headers["X-API-Key"] = key
    return headers


def format_update(update: StreamUpdate) -> str:
    """One line per answered frame of a session: index, name, status, frames held, frames changed, the message."""
    changed = ",".join(str(i) for i in update.changed_frames) or "-"
    index = f"{update.frame_index}" if update.added else f"({update.frame_index})"
    return (
        f"frame {index:>6} {update.name[:28]:<28} {update.status:<11} {update.frame_count:>4} frames  "
        f"changed {changed:<12} {update.message}"
    )


def _stream(args: argparse.Namespace) -> tuple[PoseEstimate, list[bytes]]:
    """Streams the frames, printing each one's status (to stderr under --json); returns the final poses and, for
    --plot and --export, the added frames' bytes."""
    for flag, given in (("--url", args.url), ("--boxes", args.boxes), ("--ground-truth", args.ground_truth)):
        if given:
            raise PoseServiceError("bad_input", f"{flag} does not go with --stream (a gRPC capture session)")
    out = sys.stderr if args.json else sys.stdout
    sent: dict[str, bytes] = {}

    def recorded() -> Iterator[tuple[str, bytes]]:  # the frames' bytes, kept for --plot and --export
        for name, data in frames_of(args.images):
            if args.plot or args.export:
                sent[name] = data
            yield name, data

    target = args.target or os.environ.get("ADEN_TARGET") or DEFAULT_TARGET
    last = None
    with GrpcClient(target, metadata=_headers(args)) as client:
        updates = client.stream(
            recorded(),
            top_k=args.top_k,
            geometry=args.geometry,
            intrinsics=args.intrinsics,
            timeout_s=args.timeout,
        )
        for last in updates:
            print(format_update(last), file=out, flush=True)
    if last is None or not last.estimate.images:
        raise PoseServiceError("bad_input", f"no frame of {' '.join(map(str, args.images))} was added to the session")
    return last.estimate, [sent.get(image.name, b"") for image in last.estimate.images]


def _estimate(args: argparse.Namespace) -> PoseEstimate:
    boxes = parse_boxes_text(args.boxes) if args.boxes is not None else None
    headers = _headers(args)
    request = {"boxes": boxes, "top_k": args.top_k, "timeout_s": args.timeout, "geometry": args.geometry}
    if args.grpc:
        if args.url:
            raise PoseServiceError("bad_input", "--url is for REST; with --grpc give --target HOST:PORT")
        with GrpcClient(args.target or os.environ.get("ADEN_TARGET") or DEFAULT_TARGET, metadata=headers) as client:
            return client.estimate(args.images, **request)
    if args.target:
        raise PoseServiceError("bad_input", "--target is for gRPC: add --grpc, or give --url for REST")
    with RestClient(args.url or os.environ.get("ADEN_URL") or DEFAULT_URL, headers=headers) as client:
        return client.estimate(args.images, **request)


def run(args: argparse.Namespace) -> int:
    try:
        if args.export and args.export[0] not in FORMATS:
            raise PoseServiceError("bad_input", f"--export FORMAT must be {' or '.join(FORMATS)}, got {args.export[0]}")
        truth = load_ground_truth(args.ground_truth) if args.ground_truth and not args.stream else None
        if truth is not None and len(truth) != len(args.images):
            raise PoseServiceError("bad_input", f"--ground-truth has {len(truth)} poses for {len(args.images)} images")
        if args.intrinsics is not None and not args.stream:
            raise PoseServiceError("bad_input", "--intrinsics goes with --stream (a capture session's frames)")
        if args.stream:
            estimate, data = _stream(args)
            if not args.json:
                print()  # the frames' lines above, the final poses below
        else:
            estimate = _estimate(args)
            data = [path.read_bytes() for path in args.images] if args.plot or args.export else []
        print(json.dumps(estimate.to_dict(), indent=2) if args.json else format_table(estimate))
        if args.plot:
            from service.client.plot import plot_estimate

            plot_estimate(estimate, args.plot, truth, [intrinsics_of(d) for d in data])
            print(f"plot: {args.plot}", file=sys.stderr)
        if args.export:
            fmt, directory = args.export[0], Path(args.export[1])
            export(estimate, data, fmt, directory, fov_deg=args.fov)
            print(f"{fmt} export: {directory}", file=sys.stderr)
    except PoseServiceError as error:
        print(f"aden estimate: error: {error}", file=sys.stderr)
        return 2 if error.code == "bad_input" else 1
    return 0
