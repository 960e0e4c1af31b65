"""``latent``: the paper's encoder-decoder ``E_φ: R^n -> R^d``, ``D_φ: R^d -> R^n`` fitted on recorded muscle
activations, and the action wrapper that lets a policy act in the latent space.

Two kinds of encoder-decoder, both with latent codes in [-1, 1] (the policy's action box):

* ``pca-ica`` (SAR's recipe, the paper's ``u_c = ICA(PCA(u))``): scikit-learn ``PCA(d)``, then ``FastICA``
  on the principal components, then ``MinMaxScaler((-1, 1))`` on the independent sources. All three
  steps are affine, so encoder and decoder are stored as one matrix and offset each
  (``z = x E + e``, ``x̂ = z W + c``) next to the fitted pieces; no pickles.
* ``autoencoder``: a PyTorch MLP ``n -> hidden -> d`` with a ``tanh`` code (so codes lie in [-1, 1]) and a
  mirrored decoder ``d -> hidden -> n``, on per-muscle standardised inputs, trained with Adam on MSE with
  early stopping on a validation split.

Data split (frames in recorded order): the last ``holdout_fraction`` of the frames is held out and only
used to report the reconstruction error (later episodes, so no frame has its neighbour in both sets);
the autoencoder also keeps the last ``val_fraction`` of the remaining frames for early stopping.
Every fitted model records ``metrics``: held-out ``mse`` (mean squared error in excitation units, the
decoder output clipped to [0, 1]) and ``vaf`` (variance accounted for, 1 - SSE/SST) for both kinds, plus
the PCA's ``pca_explained_variance_ratio`` on the training frames for ``pca-ica``.
"""

from __future__ import annotations

import copy
import itertools
import pickle
import time
import warnings
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np

from mshuman.actions.base import ActionRepresentation, as_batch, clip, constant_like, is_tensor, register_representation
from mshuman.errors import MshumanError
from mshuman.io import atomic_path, read_json, read_npz, save_npz_atomic, write_json_atomic

LATENT_KINDS = ("pca-ica", "autoencoder")
LATENT_META = "latent.json"
REFIT_HINT = "the fitted latent model is damaged; restore it from a copy or train the run again"


