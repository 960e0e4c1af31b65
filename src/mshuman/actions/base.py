"""The common shape of every action representation: a Gymnasium ``ActionWrapper`` with save/load.

A representation maps the policy's action ``a`` to the muscle excitations ``u`` the task expects:

* the policy sees ``action_space = Box(-1, 1, (dim,), float32)``. SB3's SAC squashes its Gaussian with
  ``tanh``, so it needs a symmetric box; every representation therefore takes actions in [-1, 1];
* the wrapped task takes excitations in ``Box(0, 1, (n_muscles,))`` (the order of
  ``env.unwrapped.muscle_names``); every representation returns values in [0, 1].

Per-muscle (and per-cluster) actions go through an *excitation mapping* (:data:`EXCITATION_MAPPINGS`,
written once in :func:`excitation_from_action`): ``affine``, ``u = (a + 1) / 2`` (a = 0 drives every muscle
at 0.5), or ``sigmoid``, ``u = 1 / (1 + exp(-5 (a - 0.5)))`` (a = 0 gives 0.076, a = -1 almost nothing, a = 1
0.92: the action normalisation of the authors' public SB3 code for MS-Human-700, msgym's ``MuscleNormWrapper``).
A representation records its mapping in ``representation.json``. Latent actions are decoded by the fitted
decoder (see :mod:`mshuman.actions.latent`). ``decode`` works on batches ``(B, dim) -> (B, n)``: NumPy
arrays (float64) or torch tensors, which stay on their device and dtype (the batched GPU backend decodes
there; the fitted arrays are copied to the device once, :func:`constant_like`); ``action`` (Gymnasium's
hook) decodes one action and remembers it as ``last_excitation``.

A saved representation is a directory holding ``representation.json`` (kind, dimensions, parameters and
the muscle names it was made for) and, for fitted ones, the fitted arrays/weights; :func:`load_representation`
rebuilds it around an environment and refuses one whose muscles differ.
"""

from __future__ import annotations

from abc import abstractmethod
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np

from mshuman.errors import MshumanError
from mshuman.io import read_json, write_json_atomic

META_FILE = "representation.json"


EXCITATION_MAPPINGS = ("affine", "sigmoid")
SIGMOID_GAIN, SIGMOID_CENTRE = 5.0, 0.5  # msgym's MuscleNormWrapper: sigmoid(5 (a - 0.5))


