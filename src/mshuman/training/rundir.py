"""The run directory: one place for everything a run writes, written so that a kill loses nothing.

Layout (``RUN`` is ``mshuman train --out RUN``)::

    RUN/
      config.json             the resolved TrainConfig (``--resume`` reads it)
      progress.json           steps done (stages, record, fit), evaluations, timers, sessions
      metrics.json            summary (max_eval_return, final_eval_return, env_steps, wall_time_s, ...)
      eval.csv, eval.json     periodic deterministic evaluations (env_steps is the run's global step)
      train.log               one line per event (stage start, evaluation, checkpoint, resume)
      activations.npz         recorded excitations/activations of the first stage's rollouts (compressed)
      latent/                 the fitted encoder-decoder (two-stage methods)
      <stage>/                one per SAC stage: ``collect`` and ``train`` (e2e: ``train`` only)
        representation/       the stage's action representation (load_representation)
        model.zip             final SB3 model of the stage
        vecnormalize.pkl      its observation statistics (SB3 VecNormalize; runs with normalize_obs)
        best/                 the stage's best-evaluated policy: model.zip, vecnormalize.pkl, best.json
        checkpoints/          while the stage runs: the latest checkpoint step_<n>/{model.zip, vecnormalize.pkl,
                              state.json}, latest.json pointing at it, and replay/ (the replay buffer, saved
                              incrementally: mshuman.training.replay); removed when the stage completes
        monitor/              SB3 Monitor CSVs, one per env and session (env0.session1.monitor.csv)
        tb/                   TensorBoard event files (SB3 logger + eval/*)

Every file is written to a temporary name and moved into place with ``os.replace``; a checkpoint becomes
current only when ``latest.json`` (written last) points at it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import io as _io
import math
import os
import shutil
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from mshuman.errors import MshumanError
from mshuman.io import DAMAGED_HINT, atomic_path, read_json, write_json_atomic, write_text_atomic
from mshuman.training.methods import METHODS
from mshuman.training.replay import ReplayStore

TIMER_KEYS = ("simulation", "updates", "evaluation", "checkpoints", "recording", "latent_fit")  # progress.json timers
EVAL_FIELDS = ("env_steps", "stage", "stage_steps", "return_mean", "return_std", "return_min", "return_max",
               "length_mean", "tracking_rms_mean", "diverged", "wall_time_s")
RUN_FILES = ("config.json", "progress.json")
LOCK_FILE = "run.lock"  # held (flock) by the process writing the run


class RunDirectory:
    """Paths and atomic I/O of one run directory (module docstring)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock = None  # the open lock file of a writer (create/open with lock=True)
        self._fallbacks_said: set[tuple[str, str, str]] = set()  # checkpoint fallbacks already reported

    # ---- opening --------------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, force: bool = False) -> RunDirectory:
        """A new run in ``path``, locked for this process (:meth:`lock`): refuses a non-empty directory unless
        ``force`` (which then removes a previous run there; a non-empty directory that is not a run is never
        removed), and a directory another process is writing."""
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise MshumanError(f"{path} exists and is not a directory; give another --out")
        existing = path.is_dir() and any(c.name != LOCK_FILE for c in path.iterdir())
        if existing and not force:
            raise MshumanError(f"{path} is not empty; continue that run with `mshuman train --resume {path}`, "
                               "overwrite it with --force, or give another --out")
        if existing and not (path / "config.json").is_file():
            raise MshumanError(f"{path} is not empty and is not an mshuman run (no config.json); --force only "
                               "replaces runs; give another --out")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MshumanError(f"cannot create the run directory {path}: {exc.strerror}; give another --out") from exc
        run = cls(path)
        run.lock()
        if existing:
            for child in path.iterdir():
                if child.name != LOCK_FILE:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
        return run

    @classmethod
    def open(cls, path: str | Path, lock: bool = False) -> RunDirectory:
        """An existing run (``config.json`` must be there); ``lock``: as its writer (``--resume``)."""
        path = Path(path)
        if not (path / "config.json").is_file():
            raise MshumanError(f"{path} is not an mshuman run directory (no config.json); give the --out of "
                               "`mshuman train`")
        run = cls(path)
        if lock:
            run.lock()
        return run

    def lock(self) -> None:
        """Become the run's only writer: an exclusive ``flock`` on ``run.lock`` held until this process ends
        (a killed process releases it). Another live writer is refused with its pid."""
        try:
            import fcntl
        except ImportError:  # no flock on this platform: one writer is the user's care
            return
        f = open(self.path / LOCK_FILE, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            f.close()
            if holder == str(os.getpid()):  # this process writes it already (another handle of the same run)
                return
            raise MshumanError(f"{self.path} is being written by process {holder} (a run training now); wait for it "
                               "to finish or stop it, then --resume") from None
        except OSError:  # a file system without locks (some network mounts): go on unlocked
            return
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._lock = f

    def unlock(self) -> None:
        """Give up the writer's lock (the run is done; a process that ends gives it up anyway)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    # ---- files ------------------------------------------------------------------------------------------
    def config(self):
        """The run's :class:`~mshuman.training.config.TrainConfig`; a relative ``prior`` (a packed policy's) is
        the path from this directory."""
        from mshuman.training.config import TrainConfig

        config = TrainConfig.load(self.path / "config.json")
        if config.prior and not Path(config.prior).is_absolute():
            config.prior = str(self.path / config.prior)
        return config

    def stage_dir(self, stage: str) -> Path:
        return self.path / stage

    @property
    def latent_dir(self) -> Path:
        return self.path / "latent"

    @property
    def activations_file(self) -> Path:
        return self.path / "activations.npz"

    def read_json(self, name: str, default=None):
        """The run's file ``name`` (None's ``default`` when absent), checked field by field where
        :data:`SCHEMAS` knows it."""
        p = self.path / name
        if not p.is_file():
            return default
        return read_run_file(p)

    def write_json(self, name: str, obj) -> Path:
        return write_json_atomic(self.path / name, obj)

    def read_progress(self) -> RunProgress | None:
        """``progress.json`` (checked field by field), None when the run has none yet."""
        d = self.read_json("progress.json")
        return None if d is None else RunProgress.from_dict(d)

    def write_progress(self, progress: RunProgress) -> Path:
        return self.write_json("progress.json", progress.to_dict())

    def log(self, line: str) -> None:
        with open(self.path / "train.log", "a") as f:
            f.write(line.rstrip() + "\n")

    def write_evals(self, rows: list[dict]) -> None:
        """``eval.csv`` and ``eval.json`` from all evaluation rows (rewritten atomically)."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=EVAL_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
        write_text_atomic(self.path / "eval.csv", buf.getvalue())
        self.write_json("eval.json", rows)

    def read_evals(self) -> list[dict]:
        return self.read_json("eval.json", [])

    # ---- checkpoints --------------------------------------------------------------------------------
    def checkpoint_root(self, stage: str) -> Path:
        return self.stage_dir(stage) / "checkpoints"

    def latest_checkpoint(self, stage: str) -> Path | None:
        """Directory of the stage's current checkpoint (the one ``latest.json`` names), or None if it has none.

        A pointer that is missing, or names a checkpoint whose model or state is gone, falls back to the newest
        intact ``step_*`` checkpoint and says so (once, in train.log and on stderr); a pointer naming a
        checkpoint when none is intact is an error, not a fresh start. A damaged pointer is an error."""
        root = self.checkpoint_root(stage)
        pointer = root / "latest.json"
        named = None
        if pointer.is_file():
            entry = read_json(pointer, dict)
            if not isinstance(entry.get("dir"), str):
                raise MshumanError(f"{pointer}: names no checkpoint directory; {DAMAGED_HINT}")
            named = root / entry["dir"]
            if _intact(named):
                return named
        found = [d for d in sorted(root.glob("step_*"), reverse=True) if _intact(d)] if root.is_dir() else []
        found = [d for d in found if _reads_back(d)][:1]
        if not found:
            if named is not None:
                raise MshumanError(f"{pointer} names {named.name}, which lacks its model.zip or state.json, and no "
                                   f"other checkpoint of the {stage} stage is intact; {DAMAGED_HINT}")
            return None
        chosen = found[0]
        said = (stage, chosen.name, named.name if named is not None else "")
        if said not in self._fallbacks_said:
            self._fallbacks_said.add(said)
            why = "is missing" if named is None else f"names {named.name}, which is incomplete"
            note = (f"{pointer} {why}: using the newest intact checkpoint of the {stage} stage, {chosen.name}")
            self.log(note)
            print(f"mshuman: {note}", file=sys.stderr)
        return chosen

    def replay_store(self, stage: str) -> ReplayStore:
        """The stage's incremental replay-buffer files (``checkpoints/replay/``, :mod:`mshuman.training.replay`)."""
        return ReplayStore(self.checkpoint_root(stage) / "replay")

    def save_checkpoint(self, stage: str, step: int, model, state: dict, keep: int = 1, save_extra=None,
                        replay_upto: int = -1, replay: bool = True) -> tuple[Path, int]:
        """Model, the replay rows added since the last checkpoint, ``save_extra(dir)``'s files (the observation
        statistics) and ``state`` (plus ``replay_seq``) into ``checkpoints/step_<step>/``, then point
        ``latest.json`` at it and remove older checkpoints (keeping ``keep``). ``replay_upto``: the replay file
        the previous checkpoint holds (-1: none); ``replay`` False: an on-policy model, no replay buffer (the
        replay file is then -1). Returns the checkpoint's directory and replay file."""
        root = self.checkpoint_root(stage)
        d = root / f"step_{step:012d}"
        d.mkdir(parents=True, exist_ok=True)
        if save_extra is not None:
            save_extra(d)
        save_model_atomic(model, d / "model.zip")
        rows = int(model.num_timesteps) // int(model.n_envs)  # SB3 adds one row of n_envs transitions per step
        seq = self.replay_store(stage).save(model.replay_buffer, rows, replay_upto) if replay else -1
        state = {**state, "replay_seq": seq}
        write_json_atomic(d / "state.json", state)
        verify_checkpoint(d)  # the previous checkpoint stays the latest until this one reads back whole
        write_json_atomic(root / "latest.json", {"dir": d.name, "step": step})
        old = sorted(p for p in root.glob("step_*") if p.is_dir() and p != d)
        for p in old[: max(0, len(old) - (keep - 1))]:
            shutil.rmtree(p, ignore_errors=True)
        return d, state["replay_seq"]

    def best_dir(self, stage: str) -> Path:
        """The stage's best policy by evaluation return (``<stage>/best/``: model.zip, vecnormalize.pkl, best.json)."""
        return self.stage_dir(stage) / "best"

    def save_best(self, stage: str, model, info: dict, save_extra=None) -> Path:
        """``model`` as the stage's best policy, with ``info`` (its evaluation) in ``best.json``, written last."""
        d = self.best_dir(stage)
        d.mkdir(parents=True, exist_ok=True)
        if save_extra is not None:
            save_extra(d)
        save_model_atomic(model, d / "model.zip")
        write_json_atomic(d / "best.json", info)
        return d

    def save_model(self, stage: str, model) -> Path:
        d = self.stage_dir(stage)
        save_model_atomic(model, d / "model.zip")
        return d / "model.zip"

    def drop_checkpoints(self, stage: str) -> None:
        """Remove the stage's checkpoints and replay files (the stage has finished; its model is saved)."""
        shutil.rmtree(self.checkpoint_root(stage), ignore_errors=True)

    def policy_file(self, stage: str | None = None, best: bool = False) -> tuple[str, Path]:
        """(stage, model file) of the policy to load: the stage's final model, else its latest checkpoint (with
        ``best``: the stage's best-evaluated policy); with ``stage`` None, the last stage of the method that has
        one."""
        config = self.config()
        names = [s.name for s in METHODS[config.method].stages]
        if stage is not None and stage not in names:
            raise MshumanError(f"method {config.method} has stages {', '.join(names)}, not {stage!r}")
        try:
            progress = self.read_progress()
        except MshumanError:
            progress = None  # the files below still say what there is
        # a packed policy (mshuman pack) holds the stages it was packed with only: the others are left out on purpose
        packed = (self.path / "packed.json").is_file()
        done = set(progress.done) if progress is not None and not packed else set()
        for name in ([stage] if stage else list(reversed(names))):
            if best:
                if (self.best_dir(name) / "best.json").is_file():
                    return name, self.best_dir(name) / "model.zip"
                if self.best_dir(name).is_dir() and f"stage:{name}" in done:
                    raise MshumanError(f"{self.best_dir(name) / 'best.json'} is missing from the finished {name} "
                                       "stage's best policy; restore it from a copy of the run, or give --stage to "
                                       "load another stage's")
                continue
            final = self.stage_dir(name) / "model.zip"
            if final.is_file():
                return name, final
            if f"stage:{name}" in done:  # never another stage's policy in its place without a word
                raise MshumanError(f"{final} is missing, though the {name} stage finished; restore it from a copy "
                                   "of the run, or give --best (its best policy) or --stage to load another")
            ckpt = self.latest_checkpoint(name)
            if ckpt is not None:
                return name, ckpt / "model.zip"
        if best:
            raise MshumanError(f"{self.path} holds no best policy in {stage or ', '.join(names)} (runs of mshuman "
                               "before 0.2 kept none); drop --best to load the final model or latest checkpoint")
        raise MshumanError(f"{self.path} holds no trained policy yet (no model.zip or checkpoint in "
                           f"{', '.join(names)}); train first or --resume the run")


