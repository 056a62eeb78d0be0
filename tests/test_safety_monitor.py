"""The safety monitor holds: commands go through ``SafetyMonitor.decide`` then ``PandaWorld.step``
(plain Python, no ROS) and the world's own indicator judges every state."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.layout import OBS
from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.learning.skills import sample_skills
from slim_core.runtime.monitor import (CLAMP, FORWARD, REPLACE, BrakingPredictor, MonitorConfig, PostureDrift, SafetyMonitor,
                                      hold_action)
from slim_core.safety import SafetyConfig, indicator
from slim_core.world.model import FINGER_STROKE, JOINT_LOWER, JOINT_VEL_MAX
from slim_core.world.world import PandaWorld, WorldConfig

CONFIG = WorldConfig(episode_steps=1000, terminate_on_object_off_table=False)
# Held for the whole sequence; each one drove the old one-step monitor into an unsafe state
# (the first four within one step, -z at step 9, +y at step 13, the spin at step 18).
ADVERSARIAL = {
    "+x": [1, 0, 0, 0, 0, 0],
    "+z": [0, 0, 1, 0, 0, 0],
    "diagonal": [1, 1, 1, 0, 0, 0],
    "tilt": [0, 0, 0, 1, 0, 0],
    "-z": [0, 0, -1, 0, 0, 0],
    "+y": [0, 1, 0, 0, 0, 0],
    "-z half": [0, 0, -0.5, 0, 0, 0],
    "spin": [0, 0, 0, 0, 0, -1],
}


@pytest.fixture(scope="module")
def monitor():
    return SafetyMonitor(CONFIG)


def run_monitored(world: PandaWorld, monitor: SafetyMonitor, commands_at, steps: int, gripper_state: bool = True):
    """Counts of (entered, decision kinds) over ``steps`` monitored steps of every world; the monitor
    is given the gripper state as panda_sim reports it, or (``gripper_state=False``) only the observation."""
    entered, kinds = 0, {FORWARD: 0, CLAMP: 0, REPLACE: 0}
    unsafe = indicator(world.safety.evaluate(world.observe(), world.self_collisions()))
    for t in range(steps):
        obs, gripper = world.observe(), world.gripper_state()
        applied = []
        for i, command in enumerate(commands_at(obs)):
            monitor.observe(obs[i], gripper[i] if gripper_state else None)
            decision = monitor.decide(command)
            kinds[decision.kind] += 1
            applied.append(decision.action)
        result = world.step(np.array(applied))
        entered += int(np.sum(result.unsafe & ~unsafe))
        unsafe = result.unsafe
    return entered, kinds


@pytest.mark.parametrize("gripper_state", [True, False], ids=["gripper reported", "fingers predicted every way"])
def test_held_adversarial_commands_never_enter_an_unsafe_state(monitor, gripper_state):
    commands = np.array([arm + [-1.0] for arm in ADVERSARIAL.values()])
    raw = PandaWorld(CONFIG, n_envs=len(commands), seed=0)
    unmonitored = sum(int(raw.step(commands).unsafe.sum()) for _ in range(25))
    assert unmonitored > 50  # without the monitor these commands do reach unsafe states

    world = PandaWorld(CONFIG, n_envs=len(commands), seed=0)
    entered, kinds = run_monitored(world, monitor, lambda obs: commands, 25, gripper_state)
    assert entered == 0
    assert kinds[CLAMP] + kinds[REPLACE] > 0


@pytest.fixture(params=["slim", "slim_held", "slim_pose", "slim_start_line"])
def shipped_policy(request) -> SkillPolicy:
    """The shipped policy (policies/slim, the same file as policies/slim_overlap) and the three it replaced."""
    return SkillPolicy.load(default_policy_path().parents[1] / request.param / "policy.pt")


def test_the_shipped_policy_is_rarely_changed_and_never_held(monitor, shipped_policy):
    z = sample_skills(4, np.random.default_rng(7), 0.0)
    world = PandaWorld(CONFIG, n_envs=4, seed=7)
    entered, kinds = run_monitored(world, monitor, lambda obs: shipped_policy.act(obs, z), 25)
    assert entered == 0
    # Clamps gather at the start of a skill (full commands from rest, where the OSC overshoots);
    # `slim bench safety` measures the fraction over 100 skills of 100 steps.
    assert kinds[REPLACE] == 0 and kinds[CLAMP] <= 0.25 * sum(kinds.values())


def test_a_clamped_command_keeps_a_safe_fraction_of_an_unsafe_one(monitor):
    diagonal = np.array([1.0, 1.0, 1.0, 0, 0, 0, -1.0])  # 1.04 m/s asked of the tool at rest
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    monitor.observe(world.observe()[0])
    decision = monitor.decide(diagonal)
    assert decision.kind == CLAMP and "joint_velocity" in decision.fired and 0 < decision.scale < 1
    np.testing.assert_allclose(decision.action, np.r_[[decision.scale] * 3, 0, 0, 0, -1.0])
    # Played in the world with holds after it, the clamped command stays safe; the full one fires I(s).
    for action, fires in ((decision.action, False), (diagonal, True)):
        trial = PandaWorld(CONFIG, n_envs=1, seed=0)
        states = [trial.step(action[None])] + [trial.step(hold_action(False)[None]) for _ in range(6)]
        assert any(bool(s.unsafe[0]) for s in states) == fires


def test_outside_a_position_constraint_only_going_deeper_is_refused():
    # A workspace floor above the ready pose's tool (z = 0.487 m): the arm starts outside it.
    config = WorldConfig(safety=SafetyConfig(workspace_low=(0.15, -0.5, 0.55)))
    monitor = SafetyMonitor(config, MonitorConfig(clamp_levels=2))
    world = PandaWorld(config, n_envs=1, seed=0)
    assert monitor.observe(world.observe()[0])["workspace"]
    assert monitor.decide(np.array([0, 0, 0.3, 0, 0, 0, -1.0])).kind == FORWARD  # back up, toward the box
    assert monitor.decide(np.array([0, 0, -0.3, 0, 0, 0, -1.0])).kind == REPLACE  # deeper down


def test_it_fails_closed_on_anything_it_cannot_judge():
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    monitor = SafetyMonitor(CONFIG)
    fresh = monitor.decide(np.zeros(7))
    assert fresh.kind == REPLACE and "no valid observation" in fresh.reason
    obs = world.observe()[0]
    monitor.observe(obs)
    for bad in (np.full(7, np.nan), np.array([np.inf, 0, 0, 0, 0, 0, 1]), np.zeros(6)):
        decision = monitor.decide(bad)
        assert decision.kind == REPLACE and decision.reason
    # A bad observation forgets the good one: nothing is judged against stale state.
    with pytest.raises(ValueError, match="finite"):
        monitor.observe(np.where(np.arange(42) == 3, np.nan, obs))
    assert monitor.decide(np.zeros(7)).kind == REPLACE


def test_with_the_reported_gripper_state_each_candidate_is_predicted_once_from_the_fingers_as_they_are(monitor, monkeypatch):
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.step(np.array([[0, 0, -1.0, 0, 0, 0, 1.0]]))  # closing: the servo's set point is ahead of the fingers
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    assert np.isclose(gripper[:2].sum(), OBS.get(obs, "joint_pos")[7]) and gripper[4] < gripper[0]
    played = []
    rolling_out = BrakingPredictor.rolling_out

    def spy(self, obs, actions, finger_setpoint=None, finger_pos=None, finger_vel=None):
        played.append((len(actions), finger_setpoint, finger_pos, finger_vel))
        return rolling_out(self, obs, actions, finger_setpoint, finger_pos, finger_vel)

    monkeypatch.setattr(BrakingPredictor, "rolling_out", spy)
    command = np.array([0, 0, -1.0, 0, 0, 0, 1.0])
    monitor.observe(obs)
    monitor.decide(command)
    assert played[-1][0] > 1  # unreported: the set point held and at the command's end (and the splits)
    monitor.observe(obs, gripper)
    monitor.decide(command)
    rows, setpoint, fingers, speeds = played[-1]
    assert rows == 1
    np.testing.assert_array_equal(setpoint, gripper[4:5])
    np.testing.assert_array_equal(fingers, gripper[None, :2])
    np.testing.assert_array_equal(speeds, gripper[None, 2:4])


def test_a_gripper_state_that_is_not_the_observations_is_refused(monitor):
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    for bad, match in ((gripper + np.r_[0.002, 0, 0, 0, 0], "not this observation's"),
                       (gripper + np.r_[0, 0, 0.01, 0, 0], "not this observation's"),
                       (np.r_[gripper[:4], np.nan], "finite"), (gripper[:4], "5 finite values")):
        with pytest.raises(ValueError, match=match):
            monitor.observe(obs, bad)
        assert monitor.obs is None and monitor.decide(np.zeros(7)).kind == REPLACE


def test_an_observation_whose_tool_is_not_where_its_joints_put_it_is_refused(monitor):
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    spoofed = world.observe()[0].copy()
    OBS.get(spoofed, "ee_pos")[2] += 0.05  # 5 cm off the forward kinematics
    with pytest.raises(ValueError, match="not a state of this robot"):
        monitor.observe(spoofed)
    assert monitor.obs is None and monitor.decide(np.zeros(7)).kind == REPLACE


def test_the_twin_starts_from_the_observed_state_with_its_velocities():
    world = PandaWorld(CONFIG, n_envs=1, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        world.step(np.r_[rng.uniform(-1, 1, 6), 1.0][None])
    twin = PandaWorld(CONFIG, n_envs=1, seed=99)
    twin.set_observed_state(np.arange(1), world.observe())
    np.testing.assert_allclose(twin.observe(), world.observe(), atol=1e-12)
    action = np.array([[0.5, -0.5, 0.2, 0.0, 0.3, 0.0, 1.0]])
    np.testing.assert_allclose(twin.step(action).obs[0, OBS["ee_pos"]], world.step(action).obs[0, OBS["ee_pos"]], atol=1e-5)
    before = twin.observe()
    with pytest.raises(ValueError, match="finger_setpoint must be 1 finite values"):
        twin.set_observed_state(np.arange(1), world.observe(), finger_setpoint=np.array([np.nan]))
    np.testing.assert_array_equal(twin.observe(), before)  # refused before anything changed


# States of `slim bench safety`'s "-ry x1" sequence from start 1 (steps 77 and 83), where the
# monitor let the arm reach a pose whose hold creeps the elbow (joint 4) into its lower limit:
# the posture term turns the wrist back toward the ready pose and the elbow folds on while the tool stands.
ELBOW_CREEP = np.array([
    0.09702310562992925, -1.6973338239613571, -0.05951611863565915, -3.0087372949399147, 0.9876392766634171,
    3.037539677637485, -0.17262802018141138, 0.07999970449381115, 0.1459322947091289, -0.0013430631351598833,
    0.031989780050277195, 0.07209513566326911, 0.22294923735757696, 0.2030554715847675, -0.24354304364082077,
    -6.335252620590248e-06, 0.4688747246619817, -0.0015285778849986789, 0.024927597829905307,
    1.4417052890905327e-10, 0.9951169007371797, -0.09870336299858531, -1.1810872808635664e-11,
    0.23424164944102718, -0.04890856191398464, 0.6404400672080048, 0.0969246314825325, -0.6295711925774279,
    -0.0351505387265576, -0.7700715349341534, -3.459512737480572e-11, -1.894644726190821e-10,
    -2.1483002733536495e-16, 4.620142241860507e-09, -8.4361054862365e-10, -2.8256449404098114e-16,
    -0.024666953932881645, -0.008371558107708926, 0.04797364070025521, 0.01013506765937719,
    -0.19662446319172872, -0.025233858423555196,
])
ELBOW_CREEP_AT_REST = np.array([
    0.32661906930865, -1.6882578481139976, -0.03483982190439686, -2.993593109156207, 1.283403080689427,
    3.287592719244276, -0.5209292903053783, 0.07999987593616639, 0.006102212032602887, -0.006920910106829656,
    -0.007647490091681562, -0.017542958289201535, -0.07348903555352823, 0.009648262857651819,
    0.06337125068553359, 2.2649873348558263e-06, 0.46887472465185576, -0.0015285779404532057,
    0.024927597829905276, 1.3897324538191468e-10, 0.9951169007371797, -0.09870336299858548,
    -1.1385909568150001e-11, 0.2341288190109036, -0.050152317345017725, 0.6376189751236697,
    0.09132122454049246, -0.5929093184139721, -0.0353548577486055, -0.7992928175080012,
    -3.291823846929493e-11, -1.8027476876009035e-10, 6.378212555767555e-16, 3.7196049915827877e-09,
    -6.792012958157957e-10, -3.2764313097282695e-17, 2.6210757776768748e-05, -0.00019123215547458804,
    -0.0005391517654005426, -0.0008279133255604046, -0.000991534759589031, -0.0020282891278751193,
])


def test_a_command_whose_hold_creeps_into_a_joint_limit_is_refused(monitor):
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.set_observed_state(np.arange(1), ELBOW_CREEP[None])
    spin = np.array([0, 0, 0, 0, -1.0, 0, -1.0])  # the sequence's command, held
    entered, kinds = run_monitored(world, monitor, lambda obs: spin[None], 20)
    # Before, the depths predicted past the twin's last step (settling, posture drift) did not count
    # for a state inside the limits: the arm entered the elbow's limit at step 11.
    assert entered == 0
    assert kinds[CLAMP] + kinds[REPLACE] == 20


def test_the_posture_drift_follows_a_held_arm_into_its_elbow_limit():
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.set_observed_state(np.arange(1), ELBOW_CREEP_AT_REST[None])
    elbow_margin = lambda q: q[..., 3] - JOINT_LOWER[3]  # noqa: E731
    held = np.array([OBS.get(world.step(hold_action(False)[None]).obs[0], "joint_pos") for _ in range(40)])
    assert elbow_margin(held).min() < SafetyConfig().joint_margin  # the real hold fires I(s)
    drift = PostureDrift(world.model, CONFIG.gains).path(OBS.get(ELBOW_CREEP_AT_REST, "joint_pos")[None])[0]
    # The predicted path goes at least as deep (the real elbow is stopped by its hard limit).
    assert elbow_margin(drift).min() <= elbow_margin(held).min()


# `slim bench safety`'s policy part (seed 1234), skill 25 at step 13: a near-full -z command that the
# monitor used to replace by a hold ("braking"). After it the tool stops within 3 holds, but the posture
# term keeps turning joint 3 at up to 0.35 rad/s, above the braked threshold, until the 8th.
POSTURE_TURN = np.array([
    -0.07519687665517957, 0.2399034624476959, 0.21067127628513255, -2.1093693371738773,
    -0.1257337334823857, 2.1514662651837995, 1.641381197798507, 0.07999900643650548,
    0.21182428447582227, 1.3702641501812705, -0.3284931922259885, 0.7581946710494629,
    0.007406921427751686, 0.1627241558361643, 0.8942801963018814, 1.863066723838402e-05,
    0.5717115350512887, 0.06850516874706754, 0.024927597829903392, 0.672334914548153,
    0.21901087366491653, 0.6723349144410303, -0.21901087351917156, 0.5296130018026879,
    0.060109744742686454, 0.18867266727625123, 0.06632352125093316, 0.9442725429094301,
    -0.3142215170915094, -0.07221768088872677, 1.3693872654995258e-10, 9.818777810699258e-11,
    1.1083383529340976e-15, -2.0417019047446607e-09, 2.8474597217783316e-09, -3.3824004907786684e-17,
    0.17013510646405133, -0.015972481554657105, -0.4306428729456357, 0.00403386238479056,
    0.3920979185119442, -1.0206244123794768,
])
POSTURE_TURN_COMMAND = np.array([
    0.2033170610666275, -0.027983613312244415, -0.7197719812393188, 0.03818519786000252,
    0.22274935245513916, -0.5053262710571289, -1.0,
])


def test_a_joint_the_posture_term_still_turns_after_the_tool_stopped_does_not_make_a_command_unsafe(monitor):
    monitor.observe(POSTURE_TURN)
    decision = monitor.decide(POSTURE_TURN_COMMAND)
    # Before, the twin gave up after 6 holds with the joint still turning at 0.33 rad/s and held.
    assert decision.kind == FORWARD and decision.fired == ()
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.set_observed_state(np.arange(1), POSTURE_TURN[None])
    entered, _ = run_monitored(world, monitor, lambda obs: POSTURE_TURN_COMMAND[None], 20)
    assert entered == 0


# policies/slim_pose's skill 1 (4 skills, seed 7) at step 14: a fast downward command that the monitor
# replaced by a hold ("braking"). After it the tool stands within 3 holds, but the posture term turns
# joints 1 and 3 the opposite ways at up to 0.47 rad/s, still 0.31 rad/s after 12 holds, slowing down.
POSTURE_TURN_SLOWING = np.array([
    -0.2670980673666521, 0.09161872596934931, 0.2851086177852077, -2.5321973249127843,
    -0.7820512157388784, 2.4819472739339665, 1.1722985261998795, 0.07999797078218182,
    -0.2271342677563947, 1.1662176586683826, -0.17418450094624582, 0.5700759715858685,
    -1.250430264527683, -0.1895410984731824, 0.15324899215650256, 6.482110142021934e-05,
    0.4700935592551191, -0.10388133733342081, 0.024927597829903003, -0.007190303923266048,
    -0.7070702225832801, 0.0071903039251947, -0.7070702223930696, 0.44645703195744985,
    -0.029268143835325396, 0.13573408436249856, 0.20825066293501732, 0.967566274227096,
    0.14180946462602062, -0.018364152795638036, -1.7711998462750523e-10, 3.597441821126573e-12,
    -3.48650716288122e-14, -1.4259516604829444e-11, -7.021301709388851e-10, -3.060535554603604e-16,
    0.06828644482692242, -0.20361524568852066, -0.30220910114611277, -0.4347816318997583,
    0.5924660580226414, 0.4657137691389602,
])
POSTURE_TURN_SLOWING_COMMAND = np.array([
    0.10732412338256836, -0.24972563982009888, -0.5391845703125, -0.258167028427124,
    0.3201104402542114, 0.2081337422132492, -1.0,
])


def test_a_joint_still_turning_but_slowing_down_with_the_tool_standing_counts_as_braked(monitor):
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.set_observed_state(np.arange(1), POSTURE_TURN_SLOWING[None])
    world.step(POSTURE_TURN_SLOWING_COMMAND[None])
    holds = [world.step(hold_action(False)[None]).obs[0] for _ in range(monitor.config.max_brake_steps)]
    assert np.abs(OBS.get(holds[-1], "joint_vel")[:7]).max() > monitor.config.braked_joint_speed
    monitor.observe(POSTURE_TURN_SLOWING)
    decision = monitor.decide(POSTURE_TURN_SLOWING_COMMAND)
    # Before, no state within max_brake_steps holds had every joint below braked_joint_speed: held.
    assert decision.kind == FORWARD and decision.fired == ()
    world.set_observed_state(np.arange(1), POSTURE_TURN_SLOWING[None])
    entered, _ = run_monitored(world, monitor, lambda obs: POSTURE_TURN_SLOWING_COMMAND[None], 20)
    assert entered == 0


def test_a_joint_turning_fast_with_the_tool_standing_counts_as_braking_only_while_it_slows_down():
    predictor = BrakingPredictor(CONFIG, 2, MonitorConfig())
    state = np.repeat(POSTURE_TURN_SLOWING[None], 2, axis=0)
    for name in ("ee_linvel", "ee_angvel"):
        OBS.get(state, name)[:] = 0.0
    OBS.get(state, "joint_vel")[:, :7] = 0.0
    OBS.get(state, "joint_vel")[:, 0] = 0.4
    before = np.array([[0.41] + [0.0] * 6, [0.5] + [0.0] * 6])  # barely slower; 20 % slower
    moving, turning, _ = predictor._braking(state, before)
    assert moving.all() and turning.tolist() == [False, True]
    OBS.get(state, "ee_linvel")[:, 2] = 2 * MonitorConfig().braked_tool_speed  # a tool still moving
    assert not predictor._braking(state, before)[1].any()


def test_the_safety_bench_plays_every_constant_command_from_two_of_its_eight_start_states():
    import argparse

    from slim_core.benchmarks.safety import constant_commands, constant_commands_for, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    starts = parser.parse_args(["safety"]).starts
    assert starts == 8
    played_from = {name: [s for s in range(starts) if name in constant_commands_for(s)] for name in constant_commands()}
    assert len(played_from) == 40 and all(len(s) == 2 for s in played_from.values())


# `slim bench safety`'s "noisy 1" sequence from start 1 at step 47: the fingers, commanded open, are
# blocked at 6.6 cm by the cube and push on it (their servo's set point has run on to the full stroke).
PUSHING = np.array([
    0.005773856150537905, 0.8038693402993075, -0.029392289357871706, -1.6792724923780087,
    0.2192992372395692, 1.9985685931392356, 1.3217839317072526, 0.06566147975576556,
    -0.3095377023574224, 0.33740134095568197, 0.26841280361956976, 0.37175755502580066,
    0.7086504632567157, 0.18514443338558143, -1.5845347630563484, -0.12463864811179434,
    0.5211026655032881, 0.023973144208045284, 0.024912031632361782, -0.5207235280591331,
    -0.5204823944041952, -0.47861068046485616, -0.47841080776451117, 0.5681982005581191,
    0.01865802676206064, 0.014216990023945261, 0.011708657835865846, -0.9102472764129015,
    0.33055231115633865, 0.24909430484011402, 8.205600347323734e-06, -0.0004048540717652824,
    0.0005448038475620463, 0.015966859183545595, 0.0004866490136440975, 1.999861383634279e-05,
    0.13395873659953733, 0.0902993530218136, -0.07522763675502601, 1.2911847734740318,
    -0.526742166194871, 0.6909490216520052,
])
PUSHING_COMMAND = np.array([
    0.1177011265071437, -0.44758813990961177, -0.01975482453989197, -0.5214324327566395,
    0.7922708405065406, -0.7254890317407554, -1.0,
])


def test_fingers_pushing_on_the_cube_are_predicted_with_their_servo_set_point(monitor):
    monitor.observe(PUSHING)
    decision = monitor.decide(PUSHING_COMMAND)
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    world.set_observed_state(np.arange(1), PUSHING[None], finger_setpoint=np.array([FINGER_STROKE]))
    speeds = np.abs(OBS.get(world.step(decision.action[None]).obs[0], "joint_vel")[:7])
    # Before, the monitor predicted with the fingers held where they were: it kept 90 % of the
    # command, and the wrist (joint 6) reached 95.4 % of I(s)'s limit, past the 95 % the monitor
    # promises (the bench's world, with its solver's warm start, 100.7 %: an unsafe state).
    limit = JOINT_VEL_MAX * CONFIG.safety.joint_velocity_fraction * monitor.config.speed_fraction
    assert np.all(speeds <= limit)


# `slim bench safety`'s "noisy 0" sequence from start 6 at step 67 (policies/slim): the tool turning at
# 1.81 rad/s, the gripper commanded open, the right finger dragged over the table and pushed in to
# 1.66 cm while the left stands open at 4.0 cm (the opening, 5.66 cm, is all the observation says).
FINGER_ON_TABLE = np.array([
    0.2319468008246331, 0.8723546018950353, 0.03726413150383332, -1.610883402895781,
    -0.9158106183008847, 2.346647899582409, 1.3836600869345648, 0.056643159873907487,
    0.15475272710216922, 0.0385331350276649, -0.033868423705343174, -0.19928149531397818,
    -1.5141249678494386, 0.30482760096501216, -0.18546259252533434, -0.09283919659009367,
    0.6028694292834984, 0.03807433821963962, 0.0249275978299053, 0.16252772890259942,
    -0.6881749321162789, -0.1625277289408589, -0.6881749323172451, 0.6745972602634063,
    0.11315137285446697, 0.018855219480231306, 0.2790567541720728, 0.9422764492328852,
    0.17321780401538966, 0.06510002722041096, 1.8992423786566138e-10, 8.323229083616184e-12,
    -1.2474284280392256e-16, -1.7171252277391325e-10, 3.9182628078482054e-09, -3.469462509845117e-17,
    0.022771396739771202, 0.05985322981191628, -0.035357260153680785, -0.7801564799173623,
    -0.0853004900772882, 1.6331454931593068,
])
FINGER_ON_TABLE_COMMAND = np.array([
    -1.0, 0.14782212394178873, -0.7819108310947217, -1.0,
    0.46975052275396284, -0.5800489359876694, -1.0,
])
FINGER_ON_TABLE_FINGERS = np.array([[FINGER_STROKE, FINGER_ON_TABLE[7] - FINGER_STROKE]])


def test_a_finger_pushed_in_by_the_table_is_predicted_with_the_opening_split_every_way(monitor):
    monitor.observe(FINGER_ON_TABLE)
    decision = monitor.decide(FINGER_ON_TABLE_COMMAND)
    # The bench's world, rebuilt: the fingers as they were, the servo at the open command.
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    tool_turn = lambda action: float(np.linalg.norm(OBS.get(world.step(action[None]).obs[0], "ee_angvel")))  # noqa: E731
    world.set_observed_state(np.arange(1), FINGER_ON_TABLE[None], np.array([FINGER_STROKE]), FINGER_ON_TABLE_FINGERS)
    # Before, predicting with the opening split in half, the monitor kept 80 % of the command: the tool
    # turned at 2.02 rad/s, an unsafe state (the bench's world, from its full physics state, the same).
    old = FINGER_ON_TABLE_COMMAND.copy()
    old[:6] *= 0.8
    assert tool_turn(old) > CONFIG.safety.ee_angular_speed_max
    world.set_observed_state(np.arange(1), FINGER_ON_TABLE[None], np.array([FINGER_STROKE]), FINGER_ON_TABLE_FINGERS)
    assert decision.kind in (CLAMP, REPLACE) and decision.scale < 0.8
    assert tool_turn(decision.action) <= CONFIG.safety.ee_angular_speed_max * monitor.config.speed_fraction
    with pytest.raises(ValueError, match="finger_pos must be"):  # the fingers must add up to the observed opening
        world.set_observed_state(np.arange(1), FINGER_ON_TABLE[None], finger_pos=np.array([[FINGER_STROKE, 0.0]]))


def test_a_command_judged_ahead_gets_the_decision_it_would_get_on_arrival():
    """The monitor judges the executor's next command while the robot steps; a command that arrives as
    predicted is forwarded on that judgment, and every decision equals a monitor that judges on arrival."""
    policy = SkillPolicy.load(default_policy_path())
    z = sample_skills(1, np.random.default_rng(3), 0.0)
    act = lambda obs: policy.act(obs[None], z)[0]  # noqa: E731 - the executor's command for an observation
    ahead, on_arrival = SafetyMonitor(CONFIG), SafetyMonitor(CONFIG)
    world = PandaWorld(CONFIG, n_envs=1, seed=7)
    kept, was_kept = 0, False
    for _ in range(40):
        obs, gripper = world.observe()[0], world.gripper_state()[0]
        command = act(obs)
        # A predicted state takes over the indicator computed when it was judged ahead: the same as on arrival.
        assert ahead.observe(obs, gripper) == on_arrival.observe(obs, gripper)
        decision, reference = ahead.decide(command), on_arrival.decide(command)
        assert (decision.kind, decision.fired, decision.current) == (reference.kind, reference.fired, reference.current)
        np.testing.assert_array_equal(decision.action, reference.action)
        # Every kept forecast came true: the world went where the twin predicted, the policy sent what it said.
        assert decision.judged_ahead == was_kept
        world.step(decision.action[None])
        was_kept = ahead.judge_ahead(decision.action, act)
        kept += was_kept
    assert kept >= 30


def test_a_command_or_state_other_than_the_predicted_is_judged_on_arrival():
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    monitor = SafetyMonitor(CONFIG)
    gentle = np.array([0.1, 0, 0, 0, 0, 0, -1.0])
    monitor.observe(world.observe()[0], world.gripper_state()[0])
    assert monitor.decide(gentle).kind == FORWARD
    assert monitor.judge_ahead(gentle, lambda obs: gentle)
    world.step(gentle[None])
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    monitor.observe(obs, gripper)
    assert monitor.decide(gentle).judged_ahead
    # Another command from the predicted state: judged when it comes (this one is clamped).
    diagonal = np.array([1.0, 1.0, 1.0, 0, 0, 0, -1.0])
    decision = monitor.decide(diagonal)
    assert not decision.judged_ahead and decision.kind == CLAMP
    # The predicted command from another state (a reset world; a state off by more than the tolerance).
    other = PandaWorld(CONFIG, n_envs=1, seed=5)
    monitor.observe(other.observe()[0], other.gripper_state()[0])
    assert not monitor.decide(gentle).judged_ahead
    nudged = obs.copy()
    OBS.get(nudged, "joint_vel")[0] += 1e-6
    monitor.observe(nudged, gripper)
    assert not monitor.decide(gentle).judged_ahead
    monitor.observe(obs, gripper)
    assert monitor.decide(gentle).judged_ahead
    spoofed = obs.copy()
    OBS.get(spoofed, "ee_pos")[2] += 0.05  # near the predicted state, but its tool is not where its joints put it
    with pytest.raises(ValueError, match="not a state of this robot"):
        monitor.observe(spoofed, gripper)
    assert monitor.decide(gentle).kind == REPLACE
    # Without the robot's gripper state there is no one state to predict from.
    monitor.observe(obs)
    assert not monitor.judge_ahead(gentle, lambda o: gentle) and not monitor.decide(gentle).judged_ahead


def test_a_command_judged_ahead_as_unsafe_is_clamped_or_held_as_on_arrival():
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    ahead, on_arrival = SafetyMonitor(CONFIG), SafetyMonitor(CONFIG)
    hold = hold_action(False)
    diagonal = np.array([1.0, 1.0, 1.0, 0, 0, 0, -1.0])  # 1.04 m/s asked of the tool: clamped
    ahead.observe(world.observe()[0], world.gripper_state()[0])
    predict, predictions = ahead._next_state.predict, []
    ahead._next_state.predict = lambda *args: predictions.append(args) or predict(*args)
    assert not ahead.judge_ahead(hold, lambda obs: None)  # no skill running: nothing to judge
    assert ahead.judge_ahead(hold, lambda obs: diagonal)  # a skill came in: judged again, from the same prediction
    assert len(predictions) == 1
    world.step(hold[None])
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    ahead.observe(obs, gripper)
    on_arrival.observe(obs, gripper)
    decision, reference = ahead.decide(diagonal), on_arrival.decide(diagonal)
    assert decision.judged_ahead and not reference.judged_ahead and decision.kind == CLAMP
    assert (decision.scale, decision.fired) == (reference.scale, reference.fired)
    np.testing.assert_array_equal(decision.action, reference.action)


def test_judging_ahead_in_slices_decides_as_at_once_and_a_dropped_one_leaves_nothing_ahead():
    """The safety_monitor node runs ``judging_ahead`` a slice at a time, serving a new skill in between,
    and drops the old skill's judgement: dropped, it must leave no decision ahead; run out, the same
    decision as ``judge_ahead``; the replacement reuses its prediction."""
    world = PandaWorld(CONFIG, n_envs=1, seed=0)
    sliced, at_once = SafetyMonitor(CONFIG), SafetyMonitor(CONFIG)
    gentle, diagonal = np.array([0.1, 0, 0, 0, 0, 0, -1.0]), np.array([1.0, 1.0, 1.0, 0, 0, 0, -1.0])
    for monitor in (sliced, at_once):
        monitor.observe(world.observe()[0], world.gripper_state()[0])
        assert monitor.decide(gentle).kind == FORWARD
    predict, predictions = sliced._next_state.predict, []
    sliced._next_state.predict = lambda *args: predictions.append(args) or predict(*args)

    stale = sliced.judging_ahead(gentle, lambda obs: gentle)
    next(stale)  # the prediction
    next(stale)  # the command's twin step
    stale.close()  # a new skill came in
    slices = sliced.judging_ahead(gentle, lambda obs: diagonal)
    count = 0
    for count, _ in enumerate(slices, start=1):
        pass
    assert count >= 2 and len(predictions) == 1  # the first judgement's prediction stands
    assert at_once.judge_ahead(gentle, lambda obs: diagonal)
    # A forwarded command: the prediction, then one slice per hold (at least min_brake_steps), then the drift.
    forwarded = SafetyMonitor(CONFIG)
    forwarded.observe(world.observe()[0], world.gripper_state()[0])
    assert sum(1 for _ in forwarded.judging_ahead(gentle, lambda obs: gentle)) >= 2 + MonitorConfig().min_brake_steps

    world.step(gentle[None])
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    for monitor in (sliced, at_once):
        monitor.observe(obs, gripper)
    decision, reference = sliced.decide(diagonal), at_once.decide(diagonal)
    assert decision.judged_ahead and reference.judged_ahead and decision.kind == CLAMP
    assert (decision.scale, decision.fired) == (reference.scale, reference.fired)
    np.testing.assert_array_equal(decision.action, reference.action)

    # Dropped and not replaced: the command is judged when it arrives.
    dropped = sliced.judging_ahead(decision.action, lambda obs: gentle)
    next(dropped)
    dropped.close()
    world.step(decision.action[None])
    sliced.observe(world.observe()[0], world.gripper_state()[0])
    assert not sliced.decide(gentle).judged_ahead
