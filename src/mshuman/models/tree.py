"""The model tree: body subtrees and ancestors, and the joint couplings (MuJoCo joint equalities).

The one home of the walks over ``body_parentid`` and of the scan over the equality constraints that the
environments, profiles, motion, the prosthesis variant and the OpenSim export share.

* :func:`subtree`, :func:`ancestors`, :func:`arm_bodies` — bodies below or above a body. MuJoCo orders
  bodies so that a parent always comes before its children, and body 0 is the world.
* :class:`JointCoupling` and :func:`joint_couplings` — the model's active joint equalities
  (``<equality><joint polycoef=...>``): ``q1 - q1_0 = c0 + c1 d + c2 d^2 + c3 d^3 + c4 d^4`` with
  ``d = q2 - q2_0`` (``_0``: ``qpos0``); without a second joint, ``q1 - q1_0 = c0`` (the joint is fixed).
  :func:`other_equalities` lists the equality constraints that are not such couplings.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.polynomial import Polynomial


# ---- bodies ------------------------------------------------------------------------------------------
def subtree(model: mujoco.MjModel, root: int | Iterable[int]) -> set[int]:
    """Bodies in the kinematic subtree of body ``root`` (itself included); given several roots, the union
    of their subtrees."""
    out = {int(root)} if isinstance(root, (int, np.integer)) else {int(r) for r in root}
    if not out:
        return out
    for b in range(min(out) + 1, model.nbody):  # parents come before their children
        if int(model.body_parentid[b]) in out:
            out.add(b)
    return out


def ancestors(model: mujoco.MjModel, body: int) -> list[int]:
    """The ancestors of ``body``, nearest (its parent) first, up to and without the world; ``body`` itself
    is not included."""
    out = []
    body = int(model.body_parentid[body]) if body > 0 else 0
    while body > 0:
        out.append(body)
        body = int(model.body_parentid[body])
    return out


def arm_bodies(model: mujoco.MjModel, key_bodies: Mapping[str, str]) -> set[int]:
    """Bodies of both upper limbs, shoulder girdle to hand: for each hand, the subtree branching off the two
    hands' lowest common ancestor (the thorax or cervical spine), without the bodies distal to the hand body
    (fingers). The hands are the bodies ``key_bodies["hand_r"]`` and ``key_bodies["hand_l"]`` (a profile's
    ``key_bodies``); empty without them."""
    hands = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, key_bodies.get(r, "")) for r in ("hand_r", "hand_l")]
    if min(hands) <= 0:
        return set()
    chains = [[h, *ancestors(model, h)] for h in hands]  # each hand and its ancestors, nearest first
    out: set[int] = set()
    for hand, chain, other in ((hands[0], chains[0], chains[1]), (hands[1], chains[1], chains[0])):
        common = next((k for k, b in enumerate(chain) if b in set(other)), None)
        if not common:  # no common ancestor below the world, or one hand holds the other
            continue
        out |= subtree(model, chain[common - 1]) - (subtree(model, hand) - {hand})
    return out


# ---- joint equalities --------------------------------------------------------------------------------
def equality_name(model: mujoco.MjModel, e: int) -> str:
    """The name of equality constraint ``e``, or ``equality<e>`` when it has none."""
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_EQUALITY, e) or f"equality{e}"


@dataclass(frozen=True)
class JointCoupling:
    """One active MuJoCo joint equality: ``q1 - q1_0 = c0 + c1 d + c2 d^2 + c3 d^3 + c4 d^4``,
    ``d = q2 - q2_0``, with ``q1`` the dependent joint's coordinate, ``q2`` the independent one's and ``_0``
    their ``qpos0``; no independent joint: ``q1 = q1_0 + c0`` (the joint is fixed).

    Built by :func:`joint_couplings`; the reference coordinates are copied from the model, so
    :meth:`polynomial` and :meth:`value` need no model.
    """

    equality: int  # equality constraint id
    name: str  # its name (equality_name)
    dependent: int  # MuJoCo joint id of q1
    independent: int | None  # MuJoCo joint id of q2; None: q1 is fixed
    coef: tuple[float, float, float, float, float]  # c0 ... c4 (eq_data[:5], MJCF polycoef)
    dependent_ref: float  # q1_0
    independent_ref: float  # q2_0 (0.0 without an independent joint)
    _polynomial: Polynomial = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shift = Polynomial(np.array(self.coef, dtype=float))  # in d = q2 - q2_0
        if self.independent is None:
            poly = Polynomial([shift.coef[0] + self.dependent_ref])
        else:
            if self.independent_ref != 0.0:
                shift = shift(Polynomial([-self.independent_ref, 1.0]))
            poly = shift + self.dependent_ref
        object.__setattr__(self, "_polynomial", poly)

    def polynomial(self) -> Polynomial:
        """The coupling in absolute coordinates, ``q1 = P(q2)`` (a constant without an independent joint);
        NumPy's ``Polynomial``, coefficients lowest power first."""
        return self._polynomial.copy()

    def value(self, q_independent: np.ndarray | float) -> np.ndarray:
        """``q1`` at absolute ``q2`` (any value when there is no independent joint)."""
        return self._polynomial(np.asarray(q_independent, float))


def joint_couplings(model: mujoco.MjModel) -> list[JointCoupling]:
    """The model's active joint equalities (``eq_type`` joint, ``eq_active0`` set), in equality order."""
    out = []
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT or not model.eq_active0[e]:
            continue
        j1, j2 = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        out.append(JointCoupling(
            equality=e, name=equality_name(model, e), dependent=j1, independent=j2 if j2 >= 0 else None,
            coef=tuple(float(c) for c in model.eq_data[e, :5]),
            dependent_ref=float(model.qpos0[model.jnt_qposadr[j1]]),
            independent_ref=float(model.qpos0[model.jnt_qposadr[j2]]) if j2 >= 0 else 0.0,
        ))
    return out


def other_equalities(model: mujoco.MjModel) -> list[tuple[int, str]]:
    """The equality constraints :func:`joint_couplings` leaves out, in equality order, each as
    ``(id, reason)``: ``"inactive"`` (``eq_active0`` not set, any type), else its type in lower case
    (``"connect"``, ``"weld"``, ``"tendon"``, ...)."""
    out = []
    for e in range(model.neq):
        if not model.eq_active0[e]:
            out.append((e, "inactive"))
        elif model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            out.append((e, mujoco.mjtEq(model.eq_type[e]).name.removeprefix("mjEQ_").lower()))
    return out
