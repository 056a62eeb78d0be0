"""Skill learning: vMF skill prior, LSD's phi, multi-critic PPO (SLIM), baselines and ablations.

Public API for the rest of the project: ``slim_core.learning.policy.SkillPolicy``,
``slim_core.learning.policy.default_policy_path`` and ``slim_core.learning.skills.sample_skills``.
"""
