"""What joins the simulator (``sim``) and the decoders (``intent``): generated data sets, the rig's
sensors, the controller and policies, the closed loop, the protocol run and its report, and the
Gymnasium environment, registered here as ``graspfusion/ProstheticGrasp-v0``."""

from gymnasium.envs.registration import register, registry

ENV_ID = "graspfusion/ProstheticGrasp-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="envs.gym_env:ProstheticGraspEnv", disable_env_checker=False)
