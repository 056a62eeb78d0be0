"""The safety monitor's decision: forward, clamp or replace each arm command.

The monitor evaluates the same indicator I(s) as training (``slim_core.safety``) twice:
on the state it observes now (reported as-is) and on the state one control step ahead
under the command, predicted kinematically: the controller is asked to move the tool by
the scaled delta, so the joints move by dq = J^+ dx (damped least squares) and the
tool and joint velocities become displacement / control period. That prediction is
conservative (the OSC covers at most the commanded delta in one step), so a command whose
predicted state is safe is forwarded.

Otherwise the arm delta is scaled down (clamped) to the largest fraction on a fixed grid
whose predicted state is safe; when no fraction is, the command is replaced by a hold.

A state can already be outside a position constraint (the tool below the workspace floor
after a push, a joint inside its margin). There, a command counts as safe for that
constraint when it does not go deeper (the violation depth, metres outside the box or
radians past the margin, does not grow), so the arm can always be driven back; a hold
never goes deeper.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from slim_core.layout import ACTION, OBS
from slim_core.recording.messages import ARM_DIM
from slim_core.safety import CONSTRAINTS, SafetyChecker, SelfCollisionChecker
from slim_core.world import model as panda
from slim_core.world.world import WorldConfig

FORWARD, CLAMP, REPLACE = "forward", "clamp", "replace"


def hold_action(close_gripper: bool) -> np.ndarray:
    """(7,) action that keeps the tool where it is; the gripper keeps its last state."""
    action = np.zeros(ACTION.dim)
    action[ACTION["gripper"]] = 1.0 if close_gripper else -1.0
    return action


class OneStepPredictor:
    """Predicts the observation one control step ahead under candidate actions."""

    # Damping of the least-squares inverse (m, rad): keeps dq bounded near singularities.
    DAMPING = 1e-2

    def __init__(self, model: mujoco.MjModel, config: WorldConfig) -> None:
        self._model = model
        self._data = mujoco.MjData(model)
        self._config = config
        jid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        arm = [jid(j) for j in panda.ARM_JOINTS]
        self._arm_qpos = model.jnt_qposadr[arm]
        self._arm_dof = model.jnt_dofadr[arm]
        self._finger_qpos = model.jnt_qposadr[[jid(j) for j in panda.FINGER_JOINTS]]
        self._tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE)
        self._jac = np.zeros((6, model.nv))

    def tool_jacobian(self, joint_pos: np.ndarray) -> np.ndarray:
        """(6, 7) tool-centre-point Jacobian (linear; angular, world frame) at joint_pos (8,)."""
        d = self._data
        d.qpos[self._arm_qpos] = joint_pos[:7]
        d.qpos[self._finger_qpos] = joint_pos[7] / 2
        mujoco.mj_kinematics(self._model, d)
        mujoco.mj_comPos(self._model, d)
        mujoco.mj_jacSite(self._model, d, self._jac[:3], self._jac[3:], self._tcp)
        return self._jac[:, self._arm_dof].copy()

    def linearize(self, obs: np.ndarray) -> np.ndarray:
        """(7, 6) damped least-squares inverse J^T (J J^T + lambda^2 I)^-1 at the state of obs (42,)."""
        jac = self.tool_jacobian(OBS.get(obs, "joint_pos"))
        return jac.T @ np.linalg.inv(jac @ jac.T + self.DAMPING**2 * np.eye(6))

    def predict(self, obs: np.ndarray, actions: np.ndarray, inverse: np.ndarray | None = None) -> np.ndarray:
        """obs (42,), actions (K, 7) -> (K, 42) predicted observations (``inverse`` from ``linearize``)."""
        cfg = self._config
        dt = cfg.control_dt
        if inverse is None:
            inverse = self.linearize(obs)
        twist = np.concatenate(
            [cfg.max_delta_pos * actions[:, ACTION["arm_pos"]], cfg.max_delta_rot * actions[:, ACTION["arm_rot"]]], axis=1
        )  # (K, 6) tool displacement in one step
        dq = twist @ inverse.T  # (K, 7)
        predicted = np.repeat(obs[None], len(actions), axis=0)
        joint_pos = predicted[:, OBS["joint_pos"]]
        joint_pos[:, :7] += dq
        joint_vel = predicted[:, OBS["joint_vel"]]
        joint_vel[:, :7] = dq / dt
        predicted[:, OBS["ee_pos"]] += twist[:, :3]
        predicted[:, OBS["ee_linvel"]] = twist[:, :3] / dt
        predicted[:, OBS["ee_angvel"]] = twist[:, 3:] / dt
        return predicted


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
    """constraints the requested command would have violated one step ahead."""

    @property
    def unsafe_now(self) -> bool:
        return any(self.current.values())


class SafetyMonitor:
    """Decides forward/clamp/replace for commands given the latest observation.

    ``observe`` does the per-state work (the current indicator, the Jacobian) when an
    observation arrives, while the executor is still computing its action; ``decide`` then
    costs one prediction, or the whole clamp grid only for a command that is unsafe.
    """

    def __init__(self, checker: SafetyChecker, predictor: OneStepPredictor, clamp_levels: int = 11) -> None:
        if clamp_levels < 2:
            raise ValueError(f"clamp_levels must be >= 2 (1 and 0), got {clamp_levels}")
        self._checker = checker
        self._predictor = predictor
        self._self_collision = SelfCollisionChecker(predictor._model)
        self.scales = np.linspace(1.0, 0.0, clamp_levels)  # 1.0, 0.9, ..., 0.0
        self.obs: np.ndarray | None = None
        self.current: dict[str, bool] = {}
        self._inverse: np.ndarray | None = None
        self._depth_now: dict[str, float] = {}
        cfg = checker.config
        self._q_low, self._q_high = panda.JOINT_LOWER + cfg.joint_margin, panda.JOINT_UPPER - cfg.joint_margin
        self._ws_low, self._ws_high = np.asarray(cfg.workspace_low), np.asarray(cfg.workspace_high)

    @classmethod
    def for_world(cls, model: mujoco.MjModel, config: WorldConfig, clamp_levels: int = 11) -> "SafetyMonitor":
        return cls(SafetyChecker(config.safety), OneStepPredictor(model, config), clamp_levels)

    def evaluate(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The training indicator's constraints on (K, 42) observations -> {name: (K,) bool}."""
        return self._checker.evaluate(obs, self._self_collision(OBS.get(obs, "joint_pos")))

    def violation_depth(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """How far (K, 42) states are outside the position constraints: {name: (K,)}, 0 inside."""
        q = OBS.get(obs, "joint_pos")[..., :7]
        ee = OBS.get(obs, "ee_pos")
        outside = lambda x, low, high: (np.maximum(low - x, 0) + np.maximum(x - high, 0)).sum(axis=-1)  # noqa: E731
        return {"joint_position": outside(q, self._q_low, self._q_high), "workspace": outside(ee, self._ws_low, self._ws_high)}

    def observe(self, obs: np.ndarray) -> dict[str, bool]:
        """Take the latest (42,) observation; returns its constraints (the training indicator)."""
        self.obs = np.array(obs, dtype=np.float64)
        self.current = {name: bool(v[0]) for name, v in self.evaluate(self.obs[None]).items()}
        self._depth_now = {name: float(d[0]) for name, d in self.violation_depth(self.obs[None]).items()}
        self._inverse = self._predictor.linearize(self.obs)
        return self.current

    def _unsafe(self, candidates: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        predicted_obs = self._predictor.predict(self.obs, candidates, self._inverse)
        predicted = self.evaluate(predicted_obs)
        for name, depth in self.violation_depth(predicted_obs).items():
            if self.current[name]:  # already outside: only going deeper is unsafe
                predicted[name] = predicted[name] & (depth > self._depth_now[name] + 1e-12)
        return np.logical_or.reduce([predicted[name] for name in CONSTRAINTS]), predicted

    def decide(self, action: np.ndarray) -> Decision:
        """(7,) requested action -> Decision, against the last observation."""
        if self.obs is None:
            raise ValueError("no observation yet: call observe() first")
        unsafe, predicted = self._unsafe(action[None])
        fired = tuple(name for name in CONSTRAINTS if predicted[name][0])
        if not unsafe[0]:
            return Decision(FORWARD, action.copy(), 1.0, self.current, fired)
        candidates = np.repeat(action[None], len(self.scales) - 1, axis=0)
        candidates[:, :ARM_DIM] *= self.scales[1:, None]
        unsafe, _ = self._unsafe(candidates)
        safe = np.flatnonzero(~unsafe[:-1])  # fractions > 0 whose prediction is safe
        if safe.size:
            k = int(safe[0])
            return Decision(CLAMP, candidates[k], float(self.scales[k + 1]), self.current, fired)
        return Decision(REPLACE, hold_action(action[ACTION["gripper"]][0] > 0), 0.0, self.current, fired)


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
