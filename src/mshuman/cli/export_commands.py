"""Command of the export layer: export (a model as an OpenSim .osim file)."""

from __future__ import annotations

import sys
import time

from mshuman.cli import add_model_options, load_from_args, print_json


def register(sub) -> None:
    p = sub.add_parser("export", help="write the model for another tool (OpenSim .osim)")
    add_model_options(p)
    p.add_argument("--format", required=True, choices=["osim"], help="osim: OpenSim 4 model file")
    p.add_argument("--out", required=True, metavar="MODEL.osim", help="file to write")
    p.add_argument("--muscle", default="millard", choices=["millard", "degroote"],
                   help="OpenSim muscle: Millard2012EquilibriumMuscle (default) or DeGrooteFregly2016Muscle")
    p.add_argument("--copy-meshes", action="store_true",
                   help="copy the mesh files into Geometry/ next to the .osim instead of absolute paths")
    p.add_argument("--cylinder-length", type=float, default=None, metavar="M",
                   help="length of every WrapCylinder, m (default: max(geom length, 0.5))")
    p.add_argument("--no-joint-springs", action="store_true",
                   help="leave out MuJoCo's joint stiffness and damping (faster OpenSim forward simulation)")
    p.add_argument("--check", action="store_true", help="load the written file with opensim and initSystem()")
    p.add_argument("--verify", type=int, default=0, metavar="POSES",
                   help="compare with MuJoCo at this many random poses: masses, body origins, muscle "
                        "lengths, leg moment arms")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from mshuman.export import OsimExportOptions, export_osim
    from mshuman.export.osim import require_opensim

    options = OsimExportOptions(muscle=args.muscle, copy_meshes=args.copy_meshes,
                                cylinder_length=args.cylinder_length, joint_springs=not args.no_joint_springs)
    osim = require_opensim()
    osim.Logger.setLevelString("warn")
    loaded = load_from_args(args)
    report = export_osim(loaded, args.out, options, progress=not args.json)
    result = report.to_dict()
    if args.check:
        t0 = time.perf_counter()
        osim.Model(str(report.path)).initSystem()
        result["check"] = {"initSystem": "ok", "seconds": time.perf_counter() - t0}
    if args.verify:
        from mshuman.export.verify import verify_osim

        result["verify"] = verify_osim(loaded.model, report.path, poses=args.verify, progress=not args.json)
    if args.json:
        print_json(result)
        return 0
    c = report.counts
    print(f"wrote {report.path} ({report.seconds:.1f} s): {c['bodies']} bodies, {c['coordinates']} coordinates "
          f"({c['folded_joints']} joints folded into CustomJoints, {c['coupler_constraints']} couplers), "
          f"{c['muscles']} {report.muscle} muscles, {c['wrap_objects']} wrap objects, {c['meshes']} meshes")
    for note in report.left_out:
        print(f"  not exported: {note}")
    if "check" in result:
        print(f"  opensim.Model(...).initSystem(): ok ({result['check']['seconds']:.1f} s)")
    if "verify" in result:
        _print_verify(result["verify"])
    return 0


def _print_verify(v: dict) -> None:
    m, o = v["mass"], v["body_origins"]
    print(f"  verification at {v['poses']} random poses ({v['seconds']:.1f} s):")
    print(f"    mass: MuJoCo {m['total_mujoco_kg']:.4f} kg, OpenSim {m['total_opensim_kg']:.4f} kg, "
          f"largest body difference {m['max_body_difference_kg']:.2e} kg")
    print(f"    body origins: max error {o['max_error_m']:.2e} m over {o['bodies']} bodies; orientations "
          f"{v['body_orientations']['max_error_rad']:.2e} rad")
    for key, label in (("lengths_unwrapped", "muscles without wrapping"), ("lengths_wrapped", "wrapped muscles")):
        s = v[key]
        if s.get("n"):
            print(f"    lengths, {label}: median {s['median_mm']:.4f} mm, 95th percentile {s['p95_mm']:.3f} mm, "
                  f"max {s['max_mm']:.3f} mm ({s['n']} samples)")
    worst = v["lengths_wrapped"].get("worst")
    if worst:
        print(f"    worst wrapped muscle: {worst['muscle']} ({worst['max_mm']:.1f} mm)")
    for s in v["moment_arms"]:
        print(f"    moment arm {s['muscle']:>12s} about {s['coordinate']:<14s} error {100 * s['error']:5.1f} % "
              f"of peak {s['peak_mujoco_mm']:.1f} mm")
    sys.stdout.flush()
