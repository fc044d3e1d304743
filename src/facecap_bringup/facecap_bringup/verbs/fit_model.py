"""``facecap fit-model``: deform the generic face model onto one subject (paper section 5.1).

    facecap fit-model --scan head.ply --landmarks head_landmarks.json --out face.obj
    facecap fit-model --markers facial_motion.csv --session session.yaml --out face.obj
    facecap fit-model --markers ground_truth.npz --session session.yaml --out face.obj

With a scan (OBJ/PLY) the landmarks JSON maps model landmark names (``facecap fit-model
--list-landmarks``) to points on the scan; ``--scan-units`` says the scan's length unit. Without a
scan the subject's neutral markers are used: the first frame of a ``facial_motion.csv`` (head
frame), of a ``markers_3d.csv`` (camera frame: taken into the head frame with the session's rigid
markers) or the ``neutral_head_mm`` of a rig's ``ground_truth.npz``. Writes the model (OBJ + JSON
sidecar, head frame, metres; the ``animator`` node's ``model`` parameter) and, from markers, the
attachment (``<out stem>.attachment.json``, its ``attachment`` parameter).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.outputs import check_output

SCAN_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


class FitModelError(FacecapError):
    """fit-model inputs are missing or do not fit together."""


def add_parser(sub) -> None:
    p = sub.add_parser("fit-model", help="fit the generic face model to a scan or to the "
                                         "subject's neutral markers",
                       description=__doc__.split("\n\n")[0].split(": ", 1)[1])
    p.add_argument("--out", help="output mesh (.obj); a .json sidecar is written beside it")
    p.add_argument("--scan", help="the subject's scanned head (.obj or .ply)")
    p.add_argument("--landmarks", help="JSON {model landmark name: [x, y, z] on the scan}")
    p.add_argument("--scan-units", choices=sorted(SCAN_UNITS), default="mm",
                   help="length unit of the scan and its landmarks (default mm)")
    p.add_argument("--surface-samples", type=int, default=300,
                   help="face vertices snapped to the scan between landmarks (0: landmarks only)")
    p.add_argument("--markers", help="facial_motion.csv, markers_3d.csv or ground_truth.npz "
                                     "(without --scan)")
    p.add_argument("--session", help="session YAML of the markers (marker names and regions)")
    p.add_argument("--attachment", help="with --markers: an attachment JSON saying which model "
                                        "point each marker is (an edited automatic one): the "
                                        "avatar then takes the subject's proportions too")
    p.add_argument("--model", help="model to fit (.obj/.ply + .json); default: the generic one")
    p.add_argument("--name", default="fitted", help="name of the fitted model")
    p.add_argument("--list-landmarks", action="store_true",
                   help="print the model's landmark names and positions, and exit")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=run)


def _neutral_markers(path: Path, session) -> np.ndarray:
    """(N, 3) neutral positions in the head frame (m) of the session's markers."""
    from facecap_common.csvfiles import read_points_3d

    names = session.marker_names
    if path.suffix == ".npz":
        with np.load(path) as gt:
            if "neutral_head_mm" not in gt or "marker_names" not in gt:
                raise FitModelError(f"{path}: not a ground_truth.npz (no neutral_head_mm / "
                                    f"marker_names)")
            gt_names = [str(n) for n in gt["marker_names"]]
            neutral = gt["neutral_head_mm"] / 1000.0
        out = np.full((len(names), 3), np.nan)
        for i, n in enumerate(names):
            if n in gt_names and gt_names.index(n) < len(neutral):
                out[i] = neutral[gt_names.index(n)]
        return out
    if path.suffix != ".csv":
        raise FitModelError(f"{path}: --markers takes a .csv (facial_motion / markers_3d) or a "
                            f"ground_truth.npz")
    _, pts = read_points_3d(path, names)
    if not len(pts):
        raise FitModelError(f"{path}: no frames")
    first = pts[0]
    if path.name.startswith("markers_3d"):               # camera frame -> head frame
        rigid = session.rigid_indices()
        ok = np.isfinite(first[rigid]).all(axis=1)
        if ok.sum() < 3:
            raise FitModelError(f"{path}: frame 0 has {int(ok.sum())} rigid markers, need 3 "
                                f"to place the head frame")
        first = first - first[rigid[ok]].mean(axis=0)
    return first


def run(args) -> int:
    from facecap_animator.face_model import generic_model, load_model, read_mesh, save_model

    model = load_model(args.model) if args.model else generic_model()
    if args.list_landmarks:
        for name in sorted(model.landmarks):
            x, y, z = model.landmark(name) * 1000
            print(f"{name:22s} {x:8.1f} {y:8.1f} {z:8.1f}  mm (head frame)")
        return 0
    if not args.out:
        raise FitModelError("--out FILE.obj is required")
    out = Path(args.out)
    if out.suffix.lower() != ".obj":
        raise FitModelError(f"--out {out}: the fitted model is written as .obj (+ .json)")
    outputs = [out, out.with_suffix(".json")]
    if args.scan is None:
        outputs.append(out.with_name(out.stem + ".attachment.json"))
    for p in outputs:
        check_output(p, args.force, "fitted model")

    if args.scan is not None:
        from facecap_animator.fit import fit_to_scan

        if not args.landmarks:
            raise FitModelError("--scan needs --landmarks JSON (model landmark name -> point on "
                                "the scan; see --list-landmarks)")
        try:
            lm = json.loads(Path(args.landmarks).read_text())
        except (OSError, ValueError) as e:
            raise FitModelError(f"{args.landmarks}: cannot read landmarks JSON ({e})") from None
        if not isinstance(lm, dict) or not all(
                isinstance(v, list) and len(v) == 3 for v in lm.values()):
            raise FitModelError(f"{args.landmarks}: expected {{name: [x, y, z]}}")
        V, _ = read_mesh(args.scan)
        fitted, report = fit_to_scan(model, V, lm, scan_scale=SCAN_UNITS[args.scan_units],
                                     surface_samples=args.surface_samples, name=args.name)
        save_model(fitted, out)
        print(f"{out}: {fitted.n_vertices} vertices fitted to {args.scan} from "
              f"{report['landmarks']} landmarks (largest landmark offset "
              f"{report['residual_before_mm']:.1f} mm -> {report['residual_after_mm']:.2f} mm)")
        return 0

    from facecap_animator.fit import fit_to_markers
    from facecap_common.session import load_session

    if not args.markers or not args.session:
        raise FitModelError("give --scan (with --landmarks) or --markers with --session")
    session = load_session(args.session)
    neutral = _neutral_markers(Path(args.markers), session)
    given = None
    if args.attachment:
        from facecap_animator.attach import load_attachment

        given = load_attachment(args.attachment, model)
        if given.names != session.marker_names:
            raise FitModelError(f"--attachment {args.attachment}: its markers are not the "
                                f"session's ({args.session})")
    fitted, att, report = fit_to_markers(model, neutral, [m.region for m in session.markers],
                                         session.marker_names, attachment=given, name=args.name)
    save_model(fitted, out)
    att.save(outputs[2])
    print(f"{out}: {fitted.n_vertices} vertices fitted to {report['markers']} neutral markers "
          f"of {args.markers} (scale {report['scale']:.3f}; marker to skin "
          f"{report['distance_before_mm']:.1f} mm -> {report['distance_after_mm']:.2f} mm); "
          f"attachment {outputs[2]}")
    return 0
