"""The safety monitor's decision: forward, clamp or replace each arm command.

The monitor predicts with a twin of the world (``BrakingPredictor``): a ``PandaWorld`` set
to the observed state, joint and tool velocities included, plays the command for one
control step and then holds, step after step (at least ``min_brake_steps``), until the arm
has braked. A command is safe when no state of that whole trajectory fires the training
indicator I(s) (``slim_core.safety``) with tightened thresholds (``MonitorConfig``: the
margins absorb what the observation does not carry, the solver's warm start; the finger servos'
set point and how the opening splits between the fingers are taken from the gripper state when the
robot reports it (``SafetyMonitor.observe``), else predicted every way that matters:
``_finger_variants``),
and when what a held arm still does afterwards stays clear too: its
remaining velocity carried on for ``settle_s``, and the null-space posture term's drift
toward the ready pose with the tool held (``PostureDrift``), checked for joint limits and
self-collision.

Why this holds: a forwarded command was judged together with the holds that follow it, so
from the state it leads to, a hold is known to be safe. When the next command is unsafe,
and no fraction of it is, the monitor sends that hold; a command the monitor lets through
therefore never leads into an unsafe state (exactly so when the twin is the world, as in
``slim bench safety``).

Otherwise the arm delta is scaled down (clamped) to the largest fraction on a fixed grid
whose trajectory is safe; when no fraction is, the command is replaced by a hold. A state
can already be outside a position constraint (the tool below the workspace floor after a
push, a joint inside its margin). There, a trajectory counts as safe for that constraint
when it goes no deeper than the state is now, so the arm can always be driven back.
Anything the monitor cannot judge (no observation, NaN, a wrong shape, a prediction that
comes out non-finite) is replaced by a hold: it fails closed.

Judging ahead (``SafetyMonitor.judge_ahead``): the prediction need not wait for the command. Once
a command is sent, the monitor predicts the next observation (the sent command played for one
control step from the reported state), asks the executor's policy for the command it will send
there, and judges that command with the same rollouts, before either arrives. When the
observation and then the command come as predicted (within ``slim_core.runtime.ahead.STATE_TOLERANCE``
and ``AHEAD_COMMAND_TOLERANCE``), the decision made ahead is taken at once (forwarded, clamped by the
same fraction, or the same hold); anything else (a new skill, a reset) is judged when it arrives.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field, replace
from typing import TypeVar

import mujoco
import numpy as np

from slim_core.layout import ACTION_DIM, ARM, GRIPPER, GRIPPER_STATE, OBS, OBS_DIM
from slim_core.runtime.ahead import OneStepAhead, Prediction, twin_config
from slim_core.safety import CONSTRAINTS, SafetyChecker, SafetyConfig, SelfCollisionChecker
from slim_core.world import model as panda
from slim_core.world.osc import OscGains
from slim_core.world.world import PandaWorld, WorldConfig

FORWARD, CLAMP, REPLACE = "forward", "clamp", "replace"
# Constraints with a depth (how far a state is inside the tightened limit): outside one
# already, a trajectory counts as safe for it when it goes no deeper.
POSITION_CONSTRAINTS = ("joint_position", "workspace", "self_collision")
# Constraints without one: a trajectory that fires one is unsafe, wherever the state is now.
SPEED_CONSTRAINTS = ("joint_velocity", "ee_velocity")
# A joint this close to its tightened margin (rad) may be turned away from it by a recovery command.
_NEAR_LIMIT_RAD = 0.1
# Growth of a violation depth below this is rounding, not motion (m or rad).
_DEPTH_TOLERANCE = 1e-6
# An observed tool pose this far from the forward kinematics of the observed joints (m, or
# quaternion distance) is not a state of this robot: the observation is refused.
_POSE_TOLERANCE = 1e-3
# Fingers further than this (m) from where the command sends them: their servo's set point may
# have run on to the command's end (fingers blocked by a cube or the table, pushing).
_FINGER_SETPOINT_TOLERANCE = 1e-3
# An opening that one finger at an end of its stroke would leave the other this much (m) or more
# away from half of it: the split between the fingers, which the observation lacks, is predicted too.
_FINGER_SPLIT_TOLERANCE = 1e-3
# A command judged ahead stands for the one that arrives from the predicted state (``slim_core.runtime.ahead``)
# when it is within this of the predicted command (normalized action units; float32's rounding of a
# transmitted command is up to 6e-8): orders of magnitude inside the margins (2 mm, 0.01 rad).
AHEAD_COMMAND_TOLERANCE = 1e-6
# A reported gripper state whose fingers sum this far (m, m/s) from the observed opening and its rate
# belongs to another state: refused like a tool pose off the joints' kinematics.
_GRIPPER_STATE_TOLERANCE = 1e-9

T = TypeVar("T")
Slices = Generator[None, None, T]
"""Work done in slices: each ``yield`` is a point where the caller may serve other work before the
next slice (the safety_monitor node, a new skill), or drop the rest (``close()``); the result is the
generator's return value."""


def complete(slices: Slices[T]) -> T:
    """Run work in slices (``Slices``) to its end; its result."""
    while True:
        try:
            next(slices)
        except StopIteration as done:
            return done.value


