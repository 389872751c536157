import glob  # noqa: F401
import os

from setuptools import find_packages, setup

PACKAGE = 'fsmc_controller'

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
    description='Fractional operators (Oustaloup, Grunwald-Letnikov), the FSMC + PD control law, GA tuning and the controller node.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['controller_node = fsmc_controller.controller_node:main']},
)