def split_frames(x: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) parts of ``x`` along axis 0, the last holding ``fraction`` of the frames (at least 1)."""
    n_last = max(1, round(len(x) * fraction)) if fraction > 0 else 0
    if n_last >= len(x):
        raise MshumanError(f"{len(x)} frames are too few to hold out {fraction:.0%}; record more steps")
    return x[: len(x) - n_last], x[len(x) - n_last:]


def reconstruction_metrics(x: np.ndarray, x_hat: np.ndarray) -> dict[str, float]:
    """``mse`` (mean over frames and muscles) and ``vaf`` (1 - SSE / SST around the per-muscle mean)."""
    x = np.asarray(x, dtype=np.float64)
    sse = float(np.sum((x_hat - x) ** 2))
    sst = float(np.sum((x - x.mean(axis=0)) ** 2))
    return {"mse": sse / x.size, "vaf": 1.0 - sse / sst if sst > 0 else float("nan")}


class LatentModel:
    """A fitted encoder-decoder. ``encode``: ``(B, n) -> (B, d)`` codes in about [-1, 1]; ``decode``:
    ``(B, d) -> (B, n)`` excitations clipped to [0, 1]."""

    kind: ClassVar[str] = ""

    def __init__(self, n_muscles: int, dim: int, metrics: dict | None = None, fit_info: dict | None = None):
        self.n_muscles = int(n_muscles)
        self.dim = int(dim)
        self.metrics = dict(metrics or {})
        self.fit_info = dict(fit_info or {})

    def encode(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def decode(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reconstruct(self, x: np.ndarray) -> np.ndarray:
        return self.decode(self.encode(x))

    def evaluate(self, x: np.ndarray) -> dict[str, float]:
        """Reconstruction metrics on frames ``x`` (see :func:`reconstruction_metrics`)."""
        return reconstruction_metrics(x, self.reconstruct(x))

    # ---- persistence ---------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self._save_arrays(path)
        write_json_atomic(path / LATENT_META, {"kind": self.kind, "n_muscles": self.n_muscles, "dim": self.dim,
                                               "metrics": self.metrics, "fit_info": self.fit_info, **self._params()})
        return path

    def _params(self) -> dict:
        return {}

    def _save_arrays(self, path: Path) -> None:
        raise NotImplementedError

    @staticmethod
    def load(path: str | Path) -> LatentModel:
        path = Path(path)
        meta_file = path / LATENT_META
        if not meta_file.is_file():
            raise MshumanError(f"{path} holds no fitted latent model (no {LATENT_META})")
        meta = read_json(meta_file, dict, hint=REFIT_HINT)
        cls = {c.kind: c for c in (PcaIcaLatent, AutoencoderLatent)}.get(meta.get("kind"))
        if cls is None:
            raise MshumanError(f"{meta_file}: unknown latent kind {meta.get('kind')!r}; known: {', '.join(LATENT_KINDS)}")
        return cls._load(path, meta)


class PcaIcaLatent(LatentModel):
    """PCA -> FastICA -> min-max to [-1, 1] (affine both ways; see module docstring)."""

    kind = "pca-ica"

    def __init__(self, enc_w: np.ndarray, enc_b: np.ndarray, dec_w: np.ndarray, dec_b: np.ndarray,
                 pieces: dict[str, np.ndarray] | None = None, **kw):
        super().__init__(n_muscles=dec_w.shape[1], dim=dec_w.shape[0], **kw)
        self.enc_w, self.enc_b = np.asarray(enc_w, float), np.asarray(enc_b, float)
        self.dec_w, self.dec_b = np.asarray(dec_w, float), np.asarray(dec_b, float)
        self.pieces = dict(pieces or {})

    @classmethod
    def fit(cls, x: np.ndarray, dim: int, seed: int = 0, ica_max_iter: int = 1000, ica_tol: float = 1e-4,
            holdout_fraction: float = 0.1) -> PcaIcaLatent:
        """Fit on frames ``x`` ``(T, n)`` in [0, 1]; ``dim`` components (d)."""
        from sklearn.decomposition import PCA, FastICA
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.preprocessing import MinMaxScaler

        x = _check_frames(x, dim)
        train, held = split_frames(x, holdout_fraction)
        if len(train) <= dim:
            raise MshumanError(f"{len(train)} training frames are too few for d = {dim}; record more steps")
        t0 = time.perf_counter()
        pca = PCA(n_components=dim, random_state=seed)
        p = pca.fit_transform(train)
        ica = FastICA(n_components=dim, whiten="unit-variance", max_iter=ica_max_iter, tol=ica_tol, random_state=seed)
        with warnings.catch_warnings(record=True) as caught:  # non-convergence is recorded in fit_info instead
            warnings.simplefilter("always", ConvergenceWarning)
            s = ica.fit_transform(p)
        converged = not any(issubclass(w.category, ConvergenceWarning) for w in caught)
        scaler = MinMaxScaler((-1.0, 1.0)).fit(s)
        # compose the three affine maps: x -> p -> s -> z, and back
        #   p = (x - mu_pca) C^T ;  s = (p - mu_ica) K^T ;  z = s * scale + min
        ct, kt = pca.components_.T, ica.components_.T
        enc_w = ct @ kt * scaler.scale_
        enc_b = (-pca.mean_ @ ct - ica.mean_) @ kt * scaler.scale_ + scaler.min_
        #   s = (z - min) / scale ;  p = s A^T + mu_ica ;  x = p C + mu_pca
        at = ica.mixing_.T
        dec_w = (at / scaler.scale_[:, None]) @ pca.components_
        dec_b = ((-scaler.min_ / scaler.scale_) @ at + ica.mean_) @ pca.components_ + pca.mean_
        pieces = {"pca_mean": pca.mean_, "pca_components": pca.components_, "ica_components": ica.components_,
                  "ica_mixing": ica.mixing_, "ica_mean": ica.mean_, "scaler_min": scaler.min_,
                  "scaler_scale": scaler.scale_}
        model = cls(enc_w, enc_b, dec_w, dec_b, pieces=pieces,
                    fit_info={"n_train": len(train), "n_heldout": len(held), "seed": seed,
                              "ica_iterations": int(ica.n_iter_), "ica_max_iter": ica_max_iter,
                              "ica_converged": converged,
                              "fit_time_s": time.perf_counter() - t0})
        model.metrics = {**model.evaluate(held),
                         "pca_explained_variance_ratio": float(np.sum(pca.explained_variance_ratio_)),
                         "train_mse": model.evaluate(train)["mse"]}
        return model

    def encode(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, float) @ self.enc_w + self.enc_b

    def decode(self, z: np.ndarray) -> np.ndarray:
        z = as_batch(z)
        return clip(z @ constant_like(self, "dec_w", self.dec_w, z) + constant_like(self, "dec_b", self.dec_b, z),
                    0.0, 1.0)

    def _save_arrays(self, path: Path) -> None:
        save_npz_atomic(path / "pca_ica.npz", enc_w=self.enc_w, enc_b=self.enc_b, dec_w=self.dec_w,
                        dec_b=self.dec_b, **self.pieces)

    @classmethod
    def _load(cls, path: Path, meta: dict) -> PcaIcaLatent:
        arrays = read_npz(path / "pca_ica.npz", ("enc_w", "enc_b", "dec_w", "dec_b"), hint=REFIT_HINT)
        core = {k: arrays.pop(k) for k in ("enc_w", "enc_b", "dec_w", "dec_b")}
        for k, a in core.items():
            if not np.all(np.isfinite(a)):
                raise MshumanError(f"{path / 'pca_ica.npz'}: {k} holds NaN or inf values; {REFIT_HINT}")
        return cls(**core, pieces=arrays, metrics=meta.get("metrics"), fit_info=meta.get("fit_info"))


class AutoencoderLatent(LatentModel):
    """MLP autoencoder with a tanh code (see module docstring). ``hidden`` lists the encoder's hidden
    widths; the decoder mirrors them."""

    kind = "autoencoder"

    def __init__(self, n_muscles: int, dim: int, hidden: tuple[int, ...], mean: np.ndarray, std: np.ndarray,
                 state_dict: dict | None = None, **kw):
        super().__init__(n_muscles, dim, **kw)
        import torch

        self.hidden = tuple(int(h) for h in hidden)
        self.mean, self.std = np.asarray(mean, np.float32), np.asarray(std, np.float32)
        self.net = _autoencoder(n_muscles, dim, self.hidden)
        if state_dict is not None:
            self.net.load_state_dict(state_dict)
        self.net.eval()
        self._torch = torch

    @classmethod
    def fit(cls, x: np.ndarray, dim: int, seed: int = 0, hidden: tuple[int, ...] = (256,), lr: float = 1e-3,
            batch_size: int = 256, max_epochs: int = 500, patience: int = 20, holdout_fraction: float = 0.1,
            val_fraction: float = 0.1, max_seconds: float | None = None) -> AutoencoderLatent:
        """Train on frames ``x`` ``(T, n)``: Adam on MSE of standardised muscles, early stopping when the
        validation loss has not improved for ``patience`` epochs (best weights kept); ``max_seconds`` caps
        the wall time."""
        import torch

        x = _check_frames(x, dim)
        rest, held = split_frames(x, holdout_fraction)
        train, val = split_frames(rest, val_fraction)
        mean = train.mean(axis=0)
        std = np.maximum(train.std(axis=0), 1e-3)
        model = cls(x.shape[1], dim, hidden, mean, std)
        gen = torch.Generator().manual_seed(seed)
        torch.manual_seed(seed)
        net = model.net
        xt = torch.as_tensor(((train - mean) / std).astype(np.float32))
        xv = torch.as_tensor(((val - mean) / std).astype(np.float32))
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        best, best_state, since, epochs = float("inf"), None, 0, 0
        t0 = time.perf_counter()
        for epoch in range(max_epochs):
            net.train()
            perm = torch.randperm(len(xt), generator=gen)
            for i in range(0, len(xt), batch_size):
                xb = xt[perm[i:i + batch_size]]
                loss = torch.mean((net(xb) - xb) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                v = float(torch.mean((net(xv) - xv) ** 2))
            epochs = epoch + 1
            if v < best - 1e-9:
                best, since = v, 0
                best_state = {k: t.detach().clone() for k, t in net.state_dict().items()}
            else:
                since += 1
            if since >= patience or (max_seconds is not None and time.perf_counter() - t0 > max_seconds):
                break
        if best_state is not None:
            net.load_state_dict(best_state)
        net.eval()
        model.fit_info = {"n_train": len(train), "n_val": len(val), "n_heldout": len(held), "seed": seed,
                          "epochs": epochs, "stopped_early": epochs < max_epochs, "best_val_loss": best,
                          "lr": lr, "batch_size": batch_size, "patience": patience,
                          "fit_time_s": time.perf_counter() - t0}
        model.metrics = {**model.evaluate(held), "train_mse": model.evaluate(train)["mse"]}
        return model

    def _standardise(self, x):
        return self._torch.as_tensor(((np.asarray(x, np.float32) - self.mean) / self.std).astype(np.float32))

    def encode(self, x: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.net.encoder(self._standardise(x)).numpy().astype(np.float64)

    def decode(self, z: np.ndarray) -> np.ndarray:
        if is_tensor(z):  # on z's device: a copy of the decoder there, made once
            nets = self.__dict__.setdefault("_device_decoders", {})
            key = str(z.device)
            if key not in nets:
                nets[key] = copy.deepcopy(self.net.decoder).to(z.device)
            with self._torch.no_grad():
                y = nets[key](z.float())
            y = y * constant_like(self, "std", self.std, y) + constant_like(self, "mean", self.mean, y)
            return y.clamp(0.0, 1.0).to(z.dtype)
        with self._torch.no_grad():
            y = self.net.decoder(self._torch.as_tensor(np.asarray(z, np.float32))).numpy()
        return np.clip(y * self.std + self.mean, 0.0, 1.0).astype(np.float64)

    def _params(self) -> dict:
        return {"hidden": list(self.hidden)}

    def _save_arrays(self, path: Path) -> None:
        with atomic_path(path / "autoencoder.pt") as tmp:
            self._torch.save({"state_dict": self.net.state_dict(), "mean": self.mean, "std": self.std}, tmp)

    @classmethod
    def _load(cls, path: Path, meta: dict) -> AutoencoderLatent:
        import torch

        file = path / "autoencoder.pt"
        try:
            blob = torch.load(file, map_location="cpu", weights_only=False)
            tensors = {"mean": torch.as_tensor(blob["mean"]), "std": torch.as_tensor(blob["std"]),
                       **blob["state_dict"]}
        except FileNotFoundError:
            raise MshumanError(f"{file}: no such file; {REFIT_HINT}") from None
        except (OSError, RuntimeError, KeyError, TypeError, EOFError, pickle.UnpicklingError) as exc:
            raise MshumanError(f"{file}: cannot be read ({exc}); {REFIT_HINT}") from None
        bad = [k for k, t in tensors.items() if not bool(torch.isfinite(t).all())]
        if bad:
            raise MshumanError(f"{file}: {', '.join(bad)} hold NaN or inf values; {REFIT_HINT}")
        return cls(meta["n_muscles"], meta["dim"], tuple(meta["hidden"]), blob["mean"], blob["std"],
                   state_dict=blob["state_dict"], metrics=meta.get("metrics"), fit_info=meta.get("fit_info"))


def _autoencoder(n: int, d: int, hidden: tuple[int, ...]):
    from torch import nn

    def mlp(sizes, last):
        layers: list = []
        for a, b in itertools.pairwise(sizes):
            layers += [nn.Linear(a, b), nn.ELU()]
        layers[-1] = last
        return nn.Sequential(*layers)

    class AutoEncoder(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = mlp([n, *hidden, d], nn.Tanh())
            self.decoder = mlp([d, *reversed(hidden), n], nn.Identity())

        def forward(self, x):
            return self.decoder(self.encoder(x))

    return AutoEncoder()


def _check_frames(x: np.ndarray, dim: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise MshumanError(f"recorded activations must be (frames, muscles), got shape {x.shape}")
    if not 1 <= dim <= x.shape[1]:
        raise MshumanError(f"latent dimension d = {dim} must be between 1 and the number of muscles ({x.shape[1]})")
    if not np.all(np.isfinite(x)):
        raise MshumanError("recorded activations contain NaN or inf; drop diverged episodes before fitting")
    return x


def fit_latent(x: np.ndarray, kind: str = "pca-ica", dim: int = 50, seed: int = 0, **options) -> LatentModel:
    """Fit an encoder-decoder of ``kind`` (``pca-ica`` or ``autoencoder``) with latent dimension ``dim`` on
    recorded frames ``x`` ``(T, n_muscles)``; ``options`` go to the kind's ``fit``."""
    if kind == "pca-ica":
        return PcaIcaLatent.fit(x, dim, seed=seed, **options)
    if kind == "autoencoder":
        return AutoencoderLatent.fit(x, dim, seed=seed, **options)
    raise MshumanError(f"unknown latent kind {kind!r}; choose one of {', '.join(LATENT_KINDS)}")


