import glob  # noqa: F401
import os

from setuptools import find_packages, setup

PACKAGE = 'fleet_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
        (os.path.join('share', PACKAGE, 'scenarios'), glob.glob('fleet_bringup/scenarios/*.yaml')),
        (os.path.join('share', PACKAGE, 'params'), glob.glob('fleet_bringup/params/*.yaml')),
        (os.path.join('share', PACKAGE, 'config'), glob.glob('fleet_bringup/config/*')),
    ],
    package_data={PACKAGE: ['scenarios/*.yaml', 'params/*.yaml', 'config/*']},
    install_requires=['fsmc_dynamics', 'fsmc_controller', 'formation_planner', 'fleet_display'],
    zip_safe=False,
    maintainer='FSMC fleet maintainers',
    maintainer_email='fleet@example.org',
    description='The fleet CLI: scenarios, orchestration, offline simulation, recording, topic tools and reports.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['fleet = fleet_bringup.cli.main:entry',
                                     'fleet_container = fleet_bringup.run.container:main']},
)