PACK_FILES = ("config.json", "metrics.json", "progress.json", "eval.json", "eval.csv")


def pack_policy(run_dir: str | Path, out: str | Path, stage: str | None = None, best: bool = False,
                actor_only: bool = False) -> Path:
    """Copy what one trained policy needs into the new directory ``out``: the run's config, metrics and
    evaluations, and the stage's representation, model (its final one, else its latest checkpoint, written as
    the stage's ``model.zip``) and observation statistics, without replay buffer, monitors or TensorBoard
    files. ``out`` is itself a run directory that ``mshuman eval`` and ``mshuman analyze`` load; ``packed.json``
    says where it came from. ``actor_only``: the critics, their targets and the optimizers' moments are
    zeroed (:func:`actor_only_model`), so the file compresses to about the actor's size; it evaluates and
    analyses as the full one (the actor alone acts) but cannot continue training. Returns ``out``."""
    run = RunDirectory.open(run_dir)
    name, model_file = run.policy_file(stage, best=best)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise MshumanError(f"{out} exists and is not an empty directory; give a new --out")
    created = not out.exists()
    try:
        _pack_into(run, name, model_file, out, best, actor_only)
    except BaseException:  # a full disk or a kill: no half-made policy; only what this call made goes
        if created:
            shutil.rmtree(out, ignore_errors=True)
        else:
            for child in list(out.iterdir()):
                shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink(missing_ok=True)
        raise
    return out