@register_representation
class LatentActions(ActionRepresentation):
    """The policy acts on the d latent codes in [-1, 1]; the decoder gives the excitations (clipped)."""

    kind = "latent"
    needs_latent = True

    @classmethod
    def create(cls, env: gym.Env, *, latent: LatentModel, **_) -> LatentActions:
        return cls(env, latent)

    def __init__(self, env: gym.Env, latent: LatentModel):
        n = env.action_space.shape[0]
        if latent.n_muscles != n:
            raise MshumanError(f"the latent model decodes {latent.n_muscles} muscles, the task has {n}")
        self.latent = latent
        super().__init__(env, dim=latent.dim, mapping=None)  # the decoder is the mapping

    def decode(self, actions: np.ndarray) -> np.ndarray:
        return self.latent.decode(actions)

    def encode(self, excitations: np.ndarray) -> np.ndarray:
        """The latent codes of ``excitations`` (the encoder), clipped to the action box."""
        return np.clip(np.asarray(self.latent.encode(np.asarray(excitations, dtype=np.float64)), float), -1.0, 1.0)

    def params(self) -> dict:
        return {"latent_kind": self.latent.kind, "metrics": self.latent.metrics}

    def _save_extra(self, path: Path) -> None:
        self.latent.save(path / "latent")

    @classmethod
    def _from_saved(cls, env: gym.Env, meta: dict, path: Path) -> LatentActions:
        return cls(env, LatentModel.load(path / "latent"))
