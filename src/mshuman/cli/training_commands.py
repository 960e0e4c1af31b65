"""Commands of the training layer: train, eval, pack, branch, compare, demo."""

from __future__ import annotations

import json
import sys

from mshuman.actions.latent import LATENT_KINDS
from mshuman.analysis.comparison import compare_grid, write_comparison
from mshuman.analysis.demo import print_summary, run_demo
from mshuman.analysis.scorecard import evaluate_with_card, format_card
from mshuman.cli import add_model_options, print_json
from mshuman.envs import TASKS
from mshuman.errors import Interrupted, MshumanError
from mshuman.training.branch import branch_run
from mshuman.training.config import PRESETS, parse_assignments
from mshuman.training.methods import METHODS
from mshuman.training.rundir import pack_policy


def register(sub) -> None:
    p = sub.add_parser("train", help="train a policy with TSHT or a baseline (SAC, stable-baselines3)",
                       description="Train a method on a task into a run directory; --resume RUN continues a run.")
    p.add_argument("--task", default="walk", choices=list(TASKS))
    p.add_argument("--method", default="tsht", choices=list(METHODS))
    p.add_argument("--preset", default="paper", choices=list(PRESETS),
                   help="paper: the paper's settings (M = 15M, N = 20M on walk); quick: minutes on a laptop CPU; "
                        "cpu-table: Table I on the legs model at 300k + 300k; legacy: the defaults of earlier versions")
    p.add_argument("--collect-steps", type=int, default=None, metavar="M", help="first-stage env steps")
    p.add_argument("--train-steps", type=int, default=None, metavar="N", help="second-stage env steps")
    p.add_argument("--latent-dim", type=int, default=None, metavar="D", help="latent dimension d (paper: 50)")
    p.add_argument("--latent", default=None, choices=list(LATENT_KINDS), help="tsht's encoder-decoder")
    p.add_argument("--algo", default=None, help="learning algorithm of every stage: sac (the preset's) or tqc "
                   "(sb3-contrib's TQC; tqc.* settings, docs/training.md)")
    add_model_options(p, variant=False)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--n-envs", type=int, default=None, metavar="K", help="parallel environments")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="processes stepping the --n-envs envs (vec_env workers; default one per CPU core); speed only")
    p.add_argument("--device", default=None, help="torch device: auto | cpu | cuda")
    p.add_argument("--backend", default=None, choices=["cpu", "warp"],
                   help="physics of the training envs: cpu (MuJoCo, the preset's worker processes) or warp "
                        "(--n-envs worlds batched on MuJoCo Warp; Walk only; docs/gpu.md)")
    p.add_argument("--warp-device", default=None, help="Warp device of --backend warp: cuda (default) | cuda:N | cpu")
    p.add_argument("--train-freq", type=int, default=None, help="env steps between SAC updates")
    p.add_argument("--gradient-steps", type=int, default=None, help="gradient steps per update")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any config field, dotted for nested ones (sac.batch_size=128, env_kwargs.max_cycles=3)")
    p.add_argument("--out", default=None, metavar="RUN", help="run directory (must be empty or new)")
    p.add_argument("--resume", default=None, metavar="RUN", help="continue the run in RUN from its last checkpoint")
    p.add_argument("--time-limit", default=None, metavar="T",
                   help="stop this session at a checkpoint once T of wall time has passed (3600, 90m, 2.5h; "
                        "also with --resume), to be continued with --resume")
    p.add_argument("--force", action="store_true", help="replace a previous run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print metrics.json when done")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="the walking score card of a trained run beside the passive and random bodies",
                       description="Deterministic episodes of a run's policy, the passive and the random body on the "
                       "same episode seeds (never the run's own evaluation episodes), under the run's task settings "
                       "and with the fall test only: returns, seconds upright, distance, speed, complete gait cycles, "
                       "stride, cadence, joint-angle errors and trunk tilt against the reference.")
    p.add_argument("run", metavar="RUN")
    p.add_argument("--episodes", type=int, default=10, help="episodes per policy and setting (default 10)")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode (the next ones count up)")
    p.add_argument("--seconds", type=float, default=20.0, metavar="T",
                   help="episode length of the fall-test-only setting, s (default 20)")
    p.add_argument("--stage", default=None, help="stage to evaluate (collect | train; default the last)")
    p.add_argument("--best", action="store_true", help="the stage's best-evaluated policy instead of its final one")
    p.add_argument("--video", default=None, metavar="OUT.mp4",
                   help="MP4 of the policy's episodes under the run's task settings (25 fps of simulated time)")
    p.add_argument("--muscles", action="store_true", help="draw the muscle paths in the video (slow without a GPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the whole result, the card under 'scorecard'")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("pack", help="copy one trained policy of a run (no replay buffer) into a small run directory",
                       description="Copy the config, evaluations and one stage's representation, model and "
                       "observation statistics of RUN into OUT, which mshuman eval and analyze load.")
    p.add_argument("run", metavar="RUN")
    p.add_argument("--out", required=True, metavar="OUT", help="new directory")
    p.add_argument("--stage", default=None, help="stage to pack (collect | train; default the last with a model)")
    p.add_argument("--best", action="store_true", help="the stage's best-evaluated policy instead of its final one")
    p.add_argument("--actor-only", action="store_true", help="zero the critics and optimizer moments (a file "
                   "about the actor's size: evaluates and analyses the same, cannot continue training)")
    p.set_defaults(func=cmd_pack)

    p = sub.add_parser("branch", help="a new run from another's finished first stage, its second stage under other "
                       "settings", description="Copy RUN's first stage, evaluations and recording into OUT with the "
                       "--set changes (method, train_steps, latent.*, record.*, handover.* only); then "
                       "`mshuman train --resume OUT` fits the latent and trains the second stage.")
    p.add_argument("run", metavar="RUN")
    p.add_argument("--out", required=True, metavar="OUT", help="new directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a second-stage setting: method, train_steps, latent.*, record.*, handover.*")
    p.set_defaults(func=cmd_branch)

    p = sub.add_parser("compare", help="run the task x method grid and write the paper-style table and curves")
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--preset", default="quick", choices=list(PRESETS))
    p.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0 .. K-1 per task and method")
    p.add_argument("--collect-steps", type=int, default=None, metavar="M")
    p.add_argument("--train-steps", type=int, default=None, metavar="N")
    p.add_argument("--jobs", type=int, default=None,
                   help="runs at a time (default: one per CPU core; with --executor ray and no --address, the local "
                        "Ray instance's size)")
    add_model_options(p, variant=False)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every run")
    p.add_argument("--device", default=None, help="torch device of every run: auto | cpu | cuda")
    p.add_argument("--executor", default="process", choices=["process", "ray"],
                   help="where the runs run: process: processes on this machine; ray: one Ray task per run "
                        "(pip install \"mshuman[ray]\")")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster to run on (HEAD:6379, auto, ray://HEAD:10001); default: a local Ray instance")
    p.add_argument("--num-cpus", type=float, default=None, metavar="C",
                   help="CPUs Ray reserves per run (default: its env worker processes, at least 1)")
    p.add_argument("--num-gpus", type=float, default=None, metavar="G",
                   help="GPUs Ray reserves per run (default: 1 with --device cuda, else 0; 0.5 shares a GPU)")
    p.add_argument("--runtime-env", default=None, metavar="JSON",
                   help='Ray runtime_env of the runs, e.g. \'{"env_vars": {"MSHUMAN_HOME": "/shared/models"}}\'')
    p.add_argument("--out", required=True, metavar="DIR",
                   help="comparison directory (with --address: on a file system every Ray node shares)")
    p.add_argument("--force", action="store_true", help="redo every run of a previous comparison in DIR")
    p.add_argument("--runs", nargs="+", default=None, metavar="RUN",
                   help="only tabulate and plot these existing run directories (from mshuman train) into --out")
    p.add_argument("--time-limit", default=None, metavar="T", help="stop every run at a checkpoint once T of wall "
                   "time (3600, 90m, 2.5h) has passed since the grid started; the same command continues them")
    p.add_argument("--card-episodes", type=int, default=0, metavar="N",
                   help="also the walking score card (fall test only, N fresh episodes from seed 7) of each finished "
                        "run's best policy: seconds upright and gait cycles per cell of table.json (default 0: none)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("demo", help="a short TSHT run on Walk, its evaluation, plots and a video in ./mshuman-demo")
    p.add_argument("--out", default="mshuman-demo", metavar="DIR")
    add_model_options(p, variant=False)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (quick preset)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)


def parse_duration(text: str, what: str) -> float:
    """Seconds of a duration written ``3600``, ``3600s``, ``90m`` or ``2.5h``."""
    t = str(text).strip().lower()
    scale = {"s": 1.0, "m": 60.0, "h": 3600.0}.get(t[-1:])
    try:
        seconds = float(t[:-1] if scale else t) * (scale or 1.0)
    except ValueError:
        seconds = float("nan")
    if not (0 < seconds < float("inf")):
        raise MshumanError(f"{what} {text!r} is not a positive duration; write seconds (3600) or 90m, 2.5h")
    return seconds


def _overrides(args) -> dict:
    """The run settings the command line gives, typed: its own options (``--seed 3``: ``{"seed": 3}``) and the
    ``--set KEY=VALUE`` items, parsed once. An option and a ``--set`` that name one setting with two values
    are refused."""
    explicit = parse_assignments(list(args.set))
    options = {}
    for opt, key in (("collect_steps", "collect_steps"), ("train_steps", "train_steps"),
                     ("latent_dim", "latent.dim"), ("latent", "latent.kind"), ("algo", "algo"), ("seed", "seed"),
                     ("n_envs", "n_envs"), ("workers", "n_workers"), ("device", "device"), ("train_freq", "sac.train_freq"),
                     ("gradient_steps", "sac.gradient_steps"), ("model", "model"), ("model_file", "model_file"),
                     ("model_dir", "model_dir")):
        value = getattr(args, opt, None)
        if value is not None:
            options[key] = value
    backend = getattr(args, "backend", None)
    if backend in ("cpu", "warp") and "vec_env" in explicit and (explicit["vec_env"] == "warp") != (backend == "warp"):
        raise MshumanError(f"--backend {backend} and --set vec_env={explicit['vec_env']} disagree; give one of them "
                           "(--backend warp is vec_env=warp, --backend cpu one of dummy, subproc, workers)")
    if backend == "warp":
        options["vec_env"] = "warp"
    if getattr(args, "warp_device", None) is not None:
        if backend != "warp":
            raise MshumanError("--warp-device applies to --backend warp only; add --backend warp")
        options["warp_device"] = args.warp_device
    if getattr(args, "train_freq", None) is not None or getattr(args, "gradient_steps", None) is not None:
        options["sac.env_steps_per_update"] = None  # the explicit SB3 schedule replaces the per-env-step one
    clash = sorted(k for k in options if k in explicit and explicit[k] != options[k])
    if clash:
        raise MshumanError(f"{clash[0]} is given as an option ({options[clash[0]]!r}) and with --set "
                           f"({explicit[clash[0]]!r}); give it once")
    return {**options, **explicit}


def cmd_train(args) -> int:
    from mshuman.training import apply_overrides, preset, resume, train

    limit = parse_duration(args.time_limit, "--time-limit") if args.time_limit is not None else None
    run = args.resume or args.out
    try:
        if args.resume:
            if args.out or args.force or _overrides(args):
                raise MshumanError("--resume RUN continues RUN with its saved config; give no --out, --force or "
                                   "options (--time-limit is allowed)")
            metrics = resume(args.resume, progress=not args.no_progress, time_limit_s=limit)
        else:
            if not args.out:
                raise MshumanError("give --out RUN (a new or empty directory), or --resume RUN")
            config = apply_overrides(preset(args.preset, args.task, args.method), _overrides(args))
            metrics = train(config, args.out, force=args.force, progress=not args.no_progress, time_limit_s=limit)
    except KeyboardInterrupt as exc:  # before the run's own Ctrl-C handling began (start-up): say what exists
        if isinstance(exc, Interrupted):
            raise
        from pathlib import Path

        if args.resume:
            raise Interrupted(f"interrupted (Ctrl-C) while resuming; {run} is as its last checkpoint left it; "
                              f"continue with: mshuman train --resume {run}") from None
        if (Path(run) / "config.json").is_file():
            raise Interrupted(f"interrupted (Ctrl-C) while starting; {run} holds no trained steps yet; continue "
                              f"with: mshuman train --resume {run}") from None
        raise Interrupted("interrupted (Ctrl-C) before the run was created; nothing was written; run the same "
                          "command again") from None
    if args.json:
        print_json(metrics)
    elif metrics.get("stopped"):
        best = metrics["max_eval_return"]
        how = "at the time limit" if metrics["stopped"] == "time limit" else "by Ctrl-C"
        print(f"{metrics['method']} on {metrics['task']} ({metrics['model']}): stopped {how} at a checkpoint "
              f"after {metrics['wall_time_s']:.0f} s of training, best eval return so far "
              f"{'none yet' if best is None else f'{best:.2f}'}; continue with: mshuman train --resume {run}")
    else:
        print(f"{metrics['method']} on {metrics['task']} ({metrics['model']}): max eval return "
              f"{metrics['max_eval_return']:.2f}, final {metrics['final_eval_return']:.2f}, {metrics['env_steps']} env "
              f"steps in {metrics['wall_time_s']:.0f} s ({metrics['env_steps_per_s']:.1f} steps/s); run in {run}")
    return 130 if metrics.get("stopped") == "interrupt" else 0  # 128 + SIGINT, as an interrupted command


def cmd_eval(args) -> int:
    res = evaluate_with_card(args.run, episodes=args.episodes, seed=args.seed, seconds=args.seconds,
                             stage=args.stage, best=args.best, video=args.video, muscles=args.muscles,
                             progress=not args.no_progress)
    if args.json:
        print_json(res)
        return 0
    print(f"{res['method']} on {res['task']} ({res['model']}): {res['policy_source']}")
    print(f"  stage {res['stage']}, {res['episodes']} episodes under the run's task settings:")
    for k, (r, n, e) in enumerate(zip(res["returns"], res["lengths"], res["tracking_rms"])):
        print(f"  episode {k}: return {r:8.2f}  length {n:5d} steps  tracking rms {e:.3f} rad")
    print(f"  mean return {res['return_mean']:.2f} ± {res['return_std']:.2f}, mean length {res['length_mean']:.0f}")
    print("  the same episodes (task settings, seeds) without a trained policy:")
    for name, b in res["baselines"].items():
        print(f"  {name:>8}: mean return {b['return_mean']:.2f} ± {b['return_std']:.2f}, mean length "
              f"{b['length_mean']:.0f}")
    print("\n".join(format_card(res["scorecard"])))
    if res.get("video"):
        print(f"  video: {res['video']}")
    return 0


def cmd_pack(args) -> int:
    out = pack_policy(args.run, args.out, stage=args.stage, best=args.best, actor_only=args.actor_only)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"packed the policy of {args.run} into {out} ({size / 1e6:.1f} MB)")
    return 0


