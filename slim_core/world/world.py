"""The batched Panda tabletop world: N MuJoCo simulations stepped together.

Physics runs in C on MuJoCo's batch thread pool (``mujoco.batch.Batch``); everything
the controller needs (site pose, joint axes and anchors, the mass matrix) is read
from bound arrays, so the operational space controller is a handful of batched numpy
operations for all N worlds at once. Autoreset is Gymnasium's SAME_STEP mode: a world
whose episode ends is reset inside ``step``, which returns the new episode's first
observation in ``obs`` and the last one of the old episode in ``final_obs``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import batch as mjbatch
from scipy.spatial.transform import Rotation

from slim_core.layout import ACTION, ACTION_DIM, CUBE_STATE, OBS, OBS_DIM
from slim_core.safety import SafetyChecker, SafetyConfig, indicator
from slim_core.world import model as panda
from slim_core.world.osc import OscGains, osc_torques, orientation_error
from slim_core.world.rotations import quat_to_mat, random_rotations

_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL.value
_STAGE_POS = mujoco.mjtStage.mjSTAGE_POS.value
_IK_ITERATIONS, _IK_TOLERANCE, _IK_DAMPING = 100, 1e-4, 0.05  # held starts: m and rad, damping in m
_REST_SPEED = 1e-3  # m/s and rad/s: a cube this slow has settled


def _require_int(name: str, value, low: int, high: int | None = None) -> None:
    """ValueError naming ``name`` unless value is an integer in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be {'in ' + str(low) + '..' + str(high) if high is not None else '>= ' + str(low)}, got {value}")


def _require_real(name: str, value, positive: bool = False) -> None:
    """ValueError naming ``name`` unless value is a finite real number (> 0 when ``positive``, else >= 0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if (positive and value <= 0) or value < 0:
        raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value}")


# Columns of the observation that ``observe`` fills (``slim_core.layout.OBS``).
_ARM_POS, _OPENING = slice(OBS["joint_pos"].start, OBS["joint_pos"].stop - 1), OBS["joint_pos"].stop - 1
_ARM_VEL, _OPENING_RATE = slice(OBS["joint_vel"].start, OBS["joint_vel"].stop - 1), OBS["joint_vel"].stop - 1
_CUBE_POSE = slice(OBS["object_pos"].start, OBS["object_quat"].stop)
_TOOL_TWIST = slice(OBS["ee_linvel"].start, OBS["ee_angvel"].stop)
if _CUBE_POSE.stop - _CUBE_POSE.start != 7 or _TOOL_TWIST.stop - _TOOL_TWIST.start != 6:
    raise RuntimeError("observe gathers the cube's pose and the tool's twist as adjacent fields of the layout")


@dataclass(frozen=True)
class _CubeIndices:
    """Where one cube of each world (the active one, for ``observe``) lives in MuJoCo's arrays: (N, 7) qpos, (N, 3) linear and angular qvel columns, (N,) body."""

    qpos: np.ndarray
    linvel: np.ndarray
    angvel: np.ndarray
    body: np.ndarray


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[[0, 1, 2], [1, 2, 0], [2, 0, 1]], _LEVI_CIVITA[[0, 2, 1], [2, 1, 0], [1, 0, 2]] = 1.0, -1.0


