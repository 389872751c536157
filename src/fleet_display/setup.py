import os

from setuptools import find_packages, setup

PACKAGE = 'fleet_display'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
    ],
    install_requires=['formation_planner'],
    zip_safe=False,
    maintainer='FSMC fleet maintainers',
    maintainer_email='fleet@example.org',
    description='The display node: the fleet as markers, poses and transforms for RViz and Foxglove.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['display_node = fleet_display.display_node:main']},
)
