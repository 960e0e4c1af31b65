"""``mshuman/ProstheticWalk-v0``: walking with a below-knee prosthesis and a crutch (paper Sec. IV-A)."""

from __future__ import annotations

from typing import ClassVar

from mshuman.envs.config import ProstheticWalkConfig
from mshuman.envs.walk import WalkEnv


class ProstheticWalkEnv(WalkEnv):
    """Prosthetic walking: the right calf and foot replaced by a below-knee prosthesis, a crutch in the right hand.

    The paper's third task ("Prosthetic walking", Sec. IV-A) on the ``prosthesis`` variant
    (:mod:`mshuman.models.prosthesis`): socket on the residual shank, pylon, prosthetic foot with a passive
    spring-damper ankle (``prosthesis_ankle``), the muscles of the removed segments removed, and a rigid
    crutch with a rubber tip held in the right hand. "The reward and observations are identical to those
    used in the walking forward task" (paper): everything is as in :class:`~mshuman.envs.walk.WalkEnv`, with

    * fewer muscles (the action and the muscle parts of the observation shrink by the removed set);
    * the removed joints (right ankle, subtalar, toes) absent from q, q̇ and the concerned joints (q_c keeps
      the right hip and knee); the passive prosthetic ankle is not tracked (no muscle moves it);
    * the profile's right foot is the prosthetic foot (``profile.key_bodies["foot_r"]``);
    * with ``crutch_gait`` (default) the reference's right arm is re-solved so the crutch tip is planted while
      the prosthetic foot is in stance (:func:`mshuman.motion.crutch.crutch_gait`): the walking cycle's arm
      swings the hand highest exactly then, so no crutch that follows it reaches the floor.

    ## Arguments
    As Walk; ``config`` is a :class:`~mshuman.envs.config.ProstheticWalkConfig`.
    """

    variant: ClassVar[str | None] = "prosthesis"
    config_class: ClassVar[type] = ProstheticWalkConfig

    def _setup_task(self) -> None:
        super()._setup_task()
        if self.config.crutch_gait:
            from mshuman.motion.crutch import crutch_gait

            self.reference = crutch_gait(self.loaded, self.reference, hold=(self.joints.locked, self._lock_values))
