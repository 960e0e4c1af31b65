"""Can a two-stage run's latent space express its first stage's policy? Three evaluations on the run's own
evaluation episodes (deterministic, the run's task settings):

1. the first stage's ``best/`` policy as it is;
2. the same policy with its excitations passed through the fitted latent, ``u -> D(E(u))`` (the best any
   second-stage policy in that space could do when copying it);
3. with ``handover.mode = relabel-bc``: the second stage's actor cloned from the recording
   (:func:`mshuman.training.handover.hand_over`), before any SAC update.

    python tools/latent_probe.py RUN [--episodes 5] [--refit pca-ica:50:excitation ...]

``--refit KIND:DIM:SIGNAL`` also fits other latents on the run's recording (in memory, the run is not changed)
and evaluates 2 through each: which latent could carry the first stage's policy into the second stage.

RUN must have finished its record and fit steps (its ``activations.npz`` and the second stage's saved
representation); 3 needs a recording made with handover.mode relabel or relabel-bc.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--refit", action="append", default=[], metavar="KIND:DIM:SIGNAL",
                    help="also a latent of KIND (pca-ica|autoencoder), DIM codes, fitted on SIGNAL "
                         "(activation|excitation) of the recording")
    args = ap.parse_args()

    from stable_baselines3.common.vec_env import DummyVecEnv

    from mshuman.actions import load_representation
    from mshuman.actions.latent import LatentActions, fit_latent
    from mshuman.io import read_npz
    from mshuman.training.algorithms import algorithm
    from mshuman.training.config import TrainConfig
    from mshuman.training.envs import acquire_task
    from mshuman.training.evaluation import evaluate_episodes, evaluation_seed
    from mshuman.training.handover import hand_over
    from mshuman.training.methods import METHODS
    from mshuman.training.sac import load_normalizer, wrap_normalizer

    run = Path(args.run)
    cfg = TrainConfig.load(run / "config.json")
    first_stage, second_stage = (s.name for s in METHODS[cfg.method].stages)
    seed = evaluation_seed(cfg)
    second = load_representation(acquire_task(cfg), str(run / second_stage / "representation"))
    first_rep = load_representation(acquire_task(cfg), str(run / first_stage / "representation"))
    first = algorithm(cfg.algo).load(run / first_stage / "best" / "model.zip", device="cpu")
    normalize = load_normalizer(run / first_stage / "best", cfg.normalize_obs)

    def act(o):
        return first.predict(normalize(o), deterministic=True)[0]

    def through(space):
        def predict(o):
            u = first_rep.decode(np.asarray(act(o), float).reshape(1, -1))
            return space.encode(u)[0]
        return predict

    probes = [("first_stage", first_rep, act), ("through_latent", second, through(second))]
    with np.load(run / "activations.npz") as f:
        recorded = {k: f[k][f["kept"][f["episode"]]] for k in ("activation", "excitation")}
    for spec in args.refit:
        kind, dim, signal = spec.split(":")
        latent = fit_latent(recorded[signal], kind, int(dim), seed=cfg.seed)
        space = LatentActions(acquire_task(cfg), latent)
        u = recorded["excitation"]
        codes = latent.encode(u)
        probes.append((f"through_{kind}_{dim}_{signal}", space, through(space)))
        out_fit = {"held_out": latent.metrics, "codes_outside_box": float(np.mean(np.abs(codes) > 1.0)),
                   "excitation_rms_error": float(np.sqrt(np.mean((space.decode(np.clip(codes, -1, 1)) - u) ** 2)))}
        probes[-1] = probes[-1] + (out_fit,)
    out = {"run": str(run), "seeds": [seed, seed + args.episodes - 1]}
    for name, env, predict, *fit in probes:
        res = evaluate_episodes(env, predict, args.episodes, seed=seed)
        out[name] = {"return_mean": res["return_mean"], "lengths": [int(n) for n in res["lengths"]]}
        if fit:
            out[name]["fit"] = fit[0]
    if cfg.handover.mode == "relabel-bc":
        vec = DummyVecEnv([lambda: load_representation(acquire_task(cfg), str(run / second_stage / "representation"))])
        vec = wrap_normalizer(vec, cfg, run / first_stage)
        vec.training = False
        model = algorithm(cfg.algo).build(cfg, vec, cfg.train_steps + cfg.record.steps, cfg.seed + 1000)
        out["handover"] = hand_over(model, vec, second, read_npz(run / "activations.npz"), cfg.handover, cfg.seed + 1000)
        res = evaluate_episodes(second, lambda o: model.predict(vec.normalize_obs(o), deterministic=True)[0],
                                args.episodes, seed=seed)
        out["cloned_actor"] = {"return_mean": res["return_mean"], "lengths": [int(n) for n in res["lengths"]]}
    print(json.dumps(out, indent=2, default=float))


if __name__ == "__main__":
    main()