def _pack_into(run: RunDirectory, name: str, model_file: Path, out: Path, best: bool, actor_only: bool) -> None:
    src_stage = run.stage_dir(name)
    dst_stage = out / name
    dst_stage.mkdir(parents=True, exist_ok=True)
    for f in PACK_FILES:
        if (run.path / f).is_file():
            shutil.copy2(run.path / f, out / f)
    shutil.copytree(src_stage / "representation", dst_stage / "representation")
    if actor_only:
        actor_only_model(model_file, dst_stage / "model.zip")
    else:
        shutil.copy2(model_file, dst_stage / "model.zip")
    from mshuman.training.sac import NORMALIZER_FILE

    if (model_file.parent / NORMALIZER_FILE).is_file():
        shutil.copy2(model_file.parent / NORMALIZER_FILE, dst_stage / NORMALIZER_FILE)
    step = None
    if (model_file.parent / "state.json").is_file():  # a checkpoint
        step = read_json(model_file.parent / "state.json", dict).get("step")
    elif (model_file.parent / "best.json").is_file():  # the best-evaluated policy
        step = read_json(model_file.parent / "best.json", dict).get("stage_steps")
    packed = {"from": str(run.path), "stage": name, "model": str(model_file), "stage_steps": step,
              "best": bool(best), "actor_only": bool(actor_only)}
    config = run.config()
    if config.prior:  # the pack names its prior from where it lies, so the two can move together
        packed["prior"] = config.prior
        stored = read_json(out / "config.json", dict)
        stored["prior"] = os.path.relpath(Path(config.prior).resolve(), out.resolve())
        write_json_atomic(out / "config.json", stored)
    write_json_atomic(out / "packed.json", packed)