def cmd_branch(args) -> int:
    out = branch_run(args.run, args.out, list(args.set))
    print(f"{out}: {args.run}'s first stage, ready for its second; continue with: mshuman train --resume {out}")
    return 0


def cmd_compare(args) -> int:
    if args.runs:
        result = write_comparison(args.runs, args.out, card_episodes=args.card_episodes)
        if args.json:
            print_json(result)
        else:
            with open(result["table_md"]) as f:
                print(f.read())
            print(f"table: {result['table_md']}, {result['table_csv']}\nlearning curves: {result['learning_curves']}")
        return 0

    time_limit = parse_duration(args.time_limit, "--time-limit") if args.time_limit else None
    sets = {k: v for k, v in _overrides(args).items() if k not in ("model", "model_file", "model_dir")}
    model_options = {"model": args.model, "model_file": args.model_file, "model_dir": args.model_dir}
    runtime_env = None
    if args.runtime_env:
        try:
            runtime_env = json.loads(args.runtime_env)
        except ValueError as exc:
            raise MshumanError(f"--runtime-env is not JSON ({exc}); give e.g. '{{\"env_vars\": {{\"K\": \"V\"}}}}'")
        if not isinstance(runtime_env, dict):
            raise MshumanError("--runtime-env must be a JSON object (Ray's runtime_env dict)")
    try:
        result = compare_grid([t.strip() for t in args.tasks.split(",") if t.strip()],
                              [m.strip() for m in args.methods.split(",") if m.strip()], list(range(args.seeds)),
                              args.out, preset_name=args.preset, overrides=sets, model_options=model_options,
                              jobs=args.jobs, force=args.force, executor=args.executor, address=args.address,
                              num_cpus=args.num_cpus, num_gpus=args.num_gpus, runtime_env=runtime_env,
                              card_episodes=args.card_episodes, time_limit_s=time_limit)
    except KeyboardInterrupt:
        from mshuman.errors import Interrupted

        raise Interrupted(f"interrupted; the finished runs are kept in {args.out}/runs and each unfinished one "
                          "stopped at its last checkpoint; run the same mshuman compare command again to continue "
                          "(without --force)") from None
    if args.json:
        print_json(result)
    else:
        if result.get("table_md"):
            with open(result["table_md"]) as f:
                print(f.read())
            print(f"table: {result['table_md']}, {result['table_csv']}\nlearning curves: {result['learning_curves']}")
        if result["failed"]:
            print(f"failed runs: {', '.join(result['failed'])} (see their error.txt)", file=sys.stderr)
        if result.get("stopped"):
            print(f"stopped at the time limit: {', '.join(result['stopped'])}; run the same command again to "
                  "continue them", file=sys.stderr)
    return 1 if result["failed"] else 0


def cmd_demo(args) -> int:
    try:
        summary = run_demo(args.out, model=args.model, model_dir=args.model_dir, model_file=args.model_file,
                           overrides=args.set, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"mshuman demo: interrupted; the training run so far is in {args.out}/run (checkpointed). Run the "
              f"same mshuman demo command again to continue it", file=sys.stderr)
        return 130
    if args.json:
        print_json(summary)
    else:
        print_summary(summary)
    return 0