NO_TIME_LIMIT = 10**9
"""``episode_steps`` of a world that never resets on time (1.6 years at 20 Hz)."""


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines the world. Defaults follow the paper's setup."""

    n_cubes: int = 1
    """cubes on the table: 1 for skill learning, 3 for rearrangement."""
    control_hz: float = 20.0
    """policy/control rate. 20 Hz is the usual rate for learned Panda skills: slow enough
    that one action visibly moves the arm, fast enough for contact-rich pushing."""
    physics_dt: float = 0.002
    """MuJoCo time step (s): 2 ms keeps finger-cube contacts stable with the implicitfast integrator."""
    osc_substeps: int = 5
    """physics steps between operational-space torque updates (5 x 2 ms = 100 Hz torque loop;
    torques are held in between)."""
    episode_steps: int = 200
    """control steps per episode (time limit: truncation, bootstrapped by learners); NO_TIME_LIMIT
    for worlds that evaluation or the ROS graph drive, where only a plan's budget ends a run."""
    max_delta_pos: float = 0.03
    """tool displacement commanded by |a_arm_pos| = 1 in one control step (m): 0.6 m/s at 20 Hz."""
    max_delta_rot: float = 0.1
    """tool rotation commanded by |a_arm_rot| = 1 in one control step (rad): 2 rad/s at 20 Hz."""
    gains: OscGains = field(default_factory=OscGains)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    cube_area_center: tuple[float, float] = (0.5, 0.0)
    """centre of the square where cubes start (m, world x, y)."""
    cube_area_size: float = 0.24
    """side of that square (m): the paper's 24 x 24 cm."""
    terminate_on_object_off_table: bool = True
    """end the episode (not bootstrapped) when a cube leaves the table."""
    settle_max_s: float = 1.0
    """at reset, cubes dropped in a random orientation tip onto a face; the physics runs
    (arm held) until every cube is at rest or this much simulated time has passed, so
    episodes start from rest and coverage counts only what the robot did."""
    held_start_prob: float = 0.0
    """share of resets that start with the active cube on the table between the closed fingers
    (the cube turned about the vertical to face them, the arm posed by inverse kinematics): a
    training curriculum that shows the learner what a grasp does; 0 = every reset from the
    ready pose, as the paper and every evaluation."""

    def __post_init__(self) -> None:
        # Each field on its own first, so the error names it (a bad control_hz would otherwise
        # surface as a division by zero in substeps_per_control).
        _require_int("n_cubes", self.n_cubes, 1, 8)
        _require_int("osc_substeps", self.osc_substeps, 1)
        _require_int("episode_steps", self.episode_steps, 1)
        for name in ("control_hz", "physics_dt", "max_delta_pos", "max_delta_rot", "cube_area_size"):
            _require_real(name, getattr(self, name), positive=True)
        _require_real("settle_max_s", self.settle_max_s)
        _require_real("held_start_prob", self.held_start_prob)
        if not 0.0 <= self.held_start_prob <= 1.0:
            raise ValueError(f"held_start_prob must be in [0, 1], got {self.held_start_prob!r}")
        if not isinstance(self.terminate_on_object_off_table, bool):
            raise ValueError(f"terminate_on_object_off_table must be a bool, got {self.terminate_on_object_off_table!r}")
        if not isinstance(self.gains, OscGains) or not isinstance(self.safety, SafetyConfig):
            raise ValueError("gains must be an OscGains and safety a SafetyConfig")
        center = np.asarray(self.cube_area_center, dtype=object).reshape(-1)
        if center.size != 2:
            raise ValueError(f"cube_area_center must be (x, y), got {self.cube_area_center!r}")
        for value in center:
            _require_real("cube_area_center", value)
        # The whole start square on the table, with room for a cube's half diagonal at its edges.
        low = np.asarray(panda.TABLE_CENTER_XY) - np.asarray(panda.TABLE_HALF[:2]) + np.sqrt(2) * panda.CUBE_HALF
        high = np.asarray(panda.TABLE_CENTER_XY) + np.asarray(panda.TABLE_HALF[:2]) - np.sqrt(2) * panda.CUBE_HALF
        half = self.cube_area_size / 2
        if np.any(center.astype(float) - half < low) or np.any(center.astype(float) + half > high):
            raise ValueError(f"cube_area_center {tuple(self.cube_area_center)} with cube_area_size {self.cube_area_size} "
                             f"puts cubes off the table (x {low[0]:.3f}..{high[0]:.3f}, y {low[1]:.3f}..{high[1]:.3f} m)")
        if self.substeps_per_control % self.osc_substeps:
            raise ValueError(
                f"physics steps per control step ({self.substeps_per_control}) must be a multiple of osc_substeps ({self.osc_substeps})"
            )

    @property
    def substeps_per_control(self) -> int:
        n = round(1.0 / (self.control_hz * self.physics_dt))
        if n < 1 or abs(n * self.physics_dt * self.control_hz - 1.0) > 1e-6:
            raise ValueError(
                f"1/control_hz must be a whole number of physics steps: control_hz={self.control_hz}, physics_dt={self.physics_dt}"
            )
        return n

    @property
    def control_dt(self) -> float:
        return self.substeps_per_control * self.physics_dt


@dataclass
class StepResult:
    """What one control step of N worlds returns. Shapes are (N, ...)."""

    obs: np.ndarray
    """(N, 42) observation after the step; for worlds that were reset, the new episode's first."""
    unsafe: np.ndarray
    """(N,) bool, the paper's I(s') (five constraints) of the state the action led to."""
    constraints: dict[str, np.ndarray]
    """constraint name -> (N,) bool, which constraints fired in that state."""
    terminated: np.ndarray
    """(N,) bool, the episode ended (a cube fell off the table): do not bootstrap."""
    truncated: np.ndarray
    """(N,) bool, the time limit cut the episode: bootstrap from final_obs."""
    final_obs: np.ndarray
    """(N, 42) the state the action led to, before any reset (== obs where not done)."""
    object_off_table: np.ndarray
    """(N,) bool, some cube left the table in this step."""
    episode_step: np.ndarray
    """(N,) int, control steps taken in the episode that this step belonged to (1..episode_steps)."""


