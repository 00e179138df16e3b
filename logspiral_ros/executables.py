"""The executables of the package: one table read by setup.py and by ``python -m logspiral_ros``.

Kept free of imports so setup.py can read it without the runtime dependencies.
"""

EXECUTABLES = {
    'model': 'logspiral_ros.tools.model_cli:main',
    'driver': 'logspiral_ros.nodes.driver:main',
    'sim_rig': 'logspiral_ros.nodes.sim_rig:main',
    'record': 'logspiral_ros.nodes.recorder:main',
    'replay': 'logspiral_ros.nodes.player:main',
    'kinematics': 'logspiral_ros.nodes.kinematics:main',
    'controller': 'logspiral_ros.nodes.controller:main',
    'bringup': 'logspiral_ros.nodes.bringup:main',
    'demo': 'logspiral_ros.tools.demo:main',
    'excite': 'logspiral_ros.nodes.exciter:main',
}

# What `bringup` (one process) and launch/bringup.launch.py (one process per node) start:
# (executable, node name, node class, parameter files in config/).
BRINGUP = [
    ('driver', 'gm6020_driver', 'logspiral_ros.nodes.driver:DriverNode',
     ['gripper.yaml', 'driver.yaml']),
    ('kinematics', 'kinematics', 'logspiral_ros.nodes.kinematics:KinematicsNode',
     ['gripper.yaml', 'kinematics.yaml']),
    ('controller', 'smc_controller', 'logspiral_ros.nodes.controller:SmcController',
     ['gripper.yaml', 'controller.yaml']),
]

# Processes that only watch the loop run niced (kinematics: the pose for RViz and the
# estimates, about half a core with the dynamic estimator): on a small machine they get the
# CPU the 1 kHz driver + controller process and the simulated rig leave, not the other way
# round (README, "Bringup"). Launch prefixes them with ``nice -n``, so does the demo.
NICENESS = {'kinematics': 10}


def nice_prefix(executable: str) -> list[str]:
    """``['nice', '-n', N]`` for an executable of :data:`NICENESS`, else []."""
    return ['nice', '-n', str(NICENESS[executable])] if executable in NICENESS else []
