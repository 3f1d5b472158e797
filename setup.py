"""ament_python package setup for prb_estimator."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'prb_estimator'

# Console scripts land in lib/prb_estimator (setup.cfg) so `ros2 run prb_estimator X` finds them.
# One entry per executable: the `prb` tool and every node.
CONSOLE_SCRIPTS = [
    'prb = prb_estimator.cli.main:main',
    'estimator_node = prb_estimator.ros.nodes.estimator_node:main',
    'coil_field_node = prb_estimator.ros.nodes.coil_field_node:main',
    'k3d40_node = prb_estimator.ros.nodes.k3d40_node:main',
    'stereo_tracker_node = prb_estimator.ros.nodes.stereo_tracker_node:main',
    'sim_rig_node = prb_estimator.ros.nodes.sim_rig_node:main',
    'tip_controller_node = prb_estimator.ros.nodes.tip_controller_node:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.json')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz')),
        # SROS2 access policies (generated)
        ('share/' + PACKAGE + '/security', glob('security/*.policy.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='prb_estimator developers',
    maintainer_email='prb-estimator@example.com',
    description='PRB shape and contact-force estimation for magnetic continuum manipulators',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