def actor_only_model(src: Path, dst: Path) -> Path:
    """A copy of the SB3 SAC file ``src`` whose critic, critic target and optimizer moments are zeros, written
    compressed to ``dst``: SB3 still loads it (every parameter is there) and ``predict`` is unchanged (only the
    actor acts), but the values a training step needs are gone."""
    import torch

    def zeroed(obj):
        if torch.is_tensor(obj):
            return torch.zeros_like(obj)
        if isinstance(obj, dict):
            return {k: zeroed(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [zeroed(v) for v in obj]
        return obj

    with zipfile.ZipFile(src) as zin, atomic_path(dst) as tmp, \
            zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "policy.pth":
                state = torch.load(_io.BytesIO(data), map_location="cpu", weights_only=True)
                state = {k: (torch.zeros_like(v) if k.startswith(("critic.", "critic_target.")) else v)
                         for k, v in state.items()}
                buf = _io.BytesIO()
                torch.save(state, buf)
                data = buf.getvalue()
            elif info.filename in ("actor.optimizer.pth", "critic.optimizer.pth"):
                opt = torch.load(_io.BytesIO(data), map_location="cpu", weights_only=True)
                opt["state"] = zeroed(opt.get("state", {}))
                buf = _io.BytesIO()
                torch.save(opt, buf)
                data = buf.getvalue()
            zout.writestr(info.filename, data)
    return dst


def save_model_atomic(model, path: Path) -> Path:
    """An SB3 model's ``save`` to ``path`` through :func:`mshuman.io.atomic_path`."""
    with atomic_path(path) as tmp:
        model.save(str(tmp))
    return path


def verify_checkpoint(d: Path) -> None:
    """Read a checkpoint back: ``model.zip`` passes the zip's CRC check, ``state.json`` parses, the saved
    observation statistics (if any) are there; else :class:`MshumanError` (the caller keeps the previous one)."""
    try:
        with zipfile.ZipFile(d / "model.zip") as z:
            bad = z.testzip()
    except (OSError, zipfile.BadZipFile) as exc:
        raise MshumanError(f"checkpoint {d}: model.zip does not read back ({exc}); the previous checkpoint is kept "
                           "— check the disk") from exc
    if bad is not None:
        raise MshumanError(f"checkpoint {d}: model.zip member {bad} fails its CRC; the previous checkpoint is kept "
                           "— check the disk")
    read_json(d / "state.json", dict)


# ---- progress.json as fields ------------------------------------------------------------------------------
@dataclass
class RunProgress:
    """What a run has done (``progress.json``), one field each; the runner changes it and writes it with
    :meth:`RunDirectory.write_progress`. Fields other writers add (``branched_from`` of a branch) are kept in
    ``other`` and written back as they were."""

    done: list[str] = field(default_factory=list)  # steps finished, in order: "stage:collect", "record", "fit", ...
    sessions: int = 0  # sessions that have worked on the run (this one included, once it started)
    wall_time_s: float = 0.0  # wall time of all sessions at the last write
    timers: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMER_KEYS, 0.0))  # seconds per part
    episodes: int = 0  # training episodes finished, all stages
    stages: dict[str, dict] = field(default_factory=dict)  # finished stage -> its summary (env_steps, episodes, ...)
    resumes: list[dict] = field(default_factory=list)  # one per resume from a checkpoint: session, stage, step
    eval_env_steps: int = 0  # env steps the evaluations took (not training steps)
    baselines: dict | None = None  # passive and random on the run's evaluation episodes, once measured
    record: dict | None = None  # the record step's summary
    latent: dict | None = None  # the fit step's summary
    handover: dict[str, dict] = field(default_factory=dict)  # how each second stage started from the first
    other: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict) -> RunProgress:
        own = {f.name for f in dataclasses.fields(cls)} - {"other"}
        return cls(**{k: v for k, v in d.items() if k in own}, other={k: v for k, v in d.items() if k not in own})

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "other"}
        for key in ("baselines", "record", "latent", "handover"):  # written once there is something to say
            if not d[key]:
                del d[key]
        return {**d, **self.other}


