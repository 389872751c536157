import glob  # noqa: F401
import os

from setuptools import find_packages, setup

PACKAGE = 'fleet_common'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['fastdds_profile.xml', 'fastdds_monitor_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
    ],
    install_requires=[],
    zip_safe=False,
    maintainer='FSMC fleet maintainers',
    maintainer_email='fleet@example.org',
    description=('Shared by the fleet packages: lockstep timing, message wire format, QoS, start gate, '
                 'diagnostics, executor, Fast DDS profile.'),
    license='Apache-2.0',
)
