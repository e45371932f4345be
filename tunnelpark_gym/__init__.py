"""TunnelPark Gymnasium environments (registration only; nothing else happens at import).

``TunnelPark-v0``: flat ``Box`` observation (BC, DAgger, PPO, SAC). ``TunnelParkGoal-v0``: the
same task as a goal-conditioned ``Dict`` observation with a vectorised ``compute_reward``
(HER). Both work as ``gymnasium.make("tunnelpark_gym:TunnelPark-v0")`` without a prior import.
``gym.make_vec("TunnelPark-v0", num_envs=N)`` returns the natively batched
:class:`tunnelpark_gym.vector.TunnelParkVectorEnv`; ``TunnelParkGoal-v0``'s batch is
:class:`tunnelpark_gym.vector.TunnelParkGoalVectorEnv` (``gym.make_vec`` refuses a vector entry
point beside the ``GoalEnvCompat`` wrapper that its registration needs, so it vectorises with
``SyncVectorEnv`` there). The specification is the docstring of :class:`tunnelpark_gym.env.TunnelParkEnv`.
"""

from gymnasium.envs.registration import WrapperSpec, register

MAX_EPISODE_STEPS = 600  # 60 s at the default control period of 0.1 s

register(
    id="TunnelPark-v0",
    entry_point="tunnelpark_gym.env:TunnelParkEnv",
    # gym.make_vec("TunnelPark-v0", num_envs=N) steps N cars in one call (natively batched)
    vector_entry_point="tunnelpark_gym.vector.env:TunnelParkVectorEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
)
register(
    id="TunnelParkGoal-v0",
    entry_point="tunnelpark_gym.env:TunnelParkGoalEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    # outermost: exposes compute_reward on the made env (for SB3's check_env and HER)
    additional_wrappers=(WrapperSpec("GoalEnvCompat", "tunnelpark_gym.env:GoalEnvCompat", {}),),
)

__all__ = ["MAX_EPISODE_STEPS"]