class PandaWorld:
    """N Panda tabletop worlds stepped together.

    ``reset()`` -> (N, 42); ``step(actions (N, 7))`` -> ``StepResult``. Deterministic:
    each world draws its resets from its own random stream, spawned from ``seed``, so
    the same seed and actions give bitwise the same states for any thread count.
    """

    def __init__(self, config: WorldConfig = WorldConfig(), n_envs: int = 1, seed: int = 0, n_threads: int = 0) -> None:
        if not isinstance(config, WorldConfig):
            raise ValueError(f"config must be a WorldConfig, got {type(config).__name__}")
        _require_int("n_envs", n_envs, 1)
        _require_int("seed", seed, 0)
        _require_int("n_threads", n_threads, 0)
        self.config = config
        self.n_envs = n_envs
        self.n_threads = n_threads or min(2, n_envs)
        spec = panda.SceneSpec(n_cubes=config.n_cubes, physics_dt=config.physics_dt)
        self.model = panda.build_model(spec)
        self._batch = mjbatch.Batch(self.model, nsim=n_envs, nthread=self.n_threads, persistent=True)
        self.safety = SafetyChecker(config.safety)
        self._lookup_ids()
        self._bind()
        self._seed(seed)
        self._episode_step = np.zeros(n_envs, dtype=np.int64)
        self._active = np.zeros(n_envs, dtype=np.int64)
        self._active_gather = self._gather(self._active)  # for ``observe``
        self._gripper_target = np.full(n_envs, panda.FINGER_STROKE)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _lookup_ids(self) -> None:
        m = self.model
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self.joint_names = panda.ARM_JOINTS + panda.FINGER_JOINTS
        self._arm_jnt = np.array([jid(j) for j in panda.ARM_JOINTS])
        self._arm_qpos = m.jnt_qposadr[self._arm_jnt]
        self._arm_dof = m.jnt_dofadr[self._arm_jnt]
        self._arm_damping = m.dof_damping[self._arm_dof].copy()
        self._finger_jnt = np.array([jid(j) for j in panda.FINGER_JOINTS])
        self._finger_qpos = m.jnt_qposadr[self._finger_jnt]
        self._finger_dof = m.jnt_dofadr[self._finger_jnt]
        cubes = np.array([jid(f"cube{k}_joint") for k in range(self.config.n_cubes)])
        self._cube_qpos = m.jnt_qposadr[cubes]  # 7 each: pos + quat
        self._cube_dof = m.jnt_dofadr[cubes]  # 6 each: world linear, body-frame angular
        self._cube_body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"cube{k}") for k in range(self.config.n_cubes)])
        self._tcp = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE)
        self._tcp_body = m.site_bodyid[self._tcp]
        if np.any(m.site_quat[self._tcp] != [1.0, 0.0, 0.0, 0.0]):
            raise RuntimeError("the tool site must share its body's orientation (ee_quat is read from the body)")
        self._self_collision = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, panda.SELF_COLLISION_SENSOR)]
        self._arm_actuators = np.arange(7)
        self._finger_actuators = np.arange(7, 9)
        # Dense arm block of the mass matrix gathered from MuJoCo's compressed M:
        # fill M with 1..nC, let mj_fullM place them, read back where each entry lands.
        data = mujoco.MjData(m)
        data.M[:] = np.arange(1, data.M.size + 1)
        dense = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, data, dense)
        arm_block = dense[np.ix_(self._arm_dof, self._arm_dof)].astype(np.int64)
        if np.any(arm_block == 0):
            raise RuntimeError("arm mass-matrix block is not dense: unexpected kinematic tree")
        self._mass_gather = arm_block - 1

    def _bind(self) -> None:
        b = self._batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._site_xpos, self._site_xmat = b.bind("site_xpos"), b.bind("site_xmat")
        self._xaxis, self._xanchor = b.bind("xaxis"), b.bind("xanchor")
        self._xmat, self._xquat = b.bind("xmat"), b.bind("xquat")
        self._mass = b.bind("M")
        self._sensordata = b.bind("sensordata")

    def _seed(self, seed: int | None) -> None:
        streams = np.random.SeedSequence(seed).spawn(self.n_envs)
        self._rngs = [np.random.default_rng(s) for s in streams]

    # ------------------------------------------------------------------ public API
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every world; with ``seed``, reseed their random streams first. -> (N, 42)."""
        if seed is not None:
            self._seed(seed)
        self.reset_envs(np.arange(self.n_envs))
        return self.observe()

    def reset_envs(self, ids: np.ndarray, seed: int | None = None) -> None:
        """Reset the worlds ``ids``: fixed arm pose, open gripper, random cube poses."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            return
        if seed is not None:
            for i, s in zip(ids, np.random.SeedSequence(seed).spawn(len(ids))):
                self._rngs[i] = np.random.default_rng(s)
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE.value)
        self._qpos[np.ix_(ids, self._arm_qpos)] = panda.READY_POSE
        self._qpos[np.ix_(ids, self._finger_qpos)] = panda.FINGER_STROKE
        for i in ids:
            poses = sample_cube_poses(self._rngs[i], self.config.n_cubes, self.config.cube_area_center, self.config.cube_area_size)
            for k, adr in enumerate(self._cube_qpos):
                self._qpos[i, adr : adr + 7] = poses[k]
        self._qvel[ids] = 0.0
        self._ctrl[ids] = 0.0
        self._ctrl[np.ix_(ids, self._finger_actuators)] = panda.FINGER_STROKE
        self._gripper_target[ids] = panda.FINGER_STROKE
        self._episode_step[ids] = 0
        self._batch.forward(ids, stage=_STAGE_VEL)
        self._settle(ids)
        if self.config.held_start_prob > 0.0:  # no draw otherwise: the random streams stay the paper setup's
            held = ids[np.array([self._rngs[i].random() < self.config.held_start_prob for i in ids], dtype=bool)]
            if held.size:
                self._start_holding(held)

    def _start_holding(self, ids: np.ndarray) -> None:
        """Pose the worlds ``ids`` (just reset, at rest) with the active cube between the closing fingers.

        The cube turns about the vertical until a face looks along the fingers' axis (at most
        45 degrees); damped least squares then moves the arm from the ready pose until the tool
        centre point is at the cube's centre with the ready orientation (kinematics only); the
        fingers start 1 mm off the faces, squeezing, with the gripper commanded closed.
        """
        cube_q = self._cube_qpos[self._active[ids]][:, None]
        quat = self._qpos[ids[:, None], cube_q + np.arange(3, 7)]
        rot = quat_to_mat(quat)
        up = np.abs(rot[:, 2, :]).argmax(axis=1)
        side = rot[np.arange(len(ids)), :, (up + 1) % 3]  # a horizontal face normal
        finger_axis = self._xaxis[ids, self._finger_jnt[0]]
        turn = np.arctan2(finger_axis[:, 1], finger_axis[:, 0]) - np.arctan2(side[:, 1], side[:, 0])
        turn = (turn + np.pi / 4) % (np.pi / 2) - np.pi / 4
        turned = Rotation.from_rotvec(np.outer(turn, [0.0, 0.0, 1.0])) * Rotation.from_quat(quat, scalar_first=True)
        self._qpos[ids[:, None], cube_q + np.arange(3, 7)] = turned.as_quat(scalar_first=True)
        target = self._qpos[ids[:, None], cube_q + np.arange(3)]
        goal_rot = self._site_xmat[ids, self._tcp].reshape(-1, 3, 3).copy()
        for _ in range(_IK_ITERATIONS):
            self._batch.forward(ids, stage=_STAGE_POS)
            pos = self._site_xpos[ids, self._tcp]
            error = np.concatenate([target - pos, orientation_error(goal_rot, self._site_xmat[ids, self._tcp].reshape(-1, 3, 3))], axis=1)
            if np.abs(error).max() < _IK_TOLERANCE:
                break
            jac = self._jacobian(pos, ids)
            step = np.einsum("nji,nj->ni", jac, np.linalg.solve(jac @ jac.transpose(0, 2, 1) + _IK_DAMPING**2 * np.eye(6), error[..., None])[..., 0])
            q = self._qpos[np.ix_(ids, self._arm_qpos)] + np.clip(step, -0.2, 0.2)
            self._qpos[np.ix_(ids, self._arm_qpos)] = np.clip(q, panda.JOINT_LOWER, panda.JOINT_UPPER)
        else:
            raise RuntimeError(f"inverse kinematics did not place the tool at the cube (error {np.abs(error).max():.2g})")
        self._qpos[np.ix_(ids, self._finger_qpos)] = panda.CUBE_HALF + 0.001
        self._ctrl[np.ix_(ids, self._finger_actuators)] = panda.CUBE_HALF - 0.003  # a 4.5 N squeeze; step() ramps it on to closed
        self._gripper_target[ids] = 0.0
        self._batch.forward(ids, stage=_STAGE_VEL)
        self._settle(ids)

    def _settle(self, ids: np.ndarray) -> None:
        """Step the worlds ``ids`` (arm held by gravity compensation) until their cubes rest."""
        chunk = self.config.substeps_per_control
        moving = ids
        cube_dofs = (self._cube_dof[:, None] + np.arange(6)).ravel()
        for _ in range(int(np.ceil(self.config.settle_max_s / self.config.control_dt))):
            self.step_physics(chunk, moving)  # placed at rest: step before judging
            moving = moving[np.abs(self._qvel[np.ix_(moving, cube_dofs)]).max(axis=1) > _REST_SPEED]
            if moving.size == 0:
                return

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per world for one control step. actions: (N, 7), see ``ACTION``.

        Values outside [-1, 1] are clipped. NaN/Inf, a wrong shape or anything but real numbers (strings,
        complex, bools, integers beyond int64) raise ValueError
        before anything changes.
        """
        actions = self._validated(actions)
        cfg = self.config
        # Reference for this control step: from the current pose to the pose moved by the scaled
        # delta, at constant twist. Each torque update aims at where the reference is when the
        # update starts, so the tool tracks the ramp and ends the step moved by the delta
        # (aiming at the step's end pose instead overshoots a held action by ~15 %).
        pos, rot = self._tcp_pose()
        delta = np.concatenate([cfg.max_delta_pos * actions[:, ACTION["arm_pos"]], cfg.max_delta_rot * actions[:, ACTION["arm_rot"]]], axis=1)
        updates = cfg.substeps_per_control // cfg.osc_substeps
        reference_twist = delta / cfg.control_dt
        rotation_per_update = Rotation.from_rotvec(delta[:, 3:] / updates).as_matrix()
        goal_rot = rot
        self._gripper_target = np.where(actions[:, ACTION["gripper"]][:, 0] > 0.0, 0.0, panda.FINGER_STROKE)
        # The finger servos' set point runs toward the target at the finger speed, one stretch per update:
        # after k updates it is k stretches along, or there.
        fingers = self._ctrl[:, self._finger_actuators]
        to_target = self._gripper_target[:, None] - fingers
        finger_step = panda.FINGER_SPEED * cfg.osc_substeps * cfg.physics_dt
        for k in range(updates):
            self._apply_osc(pos + delta[:, :3] * (k / updates), goal_rot, reference_twist)
            goal_rot = rotation_per_update @ goal_rot
            reach = (k + 1) * finger_step
            self._ctrl[:, self._finger_actuators] = fingers + np.minimum(np.maximum(to_target, -reach), reach)
            self.step_physics(cfg.osc_substeps)
        self._episode_step += 1

        final_obs = self.observe()
        constraints = self.safety.evaluate(final_obs, self.self_collisions())
        off_table = self.objects_off_table()
        terminated = off_table & cfg.terminate_on_object_off_table
        truncated = (self._episode_step >= cfg.episode_steps) & ~terminated
        result = StepResult(
            obs=final_obs,
            unsafe=indicator(constraints),
            constraints=constraints,
            terminated=terminated,
            truncated=truncated,
            final_obs=final_obs,
            object_off_table=off_table,
            episode_step=self._episode_step.copy(),
        )
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            self.reset_envs(done)
            result.obs = final_obs.copy()
            result.obs[done] = self.observe()[done]
        return result

    def observe(self) -> np.ndarray:
        """The (N, 42) observation of the current state (see ``slim_core.layout.OBS``)."""
        obs = np.empty((self.n_envs, OBS_DIM))
        qpos, qvel = self._qpos, self._qvel
        obs[:, _ARM_POS] = qpos[:, self._arm_qpos]
        obs[:, _OPENING] = qpos[:, self._finger_qpos].sum(axis=1)
        obs[:, _ARM_VEL] = qvel[:, self._arm_dof]
        obs[:, _OPENING_RATE] = qvel[:, self._finger_dof].sum(axis=1)
        obs[:, _CUBE_POSE], obs[:, OBS["object_linvel"]], obs[:, OBS["object_angvel"]] = self._cube_fields(*self._active_gather)
        pos = self._site_xpos[:, self._tcp]
        obs[:, OBS["ee_pos"]] = pos
        tool_quat = self._xquat[:, self._tcp_body]  # MuJoCo's own, normalised; sign chosen so that w >= 0
        obs[:, OBS["ee_quat"]] = tool_quat * np.where(tool_quat[:, :1] < 0, -1.0, 1.0)
        obs[:, _TOOL_TWIST] = (self._jacobian(pos) @ qvel[:, self._arm_dof, None])[..., 0]
        return obs

    def _cube_fields(self, rows: np.ndarray, cube: "_CubeIndices") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 7) pose, (N, 3) linear and (N, 3) angular velocity (world frame) of the cube ``cube``
        indexes in each world ``rows`` names."""
        pose = self._qpos[rows, cube.qpos]  # position and quaternion, adjacent in both
        # MuJoCo gives a free body's angular velocity in its own frame; rotate it to the world.
        cube_rot = self._xmat[rows[:, 0], cube.body].reshape(-1, 3, 3)
        return pose, self._qvel[rows, cube.linvel], (cube_rot @ self._qvel[rows, cube.angvel][..., None])[..., 0]

    def object_states(self) -> np.ndarray:
        """(N, n_cubes, 13): every cube's ``slim_core.layout.CUBE_STATE``, the fields the observation
        gives its active cube (``observe``)."""
        states = np.empty((self.n_envs, self.config.n_cubes, CUBE_STATE.dim))
        for k in range(self.config.n_cubes):
            pose, linvel, angvel = self._cube_fields(*self._gather(np.full(self.n_envs, k)))
            states[:, k] = np.concatenate([pose, linvel, angvel], axis=1)  # CUBE_STATE's order
        return states

    def object_poses(self) -> np.ndarray:
        """(N, n_cubes, 7): every cube's position and (w, x, y, z) quaternion."""
        return self._qpos[:, self._cube_qpos[:, None] + np.arange(7)].copy()

    def objects_off_table(self) -> np.ndarray:
        """(N,) bool: some cube has fallen below the table top or off its edges."""
        pos = self._qpos[:, self._cube_qpos[:, None] + np.arange(3)]
        cx, cy = panda.TABLE_CENTER_XY
        hx, hy, _ = panda.TABLE_HALF
        off = (
            (pos[..., 2] < panda.TABLE_TOP - panda.CUBE_HALF)
            | (np.abs(pos[..., 0] - cx) > hx)
            | (np.abs(pos[..., 1] - cy) > hy)
        )
        return off.any(axis=1)

    def set_active_object(self, index: np.ndarray | int) -> None:
        """Which cube the observation and the reach target describe, per world."""
        index = np.broadcast_to(np.asarray(index, dtype=np.int64), (self.n_envs,))
        if np.any((index < 0) | (index >= self.config.n_cubes)):
            raise ValueError(f"object index must be in 0..{self.config.n_cubes - 1}, got {index}")
        self._active = index.copy()
        self._active_gather = self._gather(self._active)  # for ``observe``

    def _gather(self, cube_of_world: np.ndarray) -> tuple[np.ndarray, "_CubeIndices"]:
        """(N, 1) world rows and the qpos / qvel columns and bodies of cube ``cube_of_world[i]`` in world i."""
        qpos, dof = self._cube_qpos[cube_of_world], self._cube_dof[cube_of_world]
        columns = _CubeIndices(qpos=qpos[:, None] + np.arange(7), linvel=dof[:, None] + np.arange(3),
                               angvel=dof[:, None] + np.arange(3, 6), body=self._cube_body[cube_of_world])
        return np.arange(self.n_envs)[:, None], columns

    def set_object_poses(self, ids: np.ndarray, poses: np.ndarray) -> None:
        """Place cubes: poses (len(ids), n_cubes, 7), at rest; recomputes the derived state."""
        ids = np.asarray(ids, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape != (len(ids), self.config.n_cubes, 7) or not np.all(np.isfinite(poses)):
            raise ValueError(f"poses must be finite with shape {(len(ids), self.config.n_cubes, 7)}, got {poses.shape}")
        poses[..., 3:] /= np.linalg.norm(poses[..., 3:], axis=-1, keepdims=True)
        for k, (qadr, vadr) in enumerate(zip(self._cube_qpos, self._cube_dof)):
            self._qpos[np.ix_(ids, qadr + np.arange(7))] = poses[:, k]
            self._qvel[np.ix_(ids, vadr + np.arange(6))] = 0.0
        self._batch.forward(ids, stage=_STAGE_VEL)

    def set_observed_state(self, ids: np.ndarray, obs: np.ndarray, finger_setpoint: np.ndarray | None = None,
                           finger_pos: np.ndarray | None = None, finger_vel: np.ndarray | None = None) -> None:
        """Place the worlds ``ids`` in the state that (len(ids), 42) observations describe.

        Arm joints and velocities as observed, the active cube at its observed pose and
        velocity. The observation carries the gripper's opening, not how it splits between the
        fingers: each finger at half of it, or at ``finger_pos`` (len(ids), 2) (m; a finger
        blocked by the table or a cube, the other at the end of its stroke), whose rows must sum
        to the opening; the opening rate goes to the fingers off the ends of their stroke (a
        finger there is stopped), or is ``finger_vel`` (len(ids), 2) (m/s, summing to it). The finger servos hold the fingers where they are, or aim at
        ``finger_setpoint`` (len(ids),) per finger (m), which the observation does not carry
        either. For models of the robot that start from what a sensor reports (the safety
        monitor's twin); cubes other than the active one keep their poses.
        """
        ids = np.asarray(ids, dtype=np.int64)
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (len(ids), OBS_DIM) or not np.all(np.isfinite(obs)):
            raise ValueError(f"observations must be finite with shape {(len(ids), OBS_DIM)}, got {obs.shape}")
        setpoint = None if finger_setpoint is None else np.asarray(finger_setpoint, dtype=np.float64)
        if setpoint is not None and (setpoint.shape != (len(ids),) or not np.all(np.isfinite(setpoint))):
            raise ValueError(f"finger_setpoint must be {len(ids)} finite values, got shape {setpoint.shape}")
        joint_pos, joint_vel = OBS.get(obs, "joint_pos"), OBS.get(obs, "joint_vel")
        if finger_pos is None:
            fingers = np.repeat(joint_pos[:, 7:] / 2, 2, axis=1)
            rate = np.repeat(joint_vel[:, 7:] / 2, 2, axis=1)
        else:
            fingers = np.asarray(finger_pos, dtype=np.float64)
            if fingers.shape != (len(ids), 2) or not np.all(np.isfinite(fingers)) or np.any(
                    np.abs(fingers.sum(axis=1) - joint_pos[:, 7]) > 1e-9):
                raise ValueError(f"finger_pos must be ({len(ids)}, 2) finite positions summing to the observed opening")
            free = (fingers > 1e-6) & (fingers < panda.FINGER_STROKE - 1e-6)
            free[~free.any(axis=1)] = True  # both at an end: the (then tiny) observed rate split in half
            rate = joint_vel[:, 7:] * free / free.sum(axis=1, keepdims=True)
        if finger_vel is not None:
            rate = np.asarray(finger_vel, dtype=np.float64)
            if rate.shape != (len(ids), 2) or not np.all(np.isfinite(rate)) or np.any(
                    np.abs(rate.sum(axis=1) - joint_vel[:, 7]) > 1e-9):
                raise ValueError(f"finger_vel must be ({len(ids)}, 2) finite velocities summing to the observed opening rate")
        self._qpos[np.ix_(ids, self._arm_qpos)] = joint_pos[:, :7]
        self._qvel[np.ix_(ids, self._arm_dof)] = joint_vel[:, :7]
        self._qpos[np.ix_(ids, self._finger_qpos)] = fingers
        self._qvel[np.ix_(ids, self._finger_dof)] = rate
        self._ctrl[np.ix_(ids, self._finger_actuators)] = joint_pos[:, 7:] / 2 if setpoint is None else setpoint[:, None]
        cube_q, cube_v = self._cube_qpos[self._active[ids]], self._cube_dof[self._active[ids]]
        quat = OBS.get(obs, "object_quat") / np.linalg.norm(OBS.get(obs, "object_quat"), axis=-1, keepdims=True)
        self._qpos[ids[:, None], cube_q[:, None] + np.arange(3)] = OBS.get(obs, "object_pos")
        self._qpos[ids[:, None], cube_q[:, None] + np.arange(3, 7)] = quat
        self._qvel[ids[:, None], cube_v[:, None] + np.arange(3)] = OBS.get(obs, "object_linvel")
        # The observation gives the cube's angular velocity in the world frame; MuJoCo wants its own.
        body_angvel = np.einsum("nji,nj->ni", quat_to_mat(quat), OBS.get(obs, "object_angvel"))
        self._qvel[ids[:, None], cube_v[:, None] + np.arange(3, 6)] = body_angvel
        self._episode_step[ids] = 0
        self._batch.forward(ids, stage=_STAGE_VEL)

    def gripper_state(self) -> np.ndarray:
        """(N, 5) what the observation lacks of the gripper (``slim_core.layout.GRIPPER_STATE``): the
        fingers' positions and velocities, and their servos' set point (both servos share it)."""
        return np.concatenate([self._qpos[:, self._finger_qpos], self._qvel[:, self._finger_dof],
                               self._ctrl[:, self._finger_actuators[:1]]], axis=1)

    def joint_positions(self) -> np.ndarray:
        """(N, 9): 7 arm joints and the two finger joints, in ``joint_names`` order."""
        return self._qpos[:, np.concatenate([self._arm_qpos, self._finger_qpos])].copy()

    def joint_velocities(self) -> np.ndarray:
        """(N, 9), in ``joint_names`` order."""
        return self._qvel[:, np.concatenate([self._arm_dof, self._finger_dof])].copy()

    def self_collisions(self) -> np.ndarray:
        """(N,) bool: robot-robot contacts in the current state."""
        return self._sensordata[:, self._self_collision] > 0

    def step_physics(self, nstep: int, ids: np.ndarray | None = None) -> None:
        """Advance the worlds ``ids`` (default all) by ``nstep`` physics steps under their current controls."""
        self._batch.step(ids, nstep=nstep, stage=_STAGE_VEL)

    def physics_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of every world's MuJoCo qpos (N, nq), qvel (N, nv) and ctrl (N, nu)."""
        return self._qpos.copy(), self._qvel.copy(), self._ctrl.copy()

    @property
    def time(self) -> np.ndarray:
        """(N,) simulated time of each world (s)."""
        return self._batch.bind("time").copy()

    def close(self) -> None:
        self._batch = None

    # ------------------------------------------------------------------ internals
    def _validated(self, actions: np.ndarray) -> np.ndarray:
        raw = np.asarray(actions)
        if raw.dtype.kind not in "iuf":  # strings, complex, bools and objects (ints beyond int64) are not actions
            raise ValueError(f"actions must be real numbers, got dtype {raw.dtype}; nothing was applied")
        actions = raw.astype(np.float64)
        if actions.shape != (self.n_envs, ACTION_DIM):
            raise ValueError(f"actions must have shape ({self.n_envs}, {ACTION_DIM}), got {actions.shape}")
        bad = ~np.isfinite(actions)
        if bad.any():
            rows = sorted(set(np.nonzero(bad)[0].tolist()))
            raise ValueError(f"actions contain NaN or Inf (world rows {rows[:8]}); nothing was applied")
        return np.clip(actions, -1.0, 1.0)

    def _tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self._site_xpos[:, self._tcp].copy(), self._site_xmat[:, self._tcp].reshape(-1, 3, 3).copy()

    def _jacobian(self, point: np.ndarray, ids: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(N, 6, 7) geometric Jacobian of ``point`` (one per world ``ids``, default all) on the hand
        w.r.t. the arm joints.

        For a hinge with world axis w through anchor p: linear column w x (point - p),
        angular column w.
        """
        axis = self._xaxis[ids][:, self._arm_jnt]
        anchor = self._xanchor[ids][:, self._arm_jnt]
        transposed = np.empty(axis.shape[:2] + (6,))  # J^T, (N, 7, 6): one column of J per joint
        # w x (point - p) as one contraction with the Levi-Civita symbol: a third of the time of cross()
        # here, and the same numbers (its other terms are exact zeros).
        np.einsum("ijk,nmj,nmk->nmi", _LEVI_CIVITA, axis, point[:, None, :] - anchor, out=transposed[..., :3])
        transposed[..., 3:] = axis
        return transposed.transpose(0, 2, 1)

    def _apply_osc(self, goal_pos: np.ndarray, goal_rot: np.ndarray, reference_twist: np.ndarray) -> None:
        pos, rot = self._site_xpos[:, self._tcp], self._site_xmat[:, self._tcp].reshape(-1, 3, 3)  # read before stepping on
        error = np.concatenate([goal_pos - pos, orientation_error(goal_rot, rot)], axis=1)
        tau = osc_torques(
            jacobian=self._jacobian(pos),
            mass=self._mass[:, self._mass_gather],
            qpos=self._qpos[:, self._arm_qpos],
            qvel=self._qvel[:, self._arm_dof],
            pose_error=error,
            reference_twist=reference_twist,
            posture=panda.READY_POSE,
            damping=self._arm_damping,
            gains=self.config.gains,
        )
        # Two ufuncs rather than np.clip, whose Python wrapper costs more than the clipping for one world.
        self._ctrl[:, self._arm_actuators] = np.minimum(np.maximum(tau, -panda.JOINT_TORQUE_MAX), panda.JOINT_TORQUE_MAX)


def sample_cube_poses(rng: np.random.Generator, n_cubes: int, center: tuple[float, float], size: float) -> np.ndarray:
    """(n_cubes, 7) start poses: positions uniform in the square, orientations uniform on SO(3).

    Each cube is lifted so that its lowest corner is 1 mm above the table (it then drops
    and settles), and cubes are resampled until no two can touch (centres further apart
    than the cube's diagonal).
    """
    min_gap = 2 * np.sqrt(3) * panda.CUBE_HALF + 0.005
    for _ in range(1000):
        xy = np.asarray(center) + rng.uniform(-size / 2, size / 2, size=(n_cubes, 2))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(n_cubes) * 1e3
        if gaps.min() > min_gap:
            break
    else:
        raise ValueError(f"cannot place {n_cubes} cubes apart in a {size} m square")
    quats = random_rotations(rng, n_cubes)
    half_height = panda.CUBE_HALF * np.abs(quat_to_mat(quats)[:, 2, :]).sum(axis=1)
    z = panda.TABLE_TOP + half_height + 0.001
    return np.concatenate([xy, z[:, None], quats], axis=1)
