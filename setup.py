import runpy
from glob import glob

from setuptools import find_packages, setup

package_name = 'logspiral_ros'
EXECUTABLES = runpy.run_path('logspiral_ros/executables.py')['EXECUTABLES']

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/urdf', glob('urdf/*')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='logspiral_ros developers',
    maintainer_email='maintainers@logspiral.dev',
    description='ROS 2 driver, model, controller and simulator for a log-spiral soft gripper',
    license='Apache-2.0',
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
