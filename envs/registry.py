"""Environment names -> constructors, and each benchmark's demonstration source."""
from __future__ import annotations


def make_env(name: str, **kwargs):
    """'testbed' | 'kinetix:<level name or path to a level JSON>'."""
    if name == "testbed":
        from envs.testbed import TestbedEnv
        return TestbedEnv(**kwargs)
    if name.startswith("kinetix:"):
        from envs.kinetix import KinetixEnv
        return KinetixEnv(name.split(":", 1)[1], **kwargs)
    raise ValueError(f"unknown environment {name!r}; use 'testbed' or 'kinetix:<level>'")


def scripted_demos(env, key, num_episodes: int) -> dict:
    """Demonstrations from the env's scripted expert (obs, actions, valid, success)."""
    if env.name == "testbed":
        from envs.testbed import collect_demos
        return collect_demos(env, key, num_episodes)
    raise ValueError(f"environment {env.name!r} has no scripted expert; train one (e.g. PPO for Kinetix)")