# ---- the run's bookkeeping files, field by field --------------------------------------------------------
# A kind per field: "count" (a whole number >= 0), "seconds" (a finite number >= 0), "int", "number" (finite),
# "bool", "str", "list", "dict", "timers" (a table of seconds); a trailing "?" allows null. Required fields are
# those the runner reads unconditionally; the others are checked when present.
SCHEMAS: dict[str, tuple[dict[str, str], dict[str, str]]] = {  # file name -> (required, optional)
    "progress.json": ({"done": "list", "sessions": "count", "wall_time_s": "seconds", "timers": "timers",
                       "episodes": "count", "stages": "dict", "resumes": "list", "eval_env_steps": "count"},
                      {"baselines": "dict"}),
    "state.json": ({"step": "count", "evals": "list", "wall_time_s": "seconds", "timers": "timers",
                    "episodes_before": "count"}, {"replay_seq": "int?", "session": "count"}),
    "metrics.json": ({}, {"complete": "bool", "stopped": "str?", "env_steps": "count", "wall_time_s": "seconds",
                          "max_eval_return": "number?", "final_eval_return": "number?", "sessions": "count"}),
}


def _kind_ok(value, kind: str) -> bool:
    if kind.endswith("?"):
        if value is None:
            return True
        kind = kind[:-1]
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind in ("count", "int"):
        return isinstance(value, int) and not isinstance(value, bool) and (kind == "int" or value >= 0)
    if kind in ("seconds", "number"):
        return number and math.isfinite(value) and (kind == "number" or value >= 0)
    if kind == "timers":
        return isinstance(value, dict) and all(_kind_ok(v, "seconds") for v in value.values())
    return isinstance(value, {"bool": bool, "str": str, "list": list, "dict": dict}[kind])


