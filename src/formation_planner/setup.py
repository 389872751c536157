import glob  # noqa: F401
import os

from setuptools import find_packages, setup

PACKAGE = 'formation_planner'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
    ],
    install_requires=['fsmc_dynamics'],
    zip_safe=False,
    maintainer='FSMC fleet maintainers',
    maintainer_email='fleet@example.org',
    description='Leader-follower potential fields (Eqs. 47-67), the planner node and the leader mission.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['planner_node = formation_planner.planner_node:main']},
)