def is_tensor(x) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch where it is not loaded)."""
    return type(x).__module__.partition(".")[0] == "torch"


def as_batch(x):
    """``x`` as the array ``decode`` computes on: a torch tensor as it is, anything else as float64 NumPy."""
    return x if is_tensor(x) else np.asarray(x, dtype=np.float64)


def clip(x, low: float, high: float):
    """``np.clip`` or ``Tensor.clamp``, whichever ``x`` is."""
    return x.clamp(low, high) if is_tensor(x) else np.clip(x, low, high)


def constant_like(owner, name: str, array: np.ndarray, like):
    """The fitted ``array`` in the kind of ``like``: itself for NumPy, for a tensor a copy on ``like``'s device
    (floating arrays in its dtype) made once and kept on ``owner`` (the next batch reuses it)."""
    if not is_tensor(like):
        return array
    import torch

    cache = owner.__dict__.setdefault("_device_constants", {})
    dtype = like.dtype if np.issubdtype(np.asarray(array).dtype, np.floating) else torch.long
    key = (name, str(like.device), dtype)
    if key not in cache:
        cache[key] = torch.as_tensor(np.asarray(array), device=like.device).to(dtype)
    return cache[key]


def excitation_from_action(a, mapping: str = "affine"):
    """Excitations in [0, 1] from policy actions in [-1, 1] (module docstring); NumPy (float64) or a tensor.

    ``affine``: ``clip((a + 1) / 2, 0, 1)``; ``sigmoid``: ``1 / (1 + exp(-5 (clip(a, -1, 1) - 0.5)))``.
    """
    a = as_batch(a)
    if mapping == "affine":
        return clip((a + 1.0) * 0.5, 0.0, 1.0)
    if mapping == "sigmoid":
        z = -SIGMOID_GAIN * (clip(a, -1.0, 1.0) - SIGMOID_CENTRE)
        return 1.0 / (1.0 + (z.exp() if is_tensor(z) else np.exp(z)))
    raise MshumanError(f"unknown excitation mapping {mapping!r}; choose one of {', '.join(EXCITATION_MAPPINGS)}")


def action_from_excitation(u: np.ndarray, mapping: str = "affine") -> np.ndarray:
    """The action in [-1, 1] whose excitation is ``u`` (the inverse of :func:`excitation_from_action` on its
    range; excitations outside it give the nearest end, ``a = ±1``). NumPy only."""
    u = np.asarray(u, dtype=np.float64)
    if mapping == "affine":
        return np.clip(2.0 * u - 1.0, -1.0, 1.0)
    if mapping == "sigmoid":
        lo, hi = _SIGMOID_RANGE
        v = np.clip(u, lo, hi)
        return np.clip(SIGMOID_CENTRE + np.log(v / (1.0 - v)) / SIGMOID_GAIN, -1.0, 1.0)
    raise MshumanError(f"unknown excitation mapping {mapping!r}; choose one of {', '.join(EXCITATION_MAPPINGS)}")


#: the sigmoid mapping's excitations of the actions -1 and 1 (its range), computed once
_SIGMOID_RANGE = tuple(float(x) for x in excitation_from_action(np.array([-1.0, 1.0]), "sigmoid"))


def unit_from_symmetric(a: np.ndarray) -> np.ndarray:
    """Map policy actions in [-1, 1] to [0, 1] (``(a + 1) / 2``), clipped: the ``affine`` mapping."""
    return excitation_from_action(a, "affine")


def task_muscles(env: gym.Env) -> list[str]:
    """The muscle names of a task (its action order), checking the task's excitation space."""
    base = env.unwrapped
    try:  # the nearest wrapper's (a task whose prior drives some muscles names the others), else the task's
        names = env.get_wrapper_attr("muscle_names")
    except AttributeError:
        names = None
    if names is None:
        raise MshumanError(f"{type(base).__name__} has no muscle_names; action representations need an mshuman "
                           "task (mshuman/Walk-v0, ExoWalk-v0, ProstheticWalk-v0) or an env with that contract")
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or space.shape != (len(names),):
        raise MshumanError(f"{type(base).__name__}: action space {space} is not a Box of {len(names)} excitations")
    return list(names)


