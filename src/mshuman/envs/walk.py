"""``mshuman/Walk-v0``: walking forward by imitating a reference walking cycle (paper Sec. IV-A)."""

from __future__ import annotations

from typing import ClassVar


from mshuman.envs.base import MuscleEnv
from mshuman.envs.config import WalkConfig
from mshuman.envs.rewards import walk_reward


class WalkEnv(MuscleEnv):
    """Walking forward: the full-body musculoskeletal model imitates a walking cycle with its muscles.

    The paper's first task ("Walking forward", Sec. IV-A), on MS-Human-700 by default and on any model with a
    profile (MyoFullBody, ``model_file=``). The torso joints of the profile's ``locked_torso_joints`` are
    fixed by joint equalities at the reference cycle's mean; ``free_spine_joints`` stay free (paper: "the
    joints on the torso are constrained ... with the exception of certain spinal joints").

    ## Action space
    ``Box(0, 1, (n_muscles,), float32)``: one excitation u per muscle, in actuator order
    (``env.unwrapped.muscle_names``); MuJoCo's muscle dynamics (Eq. 3) turn it into activation. Entries
    outside [0, 1] are clipped (counted in ``info["clipped_actions"]``); a NaN raises
    :class:`~mshuman.envs.base.InvalidActionError` (a ``ValueError`` and ``MshumanError``).

    ## Observation space
    ``Box(-10, 10, (n,), float32)``, every entry normalised by a constant fixed from the model
    (:mod:`mshuman.envs.observation`; ``env.unwrapped.obs_dict()`` gives the parts by name):

    | part | size (MS-Human-700 / MyoFullBody) | what |
    |---|---|---|
    | ``phase`` | 2 | sin, cos of the gait phase (the paper's t) |
    | ``qpos`` | nq − 2 (83 / 127) | joint positions except the root's horizontal position, by joint range |
    | ``qvel`` | nv (85 / 128) | joint velocities / 10 rad/s (slides / 1 m/s) |
    | ``muscle_force`` | n_muscles (700 / 416) | tension / f_max |
    | ``muscle_length`` | n_muscles | normalised fibre length l_m |
    | ``muscle_velocity`` | n_muscles | fibre velocity / (L0 vmax) |
    | ``muscle_activation`` | n_muscles | act ∈ [0, 1] |
    | ``target_qpos`` | nq − 2 | q^r at the next control time (as ``qpos``) |
    | ``target_qvel`` | nv | q̇^r at the next control time (as ``qvel``) |
    | ``target_root_offset`` | 2 | reference minus model pelvis position (x, y), m |

    Total 3140 on MS-Human-700, 2178 on MyoFullBody. The task has no task-specific observation (paper).

    ## Rewards
    r = 10 exp(−w_q ‖q − q^r‖² − w_q̇ ‖q̇ − q̇^r‖² − w_c ‖q_c − q_c^r‖²), w_q = 1, w_q̇ = 5e-3, w_c = 1
    (:func:`mshuman.envs.rewards.walk_reward`). The paper prints the velocity term without a square; the
    squared norm is used, like the position terms. r = 10 exactly on the reference.

    * q (``env.unwrapped.joints.tracked_names``): hinge and slide joints outside the root that muscles move
      and no joint equality fixes or drives: locked torso joints, coupled knee/shoulder-girdle joints and
      passive joints are left out; the root is left to q_c.
    * q̇: velocities of q and the root's six dofs (forward speed included).
    * q_c, the "concerned joints": the pelvis position (x, y, z, m) and orientation (3 angles, or the
      free joint's rotation vector, rad) and the sagittal hip flexion, knee and ankle angles of both legs.
      The pelvis position keeps the model walking forward with the reference (nothing else rewards progress).

    ``info["reward_terms"] = {"imitation": r}`` (sums to the reward); the exponent's three parts are in
    ``info["reward_diagnostics"]`` (``position``, ``velocity``, ``concerned``).

    ## Starting state
    q, q̇ of the reference at a uniformly random phase of the cycle (paper: "may be initialized at any point
    throughout a trajectory cycle"); ``random_start=False`` starts at ``start_phase``, and
    ``reset(options={"phase": p})`` at phase p. Activations start at zero.

    ## Episode end
    * terminated, fall: pelvis height below ``fall_height_fraction`` (0.75) of the reference's, or the RMS
      error of q above ``max_tracking_rms`` (0.15 rad) (``info["fell"]``);
    * terminated, divergence: non-finite state, |q̇| > ``max_qvel`` or a MuJoCo bad-state warning
      (``info["diverged"] = True``, reward 0; the env resets cleanly);
    * truncated: after ``max_cycles`` (5) reference cycles.

    ## Info
    ``reward_terms``, ``reward_diagnostics``, ``tracking_error`` (``joint_rms``, ``joint_max``,
    ``velocity_rms``, ``concerned_rms`` in rad(/s), ``pelvis_height``, ``reference_pelvis_height``,
    ``root_offset`` in m, and the squared norms), ``diverged``, ``fell``, ``clipped_actions``,
    ``clipped_observations``, ``phase``, ``time``.

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``model`` | None | model name; None: MS-Human-700 when present, else MyoFullBody (``model_note`` says which) |
    | ``model_file`` | None | any musculoskeletal MJCF |
    | ``model_dir`` | None | where the MS-Human-700 files are |
    | ``reference`` | None | walking cycle: file, ``Reference`` or ``ModelReference`` (None: the model's default) |
    | ``config`` | ``WalkConfig()`` | all options (:mod:`mshuman.envs.config`) |
    | ``control_dt`` | 0.02 s | control step; frame skip 10 on MS-Human-700, 20 on MyoFullBody |
    | ``frame_skip`` | None | physics steps per env step (overrides ``control_dt``) |
    | ``max_cycles`` | 5 | episode length in cycles |
    | ``random_start`` | True | random initial phase |
    | ``render_mode`` | None | ``"rgb_array"`` |

    Attributes used by the action representations and training: ``muscle_names``, ``n_muscles``,
    ``profile``, ``loaded``, ``reference``, ``control_dt``, ``frame_skip``, ``obs_dict()``.
    """

    config_class: ClassVar[type] = WalkConfig
    reward_term_names: ClassVar[tuple[str, ...]] = ("imitation",)

    def _reward(self, errors: dict):
        return walk_reward(errors["position_sq"], errors["velocity_sq"], errors["concerned_sq"], self.config.reward)