def hold_action(close_gripper: bool) -> np.ndarray:
    """(7,) action that keeps the tool where it is; the gripper keeps its last state."""
    action = np.zeros(ACTION_DIM)
    action[GRIPPER] = 1.0 if close_gripper else -1.0
    return action


@dataclass(frozen=True)
class MonitorConfig:
    """How conservatively the monitor judges commands."""

    margin_distance_m: float = 0.002
    """the workspace the prediction must stay in is this much smaller on every side (m)."""
    margin_angle_rad: float = 0.01
    """predicted joints must stay this much further from their limits than I(s) asks (rad)."""
    speed_fraction: float = 0.95
    """predicted joint and tool speeds must stay below this fraction of I(s)'s limits."""
    clearance_m: float = 0.005
    """predicted robot geoms that may collide must stay this far apart (m): a held arm creeps."""
    min_brake_steps: int = 3
    """holds always played after the command, braked or not: a slowly drifting arm can still
    reach a contact a step or two later."""
    max_brake_steps: int = 12
    """holds played after the command at most; a trajectory whose arm has not braked by then is
    unsafe. The tool brakes in 2-3, but with the tool standing the posture term can still turn a
    joint faster than ``braked_joint_speed`` for a few more (peaking about 0.2 s after the command,
    settling in 0.3-0.4 s): the twin plays those holds too rather than give up on the command, and a
    joint still turning that fast but slowing down fast enough counts as braked (``braked_joint_speed``)."""
    braked_joint_speed: float = 0.3
    """the arm counts as braked when the tool is slower than ``braked_tool_speed`` and every joint
    is slower than this (rad/s), or still turning but slowing down at least as fast as a decay
    with time constant ``settle_s`` (the posture term's turn with the tool standing: see
    ``BrakingPredictor._braking``)."""
    braked_tool_speed: float = 0.05
    """the tool's braked speed (m/s and rad/s)."""
    settle_s: float = 1.0
    """a braked arm still creeps while the controller's null-space posture term settles
    (about a second, slowing down): the last predicted state, moved on by this much of its
    joint and tool velocity, must satisfy the position constraints and be free of
    self-collision too."""
    clamp_levels: int = 11
    """fractions of the requested arm delta tried when clamping: 1.0, 0.9, ..., 0.0 (the hold)."""
    twin_threads: int = 0
    """MuJoCo threads of a twin that plays more than two rows (the clamp grid); 0 = as ``PandaWorld``
    chooses (2 here). The safety_monitor node runs 1: at real-time priority a twin on every core
    left the executor and the simulator none until it finished."""

    def __post_init__(self) -> None:
        if self.twin_threads < 0:
            raise ValueError(f"twin_threads must be >= 0, got {self.twin_threads}")
        if self.clamp_levels < 2:
            raise ValueError(f"clamp_levels must be >= 2 (1 and 0), got {self.clamp_levels}")
        if self.margin_distance_m < 0 or self.margin_angle_rad < 0:
            raise ValueError("margin_distance_m and margin_angle_rad must be >= 0")
        if not 0 < self.speed_fraction <= 1:
            raise ValueError(f"speed_fraction must be in (0, 1], got {self.speed_fraction}")
        if not 0 <= self.min_brake_steps <= self.max_brake_steps or self.max_brake_steps < 1:
            raise ValueError(f"need 0 <= min_brake_steps <= max_brake_steps and max_brake_steps >= 1, "
                             f"got {self.min_brake_steps} and {self.max_brake_steps}")
        if self.braked_joint_speed <= 0 or self.braked_tool_speed <= 0 or self.settle_s < 0:
            raise ValueError("braked_joint_speed and braked_tool_speed must be > 0, settle_s >= 0")

    def limits(self, safety: SafetyConfig) -> SafetyConfig:
        """The thresholds predictions are judged against: I(s)'s, tightened by the margins."""
        return safety.tightened(self.margin_distance_m, self.margin_angle_rad, self.speed_fraction)


@dataclass
class Trajectories:
    """What K predicted trajectories (command, then holds until braked) ran into."""

    fired: dict[str, np.ndarray]
    """constraint -> (K,) bool: fired (tightened) in some state of the trajectory."""
    depth: dict[str, np.ndarray]
    """position constraint -> (K,) deepest violation along the trajectory, its settling and its
    posture drift (m or rad; left at 0 once a trajectory fired a speed limit: it is unsafe anyway)."""
    unbraked: np.ndarray
    """(K,) bool: no constraint fired, but the arm was still moving after ``max_brake_steps`` holds."""

    def worst(self, variants: int) -> "Trajectories":
        """V x K rows, the same K candidates predicted under V assumptions (variant-major) -> K rows:
        what any of the variants ran into."""
        split = lambda rows: rows.reshape(variants, -1)  # noqa: E731
        return Trajectories({name: split(v).any(axis=0) for name, v in self.fired.items()},
                            {name: split(v).max(axis=0) for name, v in self.depth.items()},
                            split(self.unbraked).any(axis=0))


