"""The world (`world.World`, compiled, over B environments) and its PettingZoo and Gymnasium faces.

* `uavbs_marl.envs.uavbs_v0`: the PettingZoo env (`parallel_env`, `env`, `raw_env`);
* `uavbs_marl.envs.gym_env.UAVBSEnv`: the single-UAV Gymnasium env, registered as
  "uavbs_marl/UAVBS-v0" when `uavbs_marl` is imported;
* `uavbs_marl.envs.joint_env.JointUAVBSEnv`: N UAVs as one Gymnasium agent (a MultiDiscrete joint action),
  registered as "uavbs_marl/UAVBSJoint-v0";
* `uavbs_marl.envs.render.draw_map`: the map of the paper's Fig. 2 with trajectories.

The faces are imported on demand (``from uavbs_marl.envs import uavbs_v0``), so the compiled core
loads without PettingZoo or matplotlib.
"""

GYM_ENV_ID = "uavbs_marl/UAVBS-v0"
JOINT_ENV_ID = "uavbs_marl/UAVBSJoint-v0"  # several UAVs as one Gymnasium agent (envs.joint_env)


def register_gymnasium() -> None:
    """Register the Gymnasium env (idempotent); called by ``import uavbs_marl``."""
    import gymnasium

    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ENV_ID, entry_point="uavbs_marl.envs.gym_env:UAVBSEnv")
    if JOINT_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=JOINT_ENV_ID, entry_point="uavbs_marl.envs.joint_env:JointUAVBSEnv")