def read_run_file(path: Path):
    """A run's JSON file, each field :data:`SCHEMAS` lists of the right type and range (a file it does not
    list: any JSON object or list); else one :class:`MshumanError` naming the file and the field."""
    if Path(path).name not in SCHEMAS:
        return read_json(path)
    obj = read_json(path, dict)
    required, optional = SCHEMAS[Path(path).name]
    for key, kind in {**required, **optional}.items():
        if key not in obj:
            if key in required:
                raise MshumanError(f"{path}: field {key!r} is missing; {DAMAGED_HINT}")
            continue
        if not _kind_ok(obj[key], kind):
            what = {"count": "a whole number >= 0", "seconds": "a finite number >= 0", "int": "a whole number",
                    "number": "a finite number", "timers": "a table of finite seconds"}.get(kind.rstrip("?"),
                                                                                           f"a {kind.rstrip('?')}")
            raise MshumanError(f"{path}: field {key!r} = {obj[key]!r} is not {what}"
                               f"{' (or null)' if kind.endswith('?') else ''}; {DAMAGED_HINT}")
    return obj


def _intact(checkpoint: Path) -> bool:
    """Whether a checkpoint directory holds its model and its state (written last)."""
    return (checkpoint / "model.zip").is_file() and (checkpoint / "state.json").is_file()


def _reads_back(checkpoint: Path) -> bool:
    try:
        verify_checkpoint(checkpoint)
    except MshumanError:
        return False
    return True
