"""``mshuman bench``: performance figures in one run (JSON with stable keys); ``mshuman check-task``: where a
task's optimum lies (the reference played through the task's reward, beside the passive and random baselines)."""

from __future__ import annotations

import json
import sys


def register(sub) -> None:
    p = sub.add_parser("bench", help="raw physics vs env step rate, breakdown, vector scaling, SAC throughput")
    p.add_argument("--model", default=None, help="model name (default: ms-human-700 when present, else myofullbody)")
    p.add_argument("--frame-skip", type=int, default=10, help="physics steps per control step (default 10)")
    p.add_argument("--seconds", type=float, default=3.0, help="measurement time per figure, s")
    p.add_argument("--workers", type=int, default=None, help="largest number of vector-env workers (default: cores)")
    p.add_argument("--no-sac", action="store_true", help="skip the SAC update/training figures")
    p.add_argument("--no-settings", action="store_true", help="skip the physics-settings study")
    p.add_argument("--sac-steps", type=int, default=300, help="env steps of each SAC training measurement")
    p.add_argument("--json", action="store_true", help="print the JSON report")
    p.add_argument("--out", default=None, help="also write the JSON report to this file")
    p.set_defaults(func=cmd_bench)

    c = sub.add_parser("check-task", help="reference playback reward, bandage forces / penetration, passive and "
                       "random returns: is the task's optimum walking?")
    c.add_argument("task", metavar="TASK", help="walk, exo or prosthetic (mshuman.envs.TASKS)")
    c.add_argument("--model", default=None, help="model name (default: ms-human-700 when present, else myofullbody)")
    c.add_argument("--model-dir", default=None, metavar="DIR", help="directory holding MS-Human-700.xml")
    c.add_argument("--episodes", type=int, default=3, help="episodes of each baseline (default 3; 0 skips them)")
    c.add_argument("--seed", type=int, default=0, help="seed of the first baseline episode (default 0)")
    c.add_argument("--cycles", type=float, default=1.0, help="reference cycles played back (default 1)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a task setting (dotted keys for nested ones, e.g. pid.kp.hip=1000 or exo_fit=false)")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=cmd_check_task)


def cmd_bench(args) -> int:
    from mshuman.bench.report import run_benchmarks

    report = run_benchmarks(args.model, frame_skip=args.frame_skip, seconds=args.seconds, workers=args.workers,
                            sac=not args.no_sac, settings=not args.no_settings, sac_steps=args.sac_steps,
                            progress=lambda m: print(m, file=sys.stderr, flush=True))
    text = json.dumps(report, indent=2, default=float)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    if args.json:
        print(text)
    else:
        print(f"{report['model']} (frame skip {report['frame_skip']}): raw {report['raw_steps_per_s']:.0f} steps/s, "
              f"env {report['env_steps_per_s']:.0f} steps/s, ratio {report['env_to_raw_ratio']:.3f}")
        for row in report["vector_scaling"]:
            print(f"  {row['workers']} workers: {row['env_steps_per_s']:.0f} steps/s, efficiency {row['efficiency']:.2f}")
        if "sac_env_steps_per_s" in report:
            print(f"  SAC (512, 300), UTD 1: {report['sac_env_steps_per_s']:.1f} env steps/s")
        if "recipe_training" in report:
            rt = report["recipe_training"]
            print(f"  training, {rt['n_envs']} workers, 1 update / {rt['env_steps_per_update']} env steps: "
                  f"{rt['training_env_steps_per_s']:.0f} env steps/s = {rt['training_to_envs_ratio']:.2f} x "
                  f"{rt['n_envs']} x one env's {rt['single_env_steps_per_s']:.0f} steps/s")
    return 0


def cmd_check_task(args) -> int:
    from mshuman.bench.tasks import check_task, format_report

    report = check_task(args.task, model=args.model, model_dir=args.model_dir, episodes=args.episodes,
                        seed=args.seed, cycles=args.cycles, settings=args.set)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
