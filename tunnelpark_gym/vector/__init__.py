"""The natively batched TunnelPark envs: ``gym.make_vec("TunnelPark-v0", num_envs=N)``.

:class:`TunnelParkVectorEnv` (``TunnelPark-v0``'s ``vector_entry_point``) and
:class:`TunnelParkGoalVectorEnv` step N cars in one call; :mod:`tunnelpark_gym.vector.sb3`
adapts them to stable-baselines3. :data:`KERNEL` says which per-car kernel is used:
``"numba"`` (the ``[fast]`` extra installed) or ``"numpy"`` (the fallback). With numba the
generated scene families are drawn by compiled generators too (:mod:`.scenes`,
:mod:`.scene_kernels`, :mod:`.rng`: the same scenes, bit for bit).
"""

from .kernels import HAVE_NUMBA, KERNEL

__all__ = ["TunnelParkVectorEnv", "TunnelParkGoalVectorEnv", "KERNEL", "HAVE_NUMBA"]


def __getattr__(name):  # the env classes import gymnasium's vector machinery: load on use
    if name in ("TunnelParkVectorEnv", "TunnelParkGoalVectorEnv"):
        from . import env

        return getattr(env, name)
    raise AttributeError(name)