class PostureDrift:
    """Where the controller's null-space posture term carries a braked arm whose tool holds still.

    The OSC (``slim_core.world.osc``) pulls the joints toward ``READY_POSE`` through the
    dynamically consistent null-space projector N = I - Jbar J, Jbar = M^-1 J^T Lambda, so a held
    arm follows, over the next seconds, the flow dq/ds = N(q) (q_ready - q). N depends on q and
    on the mass matrix M: the path bends, and a straight line from q (or the Euclidean projector)
    can miss where it goes, e.g. an elbow that creeps into its limit while the wrist unwinds.
    ``path`` integrates the flow (Euler steps of ``STEP``, J and M recomputed at every point) up
    to s = ``STEP * STEPS``, where it has nearly converged (the offset decays like e^-s)."""

    STEP = 0.25
    STEPS = 16
    CONVERGED_RAD = 1e-4  # an Euler step smaller than this: the arm has settled, the path stands still

    def __init__(self, model: mujoco.MjModel, gains: OscGains) -> None:
        self._model, self._data = model, mujoco.MjData(model)
        self._damping = gains.singularity_regularizer  # the controller's, on J M^-1 J^T
        joint = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        arm = [joint(name) for name in panda.ARM_JOINTS]
        self._arm_qpos, self._arm_dof = model.jnt_qposadr[arm], model.jnt_dofadr[arm]
        self._arm_block = np.ix_(self._arm_dof, self._arm_dof)
        self._finger_qpos = model.jnt_qposadr[[joint(name) for name in panda.FINGER_JOINTS]]
        self._tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE)
        self._jac = np.zeros((6, model.nv))
        self._mass = np.zeros((model.nv, model.nv))

    def linearize(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arm angles + opening (8,) -> the (6, 7) tool-centre-point Jacobian (linear; angular, world
        frame) and the (7, 7) arm block of the mass matrix."""
        m, d = self._model, self._data
        d.qpos[self._arm_qpos], d.qpos[self._finger_qpos] = q[:7], q[7] / 2
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        mujoco.mj_fullM(m, d, self._mass)
        mujoco.mj_jacSite(m, d, self._jac[:3], self._jac[3:], self._tcp)
        return self._jac[:, self._arm_dof], self._mass[self._arm_block]

    def path(self, joint_pos: np.ndarray) -> np.ndarray:
        """(K, 8) arm angles + gripper opening -> (K, STEPS, 8): the flow at s = STEP, 2 STEP, ..."""
        q = np.array(joint_pos, dtype=np.float64)
        out = np.empty((len(q), self.STEPS, q.shape[1]))
        for step in range(self.STEPS):
            jac, mass = (np.array(m) for m in zip(*(self.linearize(row) for row in q)))  # (K, 6, 7), (K, 7, 7)
            minv_jt = np.linalg.solve(mass, jac.transpose(0, 2, 1))
            offset = (panda.READY_POSE - q[:, :7])[..., None]
            # Jbar J offset = M^-1 J^T Lambda (J offset): a solve on the task-space vector, no inverse formed.
            task = np.linalg.solve(jac @ minv_jt + self._damping, jac @ offset)
            move = self.STEP * (offset - minv_jt @ task)[..., 0]  # STEP N (q_ready - q)
            q[:, :7] += move
            out[:, step:] = q[:, None]
            if np.abs(move).max() < self.CONVERGED_RAD:
                break
        return out


class BrakingPredictor:
    """A twin of the world that plays K candidate commands forward, each followed by holds."""

    CLEARANCE_EVERY = 4  # points of the posture drift's path between clearance checks

    def __init__(self, config: WorldConfig, n_candidates: int, monitor: MonitorConfig) -> None:
        # The twin never ends an episode by itself, and judges with the tightened thresholds.
        twin = replace(twin_config(config), safety=monitor.limits(config.safety))
        # A command and its second finger set point are too little physics to split over threads.
        self.world = PandaWorld(twin, n_envs=n_candidates, seed=0, n_threads=1 if n_candidates <= 2 else monitor.twin_threads)
        self.monitor = monitor
        self._rows = np.arange(n_candidates)
        self._self_collision = SelfCollisionChecker(self.world.model)
        self._drift = PostureDrift(self.world.model, config.gains)
        # A turning joint counts as braking when its speed falls over one step by this factor or more.
        self._decay_per_step = float(np.exp(-config.control_dt / monitor.settle_s)) if monitor.settle_s > 0 else 0.0

    def pose_mismatch(self, obs: np.ndarray) -> float:
        """How far the tool pose in ``obs`` (42,) is from the forward kinematics of its joints."""
        self.world.set_observed_state(self._rows[:1], obs[None])
        kinematic = self.world.observe()[0]
        quat, kquat = OBS.get(obs, "ee_quat"), OBS.get(kinematic, "ee_quat")
        return max(float(np.linalg.norm(OBS.get(obs, "ee_pos") - OBS.get(kinematic, "ee_pos"))),
                   float(min(np.linalg.norm(quat - kquat), np.linalg.norm(quat + kquat))))

    def rolling_out(self, obs: np.ndarray, actions: np.ndarray, finger_setpoint: np.ndarray | None = None,
                    finger_pos: np.ndarray | None = None, finger_vel: np.ndarray | None = None) -> Slices[Trajectories]:
        """In slices of one twin step (and the posture drift): obs (42,), actions (K, 7) -> what each
        trajectory ran into; the finger servos start from ``finger_setpoint`` (K,) (m per finger), or
        hold the fingers where they are; the fingers start at ``finger_pos`` (K, 2) (m), or each at
        half the observed opening, moving at ``finger_vel`` (K, 2) (m/s), or as
        ``PandaWorld.set_observed_state`` splits the opening rate.

        A trajectory that fires a speed limit or goes non-finite is unsafe whatever else it does:
        it is not looked at further, and the rollout ends early once every one is."""
        world, cfg = self.world, self.monitor
        world.set_observed_state(self._rows, np.repeat(obs[None], len(self._rows), axis=0), finger_setpoint, finger_pos, finger_vel)
        holds = np.zeros_like(actions)
        holds[:, GRIPPER] = np.where(actions[:, GRIPPER] > 0, 1.0, -1.0)
        fired = {name: np.zeros(len(actions), dtype=bool) for name in CONSTRAINTS}
        depth = {name: np.zeros(len(actions)) for name in POSITION_CONSTRAINTS}
        step_actions = actions
        joint_speed = np.abs(OBS.get(obs, "joint_vel")[:7])[None]
        for step in range(1 + cfg.max_brake_steps):
            if step:
                yield
            result = world.step(step_actions)
            finite = np.all(np.isfinite(result.obs), axis=1)
            for name in CONSTRAINTS:
                fired[name] |= result.constraints[name] | ~finite
            judged = ~np.logical_or.reduce([fired[name] for name in SPEED_CONSTRAINTS])
            if not judged.any():
                return Trajectories(fired, depth, np.zeros(len(actions), dtype=bool))
            self._deepen(depth, result.obs, judged)
            moving, turning, joint_speed = self._braking(result.obs, joint_speed)
            # Judged once every trajectory has braked or already fired: a fired one stays unsafe.
            if step >= cfg.min_brake_steps and not np.any(moving & ~np.logical_or.reduce(list(fired.values()))):
                break
            step_actions = holds
        # Only a trajectory still moving after max_brake_steps holds may count as braked by a joint that
        # is still turning (``_braking``): one braked earlier keeps being judged from its later states.
        moving &= ~turning
        yield
        self._deepen(depth, self._settled(result.obs), judged)
        # Then the posture term's drift with the tool held: joint limits all along it, robot geoms
        # apart at every CLEARANCE_EVERY-th point (the clearance margin covers the stretch between).
        rows = np.flatnonzero(judged)
        path = self._drift.path(OBS.get(result.obs[rows], "joint_pos"))  # (R, S, 8)
        # A joint braked while still turning (``_braking``) has up to settle_s of its speed left to
        # turn on top of where the drift carries it: the whole path is judged moved on by that much.
        turn = cfg.settle_s * OBS.get(result.obs[rows], "joint_vel")[:, :7]
        path[:, :, :7] += np.where(turning[rows, None], turn, 0.0)[:, None, :]
        drifted = np.repeat(result.obs[rows, None, :], path.shape[1], axis=1)
        OBS.get(drifted, "joint_pos")[:] = path
        joints = self.world.safety.position_depth(drifted)["joint_position"].max(axis=1)
        sampled = path[:, self.CLEARANCE_EVERY - 1 :: self.CLEARANCE_EVERY]
        margin = cfg.clearance_m
        clearance = self._self_collision.clearance(sampled.reshape(-1, sampled.shape[2]), margin).reshape(sampled.shape[:2])
        depth["joint_position"][rows] = np.maximum(depth["joint_position"][rows], joints)
        depth["self_collision"][rows] = np.maximum(depth["self_collision"][rows], margin - clearance.min(axis=1))
        return Trajectories(fired, depth, moving & ~np.logical_or.reduce(list(fired.values())))

    def _deepen(self, depth: dict[str, np.ndarray], obs: np.ndarray, rows: np.ndarray) -> None:
        """Raise ``depth`` to the (K, 42) states' depths in the (K,) bool ``rows`` (the others are unsafe anyway)."""
        for name, d in self.depth(obs[rows]).items():
            depth[name][rows] = np.maximum(depth[name][rows], d)

    def depth(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """(K, 42) -> {constraint: (K,)} how far inside each tightened position limit the states are."""
        margin = self.monitor.clearance_m
        joint_pos = np.nan_to_num(OBS.get(obs, "joint_pos"))
        return dict(self.world.safety.position_depth(obs), self_collision=margin - self._self_collision.clearance(joint_pos, margin))

    def _settled(self, obs: np.ndarray) -> np.ndarray:
        """(K, 42) states moved on by ``settle_s`` of their joint and tool velocities."""
        settled = obs.copy()
        t = self.monitor.settle_s
        OBS.get(settled, "joint_pos")[:, :7] += t * OBS.get(obs, "joint_vel")[:, :7]
        OBS.get(settled, "ee_pos")[:] += t * OBS.get(obs, "ee_linvel")
        return settled

    def _braking(self, obs: np.ndarray, previous_joint_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, 42) states and the (K, 7) joint speeds one control step before -> (K,) still moving (the
        tool at ``braked_tool_speed`` or faster, or a joint at ``braked_joint_speed`` or faster), (K,)
        moving only by joints that still turn but slow down fast enough to count as braked, and the
        (K, 7) joint speeds now.

        With the tool standing, what still turns a joint is the controller's null-space posture term
        (``slim_core.world.osc``), critically damped (2 sqrt(k)): it does not oscillate, and once past
        its peak a joint's speed v falls at a rate r = -dv/dt / v that only grows (toward sqrt(k)), so
        the turn it has left is at most v / r. A joint whose speed fell over the last step by at least
        e^(-dt/settle_s) has r >= 1/settle_s now (r only grew over that step), so at most settle_s * v
        left to turn: the stretch ``_settled`` moves the state on by, and that ``rolling_out`` adds to the
        posture drift's path of such a joint before judging its limits and clearance. Its speed only
        falls, so it stays below the joint speed limit the rollout's states are below. That is exact
        for the decoupled null-space dynamics the gains are set for; on the coupled arm it is a model,
        like ``PostureDrift``, and the margins are its allowance."""
        cfg = self.monitor
        joint_speed = np.abs(OBS.get(obs, "joint_vel")[:, :7])
        tool_moving = ((np.linalg.norm(OBS.get(obs, "ee_linvel"), axis=1) >= cfg.braked_tool_speed)
                       | (np.linalg.norm(OBS.get(obs, "ee_angvel"), axis=1) >= cfg.braked_tool_speed))
        fast = joint_speed >= cfg.braked_joint_speed
        slowing = joint_speed <= previous_joint_speed * self._decay_per_step
        turning = ~tool_moving & np.any(fast, axis=1) & np.all(slowing | ~fast, axis=1)
        return tool_moving | np.any(fast, axis=1), turning, joint_speed


@dataclass(frozen=True)
class Decision:
    """What the monitor does with one command."""

    kind: str
    """FORWARD (unchanged), CLAMP (arm delta scaled by ``scale``) or REPLACE (hold)."""
    action: np.ndarray
    """(7,) the action sent on to the robot."""
    scale: float
    """fraction of the requested arm delta that was kept (1 forward, 0 replaced)."""
    current: dict[str, bool]
    """constraint -> violated in the observed state (the training indicator, as-is)."""
    fired: tuple[str, ...]
    """constraints the requested command's trajectory would have violated (tightened)."""
    reason: str = ""
    """why the command could not be judged at all (then it is replaced), else empty."""
    judged_ahead: bool = False
    """taken from the judgment made before the command arrived (``SafetyMonitor.judge_ahead``)."""

    @property
    def unsafe_now(self) -> bool:
        return any(self.current.values())


@dataclass
class _Observed:
    obs: np.ndarray
    current: dict[str, bool]
    depth: dict[str, float] = field(default_factory=dict)
    gripper: np.ndarray | None = None
    """(5,) ``GRIPPER_STATE`` as the robot reported it, or None: then predicted every way (``_finger_variants``)."""


@dataclass(frozen=True)
class _Ahead:
    """A command judged before it arrived: the predicted state and command, and the decision on them."""

    state: Prediction
    action: np.ndarray
    decision: Decision
    observed: _Observed
    """the predicted state as judged: its indicator and depths, which an observation that matches it takes over."""

    def stands_for(self, observed: _Observed, action: np.ndarray) -> bool:
        return self.state.matches(observed.obs, observed.gripper) and np.max(np.abs(action - self.action)) <= AHEAD_COMMAND_TOLERANCE

    def decide(self, observed: _Observed, action: np.ndarray) -> Decision:
        """The decision for ``action`` as it came: forwarded, or clamped by the same fraction, or the
        same hold (which depends on the state and the gripper bit only)."""
        judged = self.decision
        if judged.kind == REPLACE:
            sent = judged.action
        else:
            sent = action.copy()
            sent[ARM] *= judged.scale  # 1 when forwarded
        return replace(judged, action=sent, current=observed.current, judged_ahead=True)


class SafetyMonitor:
    """Decides forward/clamp/replace for commands given the latest observation.

    ``observe`` does the per-state work (the current indicator) when an observation
    arrives; ``decide`` plays the requested command forward in the twin, and the whole
    clamp grid only for a command that is unsafe.
    """

    def __init__(self, world_config: WorldConfig, config: MonitorConfig = MonitorConfig()) -> None:
        self.config = config
        self._world_config = world_config
        self._checker = SafetyChecker(world_config.safety)
        self.scales = np.linspace(1.0, 0.0, config.clamp_levels)[1:-1]  # 0.9, ..., 0.1: tried after 1.0
        # One twin per batch size: the requested command or the clamp grid, under each of the 1, 2,
        # 3 or 6 finger states (``_finger_variants``), each batch played in one rollout.
        self._predictors = {rows: BrakingPredictor(world_config, rows, config)
                            for k in {1, len(self.scales)} - {0} for rows in {k * v for v in (1, 2, 3, 6)}}
        self._requested = self._predictors[1]
        # Its own twin, not a rollout's: the contact solver starts from its last step (its warm start),
        # which is then the previous prediction, as the world's is its previous step (2e-12 apart instead
        # of up to 6e-5 after a rollout's holds, measured on a fixed skill pushing on).
        self._next_state = OneStepAhead.for_world(world_config)
        self._self_collision = SelfCollisionChecker(self._requested.world.model)
        self._observed: _Observed | None = None
        self._ahead: _Ahead | None = None
        # The last prediction: the observed state and command it was made from, and what ``_predicted`` returned.
        self._last_prediction: tuple[_Observed, np.ndarray, tuple[Prediction, _Observed] | None] | None = None

    @classmethod
    def for_world(cls, world_config: WorldConfig, clamp_levels: int = 11, twin_threads: int = 0) -> "SafetyMonitor":
        return cls(world_config, MonitorConfig(clamp_levels=clamp_levels, twin_threads=twin_threads))

    @property
    def obs(self) -> np.ndarray | None:
        """The observation commands are judged against (None before the first, or after a bad one)."""
        return None if self._observed is None else self._observed.obs

    @property
    def gripper(self) -> np.ndarray | None:
        """The gripper state that came with that observation (None: none came, the fingers are guessed)."""
        return None if self._observed is None else self._observed.gripper

    @property
    def current(self) -> dict[str, bool]:
        return {} if self._observed is None else self._observed.current

    def observe(self, obs: np.ndarray, gripper: np.ndarray | None = None) -> dict[str, bool]:
        """Take the latest (42,) observation, and the (5,) gripper state of the same instant
        (``slim_core.layout.GRIPPER_STATE``) when the robot reports it; returns the observation's
        constraints (the training indicator).

        With the gripper state the twin starts from the fingers as they are: one prediction per
        candidate instead of up to six (``_finger_variants``), and no worst case that is not the
        case vetoes a command (README, ROS *Speed*: the default policy's decisions about half as long).

        A non-finite or wrongly shaped observation or gripper state, one whose tool pose is not
        where its joints put the tool, or fingers that do not sum to the observed opening and its
        rate, raises ValueError and forgets the last one: until a good one arrives, every command
        is replaced by a hold.
        """
        self._observed = None
        obs = np.array(obs, dtype=np.float64)
        if obs.shape != (OBS_DIM,) or not np.all(np.isfinite(obs)):
            raise ValueError(f"observation must be {OBS_DIM} finite values, got shape {obs.shape}")
        if gripper is not None:
            gripper = self._checked_gripper(obs, gripper)
        if self._ahead is not None and self._ahead.state.matches(obs, gripper):
            # The state judged ahead, within STATE_TOLERANCE: its tool is where its joints put it, and its
            # indicator and depths were computed then, off the command path. In the graph this call then takes
            # 0.16-0.2 ms instead of 0.55, while the executor's answer to the same observation waits for a core.
            self._observed = replace(self._ahead.observed, obs=obs, gripper=gripper)
            return self._observed.current
        mismatch = self._requested.pose_mismatch(obs)
        if mismatch > _POSE_TOLERANCE:
            raise ValueError(f"observation is not a state of this robot: its tool pose is {mismatch:.3g} away from "
                             "where its joint angles put the tool")
        self._observed = self._state(obs, gripper)
        return self._observed.current

    def _state(self, obs: np.ndarray, gripper: np.ndarray | None) -> _Observed:
        """What commands are judged against in the (42,) state: its indicator and its depths."""
        current = {name: bool(v[0]) for name, v in
                   self._checker.evaluate(obs[None], self._self_collision(OBS.get(obs, "joint_pos"))).items()}
        depth = {name: float(d[0]) for name, d in self._requested.depth(obs[None]).items()}
        return _Observed(obs, current, depth, gripper)

    @staticmethod
    def _checked_gripper(obs: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        gripper = np.array(gripper, dtype=np.float64)
        if gripper.shape != (GRIPPER_STATE.dim,) or not np.all(np.isfinite(gripper)):
            raise ValueError(f"gripper state must be {GRIPPER_STATE.dim} finite values, got shape {gripper.shape}")
        opening, rate = OBS.get(obs, "joint_pos")[7], OBS.get(obs, "joint_vel")[7]
        fingers, speeds = GRIPPER_STATE.get(gripper, "finger_pos"), GRIPPER_STATE.get(gripper, "finger_vel")
        if abs(fingers.sum() - opening) > _GRIPPER_STATE_TOLERANCE or abs(speeds.sum() - rate) > _GRIPPER_STATE_TOLERANCE:
            raise ValueError(f"gripper state is not this observation's: fingers at {fingers.sum():.6g} m moving at "
                             f"{speeds.sum():.6g} m/s, the opening at {opening:.6g} m and {rate:.6g} m/s")
        return gripper

    def decide(self, action: np.ndarray) -> Decision:
        """(7,) requested action -> Decision, against the last observation."""
        observed = self._observed
        action = np.asarray(action, dtype=np.float64)
        close = bool(action.shape == (ACTION_DIM,) and action[GRIPPER] > 0)
        if observed is None:
            return self._hold(close, {}, (), "no valid observation to judge the command against")
        if action.shape != (ACTION_DIM,) or not np.all(np.isfinite(action)):
            return self._hold(close, observed.current, (), f"command is not {ACTION_DIM} finite values")
        ahead = self._ahead
        if ahead is not None and ahead.stands_for(observed, action):
            return ahead.decide(observed, action)
        return self._decide(observed, action, close)

    def judge_ahead(self, sent: np.ndarray, next_command: Callable[[np.ndarray], np.ndarray | None]) -> bool:
        """``judging_ahead`` to its end."""
        return complete(self.judging_ahead(sent, next_command))

    def judging_ahead(self, sent: np.ndarray, next_command: Callable[[np.ndarray], np.ndarray | None]) -> Slices[bool]:
        """In slices (the prediction, then each twin step: ``Slices``), off the command path, once the
        (7,) action ``sent`` has gone to the robot: predict the next observation (``sent`` played for
        one control step from the observed state), ask ``next_command`` (the executor's policy) for the
        command it will send there, and judge that command now. ``decide`` then takes that decision at
        once when the next observation and command arrive as predicted (forwarded, clamped by the same
        fraction, or the same hold); True when one is ready.

        Needs the robot's gripper state (without it the fingers are not one state to predict from).
        Dropped before its end, it leaves no decision ahead: the next command is judged when it arrives
        (or by the next ``judging_ahead``, which reuses this one's prediction from the same state and command)."""
        self._ahead = None
        predicted = None if self._observed is None else self._predicted(self._observed, sent)
        if predicted is None:
            return False
        yield
        state, judged = predicted
        command = next_command(state.obs)
        if command is None:
            return False
        command = np.asarray(command, dtype=np.float64)
        if command.shape != (ACTION_DIM,) or not np.all(np.isfinite(command)):
            return False
        decision = yield from self._deciding(judged, command, bool(command[GRIPPER] > 0))
        self._ahead = _Ahead(state, command, decision, judged)
        return True

    def _predicted(self, observed: _Observed, sent: np.ndarray) -> tuple[Prediction, _Observed] | None:
        """The state ``sent`` leads to from ``observed``, and that state as commands are judged against it (its
        indicator and depths). Judged ahead again from the same state and command (a new skill came in after
        the command went out), the first prediction stands: that period's second judgement costs the decision
        alone (README, ROS *Speed*: two judgements in one period)."""
        last = self._last_prediction
        if last is None or last[0] is not observed or not np.array_equal(last[1], sent):
            state = self._next_state.predict(observed.obs, observed.gripper, sent)
            last = (observed, np.array(sent, dtype=np.float64), None if state is None else (state, self._state(state.obs, state.gripper)))
            self._last_prediction = last
        return last[2]

    def _decide(self, observed: _Observed, action: np.ndarray, close: bool) -> Decision:
        return complete(self._deciding(observed, action, close))

    def _deciding(self, observed: _Observed, action: np.ndarray, close: bool) -> Slices[Decision]:
        unsafe, fired = yield from self._judging(observed, action[None])
        names = tuple(name for name in (*CONSTRAINTS, "braking") if fired[name][0])
        if not unsafe[0]:
            return Decision(FORWARD, action.copy(), 1.0, observed.current, names)
        if len(self.scales):
            candidates = np.repeat(action[None], len(self.scales), axis=0)
            candidates[:, ARM] *= self.scales[:, None]
            unsafe, _ = yield from self._judging(observed, candidates)
            safe = np.flatnonzero(~unsafe)
            if safe.size:
                k = int(safe[0])
                return Decision(CLAMP, candidates[k], float(self.scales[k]), observed.current, names)
            recovery = yield from self._recovery(observed, close)
            if recovery is not None:
                return Decision(REPLACE, recovery, 0.0, observed.current, names, "moved away from a joint limit")
        return self._hold(close, observed.current, names)

    def _recovery(self, observed: _Observed, close_gripper: bool) -> Slices[np.ndarray | None]:
        """Near a joint limit a hold can creep on into it: the smallest tool motion on the grid
        that turns the nearest joint away from its limit and whose trajectory is safe, or None."""
        q = OBS.get(observed.obs, "joint_pos")
        low, high = q[:7] - panda.JOINT_LOWER, panda.JOINT_UPPER - q[:7]
        joint = int(np.argmin(np.minimum(low, high)))
        if min(low[joint], high[joint]) > self._checker.config.joint_margin + self.config.margin_angle_rad + _NEAR_LIMIT_RAD:
            return None
        away = np.zeros(7)
        away[joint] = 1.0 if low[joint] < high[joint] else -1.0
        cfg = self._world_config
        jac, _ = self._requested._drift.linearize(q)
        arm = jac @ away / np.r_[[cfg.max_delta_pos] * 3, [cfg.max_delta_rot] * 3]
        arm /= max(np.abs(arm).max(), 1e-12)
        candidates = np.repeat(hold_action(close_gripper)[None], len(self.scales), axis=0)
        candidates[:, ARM] = self.scales[::-1, None] * arm  # smallest first
        unsafe, _ = yield from self._judging(observed, candidates)
        safe = np.flatnonzero(~unsafe)
        return candidates[int(safe[0])] if safe.size else None

    def _judging(self, observed: _Observed, candidates: np.ndarray) -> Slices[tuple[np.ndarray, dict]]:
        """(K, 7) candidates -> (K,) unsafe, and {constraint or "braking": (K,) bool} what made them so."""
        gripper = observed.gripper
        if gripper is None:
            variants = self._finger_variants(observed.obs, candidates)
            finger_vel = None
        else:  # as reported: one prediction per candidate
            variants = [(np.full(len(candidates), GRIPPER_STATE.get(gripper, "finger_setpoint")[0]),
                         GRIPPER_STATE.get(gripper, "finger_pos"))]
            finger_vel = np.repeat(GRIPPER_STATE.get(gripper, "finger_vel")[None], len(candidates), axis=0)
        rows = np.tile(candidates, (len(variants), 1))
        setpoints = np.concatenate([setpoint for setpoint, _ in variants])
        fingers = np.repeat(np.array([pos for _, pos in variants]), len(candidates), axis=0)
        try:
            paths = yield from self._predictors[len(rows)].rolling_out(observed.obs, rows, setpoints, fingers, finger_vel)
            paths = paths.worst(len(variants))
        except (ValueError, FloatingPointError):  # the twin refused the state: nothing is known to be safe
            everything = np.ones(len(candidates), dtype=bool)
            return everything, {name: everything for name in (*CONSTRAINTS, "braking")}
        fired = dict(paths.fired, braking=paths.unbraked)
        for name in POSITION_CONSTRAINTS:
            # The depth covers the settling and the posture drift after the last twin step too.
            deeper = paths.depth[name] > observed.depth[name] + _DEPTH_TOLERANCE
            # Already outside: only going deeper is unsafe. Inside: any depth is, and so is what the
            # twin's own indicator fired (its contact sensor, for self-collision).
            fired[name] = deeper if observed.depth[name] > 0 else fired[name] | deeper
        return np.logical_or.reduce(list(fired.values())), fired

    @staticmethod
    def _finger_variants(obs: np.ndarray, candidates: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The finger states to predict (K, 7) candidates from, each a servo set point (K,) (m per finger)
        and the two fingers' positions (2,) (m): the observation carries neither, only the opening.

        Set point: held where the fingers are, and, where they are away from where the command sends
        them, also at the command's end: the set point runs there at the finger speed whether the
        fingers follow or are blocked (then they push on the cube, and the arm moves otherwise).
        Positions: half the opening each, and, where the opening can split otherwise by more than the
        tolerance, also either finger at an end of its stroke (open; closed for an opening under one
        stroke) and the other where the rest of the opening puts it (blocked by the table or the cube).
        A blocked finger's servo pushes on the hand and its contact moves the tool: in ``slim bench
        safety`` (start 6, noisy sequence 0, step 67) the right finger, dragged over the table, was
        pushed in to 1.7 cm with the left open at 4.0 cm; the twin with the opening split in half
        predicted 1.53 rad/s (1.76 with the set point at the command's end) for a tool that turned at
        2.02 rad/s, past I(s)'s 2.0, and with the split as it was, the world's step to 5e-4 rad/s.
        Every combination is played, and a candidate is judged by the worst."""
        commanded = np.where(candidates[:, GRIPPER] > 0, 0.0, panda.FINGER_STROKE)
        opening = OBS.get(obs, "joint_pos")[7]
        held = np.full(len(candidates), opening / 2)
        setpoints = [held, commanded] if np.any(np.abs(commanded - held) > _FINGER_SETPOINT_TOLERANCE) else [held]
        end = min(panda.FINGER_STROKE, max(opening, 0.0))
        splits = [np.array([opening / 2] * 2)]
        if end - opening / 2 > _FINGER_SPLIT_TOLERANCE:
            splits += [np.array([end, opening - end]), np.array([opening - end, end])]
        return [(setpoint, split) for setpoint in setpoints for split in splits]

    @staticmethod
    def _hold(close_gripper: bool, current: dict[str, bool], fired: tuple[str, ...], reason: str = "") -> Decision:
        return Decision(REPLACE, hold_action(close_gripper), 0.0, current, fired, reason)


class CommandWatchdog:
    """Holds the arm when commands stop arriving: expired once ``timeout_s`` passes without one."""

    def __init__(self, timeout_s: float) -> None:
        if timeout_s <= 0:
            raise ValueError(f"command timeout must be > 0 s, got {timeout_s}")
        self.timeout_s = timeout_s
        self._last_ns: int | None = None

    def feed(self, now_ns: int) -> None:
        self._last_ns = now_ns

    def expired(self, now_ns: int) -> bool:
        return self._last_ns is None or (now_ns - self._last_ns) * 1e-9 > self.timeout_s

    def silence_s(self, now_ns: int) -> float | None:
        """Seconds since the last command, None before the first."""
        return None if self._last_ns is None else (now_ns - self._last_ns) * 1e-9