class ActionRepresentation(gym.ActionWrapper):
    """Base class: the policy acts in ``Box(-1, 1, (dim,))``, the task receives excitations in [0, 1].

    Subclasses set ``kind``, compute ``dim`` before calling ``super().__init__`` and implement
    :meth:`decode`, :meth:`params` and (for fitted state) :meth:`_save_extra` / :meth:`_from_saved`.
    """

    kind: ClassVar[str] = ""
    needs_latent: ClassVar[bool] = False  # built around a fitted latent model (``latent`` of :meth:`create`)

    @classmethod
    def create(cls, env: gym.Env, *, latent=None, phi: float | None = None, weights: dict | None = None,
               mapping: str = "affine") -> ActionRepresentation:
        """The representation around ``env`` from the options every kind is offered (each takes its own);
        :func:`mshuman.actions.make_representation` calls it."""
        return cls(env, mapping=mapping)

    def __init__(self, env: gym.Env, dim: int, mapping: str | None = "affine"):
        if mapping is not None and mapping not in EXCITATION_MAPPINGS:
            raise MshumanError(f"unknown excitation mapping {mapping!r}; choose one of {', '.join(EXCITATION_MAPPINGS)}")
        self.mapping = mapping
        super().__init__(env)
        self.muscle_names = task_muscles(env)
        self.n_muscles = len(self.muscle_names)
        self.dim = int(dim)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.dim,), np.float32)
        self._out_dtype = env.action_space.dtype
        self.last_excitation = np.zeros(self.n_muscles)

    # ---- mapping ------------------------------------------------------------------------------------
    def to_excitation(self, actions: np.ndarray) -> np.ndarray:
        """Per-muscle or per-cluster actions in [-1, 1] to [0, 1] with this representation's mapping (None for
        the latent representation, whose decoder is its mapping)."""
        return excitation_from_action(actions, self.mapping or "affine")

    @abstractmethod
    def decode(self, actions: np.ndarray) -> np.ndarray:
        """Excitations ``(B, n_muscles)`` in [0, 1] for policy actions ``(B, dim)`` in [-1, 1] (NumPy, or a
        tensor decoded on its device)."""

    def encode(self, excitations: np.ndarray) -> np.ndarray:
        """Actions ``(B, dim)`` in [-1, 1] that :meth:`decode` maps to (nearly) ``excitations`` ``(B, n_muscles)``:
        how another stage's recorded transitions are relabelled into this action space (NumPy)."""
        raise MshumanError(f"the {self.kind} representation has no encoder: transitions cannot be relabelled into "
                           "it (latent, sar and muscles have one)")

    def action(self, action: np.ndarray) -> np.ndarray:
        u = self.decode(np.asarray(action, dtype=np.float64).reshape(1, self.dim))[0]
        self.last_excitation = u
        return u.astype(self._out_dtype, copy=False)

    # ---- description and persistence ----------------------------------------------------------------
    def params(self) -> dict:
        """JSON-able parameters that, with the saved arrays, rebuild this representation."""
        return {}

    def describe(self) -> dict:
        """Kind, dimensions and parameters (what ``representation.json`` holds, without the muscle list)."""
        return {"kind": self.kind, "dim": self.dim, "n_muscles": self.n_muscles, "mapping": self.mapping,
                **self.params()}

    def save(self, path: str | Path) -> Path:
        """Save into directory ``path`` (created); returns it. Files are replaced atomically."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self._save_extra(path)
        write_json_atomic(path / META_FILE, {**self.describe(), "muscle_names": self.muscle_names})
        return path

    def _save_extra(self, path: Path) -> None:
        """Write fitted state (arrays, weights) into ``path``."""

    @classmethod
    def _from_saved(cls, env: gym.Env, meta: dict, path: Path) -> ActionRepresentation:
        return cls(env, **{k: saved(meta, k, path) for k in cls._param_names()})

    @classmethod
    def _param_names(cls) -> tuple[str, ...]:
        return ("mapping",)

    @classmethod
    def load(cls, env: gym.Env, path: str | Path) -> ActionRepresentation:
        """Rebuild a saved representation of this kind around ``env``."""
        rep = load_representation(env, path)
        if not isinstance(rep, cls):
            raise MshumanError(f"{path} holds a {rep.kind!r} representation, not {cls.kind!r}")
        return rep


REPRESENTATIONS: dict[str, type[ActionRepresentation]] = {}


def register_representation(cls: type[ActionRepresentation]) -> type[ActionRepresentation]:
    REPRESENTATIONS[cls.kind] = cls
    return cls


def saved(meta: dict, key: str, path: str | Path):
    """Field ``key`` of a saved representation's ``representation.json`` (``meta``, read from ``path``); a file
    without it is refused by name."""
    if key not in meta:
        raise MshumanError(f"{Path(path) / META_FILE} has no {key!r}: it is damaged or not written by this "
                           "version; save the representation again (retrain the stage)")
    return meta[key]


def read_meta(path: str | Path) -> dict:
    path = Path(path)
    meta_file = path / META_FILE
    if not meta_file.is_file():
        raise MshumanError(f"{path} is not a saved action representation (no {META_FILE})")
    return read_json(meta_file, dict)


def load_representation(env: gym.Env, path: str | Path) -> ActionRepresentation:
    """Rebuild the representation saved in directory ``path`` around ``env``.

    Raises :class:`MshumanError` when the directory holds no representation or when it was made for
    other muscles than ``env``'s (another model or variant).
    """
    path = Path(path)
    meta = read_meta(path)
    kind = meta.get("kind")
    if kind not in REPRESENTATIONS:
        raise MshumanError(f"{path}: unknown representation kind {kind!r}; known: {', '.join(REPRESENTATIONS)}")
    names = task_muscles(env)
    saved = meta.get("muscle_names", [])
    if saved != names:
        diff = sorted(set(saved) ^ set(names))
        detail = f"; differing muscles: {', '.join(diff[:6])}{' ...' if len(diff) > 6 else ''}" if diff else \
            " (same muscles, different order)"
        raise MshumanError(f"{path} was made for {len(saved)} muscles, the task has {len(names)}{detail}; use the "
                           "model and variant the representation was fitted on")
    return REPRESENTATIONS[kind]._from_saved(env, meta, path)
