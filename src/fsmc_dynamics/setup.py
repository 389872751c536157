import glob  # noqa: F401
import os

from setuptools import find_packages, setup

PACKAGE = 'fsmc_dynamics'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
    ],
    install_requires=[],
    zip_safe=False,
    maintainer='FSMC fleet maintainers',
    maintainer_email='fleet@example.org',
    description='Quadrotor rigid-body model (Eqs. 6-11), rotor mixer, perturbations and the dynamics node.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['dynamics_node = fsmc_dynamics.dynamics_node:main']},
)
